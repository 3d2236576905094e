"""Gains files: {"controller": name, "gains": {gain: value, ...}} (JSON), as `tune.optimize` writes them.

    save_gains(path, "rdcal_ag", gains)
    controller, gains = load_gains(path)
"""
from __future__ import annotations

import json
import math
import os
import tempfile

from . import controllers as ctl


def save_gains(path, controller: str, gains: dict, **extra) -> None:
    """Write `gains` of law `controller` to `path` atomically (tmp file + os.replace).
    `extra` items (JSON-serialisable) are stored beside them. ValueError on bad gains."""
    ctl.validate_gains(controller, gains)
    doc = {"controller": controller, "gains": {k: float(gains[k]) for k in ctl.gain_names(controller)}, **extra}
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".gains-", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f, indent=2)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load_gains(path) -> tuple[str, dict]:
    """(controller, gains) from a gains file; ValueError naming the problem when the file is
    unreadable, not JSON, lacks "controller"/"gains", names an unknown law, or holds missing,
    extra, non-numeric, non-finite or negative gains."""
    try:
        with open(path) as f:
            doc = json.load(f)
    except OSError as e:
        raise ValueError(f"cannot read gains file {path}: {e.strerror or e}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"gains file {path} is not valid JSON: {e}") from None
    if not isinstance(doc, dict) or "controller" not in doc or "gains" not in doc:
        raise ValueError(f'gains file {path} must hold {{"controller": ..., "gains": {{...}}}}')
    name, gains = doc["controller"], doc["gains"]
    if not isinstance(name, str):
        raise ValueError(f"gains file {path}: controller must be a string, got {name!r}")
    ctl.check_name(name)
    if not isinstance(gains, dict):
        raise ValueError(f"gains file {path}: gains must be an object, got {type(gains).__name__}")
    for k, v in gains.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"gains file {path}: gain {k} must be a number, got {v!r}")
        if not math.isfinite(v):
            raise ValueError(f"gains file {path}: gain {k} is not finite: {v!r}")
    gains = {k: float(v) for k, v in gains.items()}
    ctl.validate_gains(name, gains)
    return name, gains
