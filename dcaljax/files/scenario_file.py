"""Scenario files: a Scenario (and the robot it runs on) as JSON, as `tune.identify` writes them.

    {"format": "dcaljax-scenario", "version": 1,
     "scenario": {field: number, list, "inf" or null (absent hardware or sensing field)},
     "robot": {T3KR field: number, ...}   (optional: only the fields that differ from T3KR())
     ...}                                 (other keys: provenance, ignored)

    save_scenario(path, sc, robot=None, **extra);  sc = load_scenario(path);  robot = load_robot(path)
Floats are written as Python's repr (a load gives back the same bits).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..model.robot import T3KR
from ..sim.scenarios import HW_FIELDS, SENSING_FIELDS, Scenario, make_scenario, validate
from .json_file import json_number, read_json

FORMAT, VERSION = "dcaljax-scenario", 1
_SHAPES = dict(payloads=(8,), viscous=(4,), coulomb=(4,), tau_dist=(4,))


def _num(v):
    return "inf" if v == math.inf else float(v)


def scenario_to_json(sc: Scenario) -> dict:
    """{field: float, list of floats, "inf", or None} of a concrete, unbatched Scenario."""
    doc = {}
    for k, v in zip(Scenario._fields, sc):
        if v is None:
            doc[k] = None
        elif k in ("delay_steps", "sensing"):
            doc[k] = int(np.asarray(v))
        else:
            a = np.asarray(v, float)
            doc[k] = _num(a) if a.ndim == 0 else [_num(x) for x in a.ravel()]
    return doc


def robot_to_json(robot: T3KR) -> dict:
    """The fields of `robot` that differ from T3KR()'s, as floats."""
    base = T3KR()
    return {
        f.name: float(getattr(robot, f.name))
        for f in dataclasses.fields(T3KR)
        if float(getattr(robot, f.name)) != float(getattr(base, f.name))
    }


def scenario_from_json(doc, source: str = "scenario") -> Scenario:
    """A Scenario from `scenario_to_json`'s dict; ValueError naming `source` and the field."""
    if not isinstance(doc, dict):
        raise ValueError(f"{source}: scenario must be an object of fields")
    missing = [k for k in Scenario._fields[:10] if k not in doc]
    extra = sorted(set(doc) - set(Scenario._fields))
    if missing or extra:
        what = ["lacks " + ", ".join(missing)] * bool(missing) + ["has unknown fields " + ", ".join(extra)] * bool(
            extra
        )
        raise ValueError(f"{source}: scenario {'; '.join(what)}")
    kw = {}
    for k in Scenario._fields:
        v = doc.get(k)
        if v is None:
            if k not in HW_FIELDS + SENSING_FIELDS:
                raise ValueError(f"{source}: scenario field {k} is null")
            continue
        what = f"{source}: scenario field {k}"
        a = np.asarray(
            [json_number(x, what, inf=True) for x in v] if isinstance(v, list) else json_number(v, what, True)
        )
        if a.shape not in ((), _SHAPES.get(k, ())):
            raise ValueError(f"{source}: scenario field {k} must have shape {_SHAPES.get(k, ())}, got {a.shape}")
        kw[k] = int(a) if k in ("delay_steps", "sensing") and a == np.round(a) else a
    try:
        return validate(make_scenario(**kw))
    except (ValueError, TypeError) as e:
        raise ValueError(f"{source}: {e}") from None


def _read(path) -> dict:
    doc = read_json(path, "scenario file")
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or "scenario" not in doc:
        raise ValueError(f'scenario file {path} is not a {FORMAT} file (needs "format": "{FORMAT}" and "scenario")')
    if doc.get("version") != VERSION:
        raise ValueError(f"scenario file {path}: version {doc.get('version')!r} is not {VERSION}")
    return doc


def load_scenario(path) -> Scenario:
    """The Scenario of a scenario file (an ordinary one: `simulate`, `scenarios.stack`,
    `monte_carlo` take it); ValueError naming the file and the problem."""
    return scenario_from_json(_read(path)["scenario"], f"scenario file {path}")


def robot_from_json(doc, source: str = "robot") -> T3KR:
    """T3KR() with the fields of `robot_to_json`'s dict; ValueError naming `source`."""
    if not isinstance(doc, dict) or any(k not in {f.name for f in dataclasses.fields(T3KR)} for k in doc):
        raise ValueError(f"{source}: robot must be an object of T3KR fields")
    kw = {k: json_number(v, f"{source}: robot field {k}") for k, v in doc.items()}
    try:
        return T3KR(**kw)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{source}: robot: {e}") from None


def load_robot(path) -> T3KR:
    """The robot of a scenario file: T3KR() with its "robot" fields (T3KR() when there are none)."""
    return robot_from_json(_read(path).get("robot") or {}, f"scenario file {path}")


def save_scenario(path, sc: Scenario, robot: T3KR | None = None, **extra) -> None:
    """Write `sc` (and `robot`'s fields that differ from T3KR()) to `path` atomically; `extra`
    JSON items (provenance) beside them. ValueError for an invalid or batched Scenario."""
    from .gains_file import write_json

    validate(sc)
    if np.ndim(sc.a_max) != 0:
        raise ValueError("save_scenario writes one scenario, got a batched one")
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "scenario": scenario_to_json(sc),
        **({"robot": robot_to_json(robot)} if robot is not None else {}),
        **extra,
    }
    write_json(path, doc, indent=1)
