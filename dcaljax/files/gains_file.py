"""Gains files: {"controller": name, "gains": {gain: value, ...}} (JSON), as `tune.optimize` writes them,
written atomically through `dcaljax.files.json_file`.

    save_gains(path, "rdcal_ag", gains)
    controller, gains = load_gains(path)
"""

from __future__ import annotations

import math

import numpy as np

from ..sim import controllers as ctl
from .json_file import atomic_open, check_out_folder, is_number, read_json, write_json  # noqa: F401  (re-exported: callers import them here)


def save_gains(path, controller: str, gains: dict, schedule: str | None = None, **extra) -> None:
    """Write `gains` of law `controller` to `path` atomically. schedule: the `simulate` gain
    schedule the gains are for (stored as "schedule"; read back with `load_schedule`). `extra`
    items (JSON-serialisable) are stored beside them. ValueError on bad gains."""
    from ..sim.simulation import schedule_phases

    ctl.validate_gains(controller, gains, phases=schedule_phases(schedule))
    doc = {
        "controller": controller,
        "gains": gains_to_json({k: gains[k] for k in ctl.gain_names(controller)}),
        **({"schedule": schedule} if schedule else {}),
        **extra,
    }
    write_json(path, doc, indent=2)


def gains_to_json(gains: dict) -> dict:
    """{gain: float, or a list of 4 floats for a per-joint gain (a list per phase for a schedule)}:
    a gains dict as JSON holds it."""
    return {k: float(v) if np.ndim(v) == 0 else np.asarray(v, float).tolist() for k, v in gains.items()}


def load_gains(path) -> tuple[str, dict]:
    """(controller, gains) from a gains file; ValueError naming the file and the problem when it is
    unreadable, not JSON, lacks "controller"/"gains", names an unknown law, or holds missing,
    extra, non-numeric, non-finite or negative gains. A gain is a float, or a float array (4,)
    where the file holds a per-joint list of 4. A file of gains scheduled over the task's phases
    is refused here (read it with `load_schedule`)."""
    name, gains, schedule = load_schedule(path)
    if schedule is not None:
        raise ValueError(
            f"gains file {path} holds gains scheduled over the task's phases ({schedule!r}); "
            f"read it with load_schedule and simulate(..., schedule={schedule!r}), or give "
            "gains constant over the task"
        )
    return name, gains


def load_schedule(path) -> tuple[str, dict, str | None]:
    """(controller, gains, schedule) from a gains file, as `load_gains`, also for a file whose
    "schedule" names a `simulate` gain schedule (then each gain has a list per phase; None:
    no schedule)."""
    doc = read_json(path, "gains file")
    if not isinstance(doc, dict) or "controller" not in doc or "gains" not in doc:
        raise ValueError(f'gains file {path} must hold {{"controller": ..., "gains": {{...}}}}')
    name, gains, schedule = doc["controller"], doc["gains"], doc.get("schedule")
    if not isinstance(name, str):
        raise ValueError(f"gains file {path}: controller must be a string, got {name!r}")
    try:
        ctl.check_name(name)
    except ValueError as e:
        raise ValueError(f"gains file {path}: {e}") from None
    if not isinstance(gains, dict):
        raise ValueError(f"gains file {path}: gains must be an object, got {type(gains).__name__}")
    from ..sim.simulation import schedule_phases

    try:
        phases = schedule_phases(schedule)
    except ValueError as e:
        raise ValueError(f"gains file {path}: {e}") from None
    number = is_number  # the one rule of every file: an int or a float, never a bool or a string
    joints = lambda v: number(v) or (isinstance(v, list) and len(v) == 4 and all(map(number, v)))
    for k, v in gains.items():
        ok = (
            joints(v)
            if phases == 1
            else (
                isinstance(v, list)
                and len(v) == phases
                and (all(map(number, v)) or all(isinstance(x, list) and len(x) == 4 and all(map(number, x)) for x in v))
            )
        )
        if not ok:
            what = (
                "a number or a list of 4 (per joint)"
                if phases == 1
                else f"a list of {phases} (one per phase), of numbers or of lists of 4 (per joint)"
            )
            raise ValueError(f"gains file {path}: gain {k} must be {what}, got {str(v)[:60]}")
        try:
            finite = all(math.isfinite(float(x)) for x in np.ravel(np.asarray(v, dtype=object)))
        except OverflowError:  # an integer too large for a float
            finite = False
        if not finite:
            raise ValueError(f"gains file {path}: gain {k} is not a finite float: {str(v)[:60]}")
    gains = {k: np.asarray(v, float) if isinstance(v, list) else float(v) for k, v in gains.items()}
    try:
        ctl.validate_gains(name, gains, phases=phases)
    except ValueError as e:
        raise ValueError(f"gains file {path}: {e}") from None
    return name, gains, schedule
