"""Run logs: one run as a CSV table plus a JSON header (docs/LOGS.md), as `python -m dcaljax.record` writes them.

    RUN.csv   t,q_d1..q_d4,q_m1..q_m4,q1..q_4,tau_cmd1..4,tau_app1..4,e_x,e_y,e_z   one row per sample
    RUN.json  {"format": "dcaljax-log", "version": 1, "dt", "n_samples", "joints": 4, "columns",
               "units", "controller", "gains", "scenario", "robot", "task": {"a_max", "n_steps"},
               "versions", ...}

Numbers are written as Python's repr, so `load_log(save_log(...))` gives back the same bits.
Columns t, q_d, q_m and tau_cmd are required; q (true joints), tau_app and e (Cartesian error
X - X_d) are optional (a real robot's log has no true joints). `check_log` refuses a damaged log
with one line naming the problem.
"""

from __future__ import annotations

import csv
import json
import os
from typing import NamedTuple

import numpy as np

from .io import is_number, read_json
from .version import versions

FORMAT, VERSION, JOINTS = "dcaljax-log", 1, 4
GROUPS = {
    "t": ("s", 1),
    "q_d": ("rad", 4),
    "q_m": ("rad", 4),
    "q": ("rad", 4),
    "tau_cmd": ("N m", 4),
    "tau_app": ("N m", 4),
    "e": ("m", 3),
}  # column group -> (unit, width)
REQUIRED = ("t", "q_d", "q_m", "tau_cmd")
DT_TOL = 1e-9  # s: |t_k - k dt| allowed (the repr of k * dt)


def columns(group: str, width: int | None = None) -> list[str]:
    w = GROUPS[group][1] if width is None else width
    if group == "t":
        return ["t"]
    return [f"e_{c}" for c in "xyz"[:w]] if group == "e" else [f"{group}{i + 1}" for i in range(w)]


class Log(NamedTuple):
    """A loaded log: header (dict, the JSON header) and arrays t (N,), q_d, q_m, tau_cmd (N, 4),
    q, tau_app (N, 4) and e (N, 3), None where the log has no such columns."""

    header: dict
    t: np.ndarray
    q_d: np.ndarray
    q_m: np.ndarray
    tau_cmd: np.ndarray
    q: np.ndarray | None = None
    tau_app: np.ndarray | None = None
    e: np.ndarray | None = None


def header_path(path) -> str:
    """RUN.json beside RUN.csv."""
    root, ext = os.path.splitext(os.fspath(path))
    return root + ".json" if ext == ".csv" else os.fspath(path) + ".json"


def save_log(
    rollout, path, *, controller: str, gains: dict, scenario, robot=None, q_m=None, **extra
) -> tuple[str, str]:
    """Write a recorded Rollout (`simulate(..., record=True)`) to `path` (RUN.csv) and its header
    (RUN.json); returns both paths. q_m (N, 4): the measured joints (None: the Rollout's own
    `q_m`, what the controller read). controller, gains, scenario, robot: what the run used (the header keeps
    them). `extra` JSON items go in the header. ValueError for a Rollout without trajectories."""
    from .gainsio import atomic_open, gains_to_json
    from .robot import T3KR
    from .scenario_io import robot_to_json, scenario_to_json

    if rollout.q is None:
        raise ValueError("save_log needs a recorded Rollout (simulate(..., record=True))")
    q = np.asarray(rollout.q, float)
    n = q.shape[0]
    q_m = rollout.q_m if q_m is None else q_m
    tau = np.asarray(rollout.tau, float)
    if rollout.tau_applied is not None:
        tau_app = np.asarray(rollout.tau_applied, float)
    else:
        lim = float(rollout.tau_limit)
        tau_app = np.clip(tau, -lim, lim) if float(scenario.saturate) > 0 else tau
    e = np.asarray(rollout.X, float)[:, :3] - np.asarray(rollout.X_d, float)[:, :3]
    data = dict(
        t=np.asarray(rollout.t, float)[:, None],
        q_d=np.asarray(rollout.q_d, float),
        q_m=np.asarray(q_m, float),
        q=q,
        tau_cmd=tau,
        tau_app=tau_app,
        e=e,
    )
    cols = [c for g in GROUPS for c in columns(g)]
    dt = float(np.asarray(rollout.t)[1] - np.asarray(rollout.t)[0]) if n > 1 else None
    header = {
        "format": FORMAT,
        "version": VERSION,
        "dt": dt,
        "n_samples": n,
        "joints": JOINTS,
        "columns": cols,
        "units": {g: u for g, (u, _) in GROUPS.items()},
        "controller": controller,
        "gains": gains_to_json(gains),
        "scenario": scenario_to_json(scenario),
        "robot": robot_to_json(robot or T3KR()),
        "task": {"a_max": float(scenario.a_max), "n_steps": n},
        "versions": versions(),
        **extra,
    }
    table = np.concatenate([data[g] for g in GROUPS], axis=1)
    with atomic_open(path, newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(cols)
        w.writerows([[repr(float(x)) for x in row] for row in table])
    hp = header_path(path)
    with atomic_open(hp) as f:
        json.dump(header, f, indent=1)
        f.write("\n")
    return os.fspath(path), hp


def load_log(path) -> Log:
    """The log at `path` (RUN.csv; its header RUN.json beside it), checked by `check_log`:
    ValueError with one line naming the file and the problem."""
    hp = header_path(path)
    header = read_json(hp, "log header")
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except OSError as e:
        raise ValueError(f"cannot read log {path}: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise ValueError(f"log {path} is not a text CSV file") from None
    return check_log(header, rows, str(path))


def check_log(header, rows, source: str = "log") -> Log:
    """A Log from a header dict and CSV rows (the first one the column names); ValueError naming
    `source` and the first problem: not a dcaljax log, units other than the format's (s, rad,
    N m, m), a number of joints other than 4, missing or unknown columns, a ragged or
    non-numeric row, NaN or infinite values, time not strictly increasing, steps other than
    the header's dt, a row count other than n_samples."""
    bad = lambda msg: ValueError(f"{source}: {msg}")
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise bad(f'the header is not a {FORMAT} header (its "format" must be "{FORMAT}")')
    if header.get("version") != VERSION:
        raise bad(f"header version {header.get('version')!r} is not {VERSION}")
    if header.get("joints") != JOINTS:
        raise bad(f"the log has {header.get('joints')!r} joints; the T3KR has {JOINTS}")
    units = header.get("units")
    if not isinstance(units, dict):
        raise bad('the header has no "units" object')
    for g, (u, _) in GROUPS.items():
        if g in units and units[g] != u:
            raise bad(f"column group {g} is in {units[g]!r}; the format needs {u!r}")
    if not rows:
        raise bad("the CSV is empty (no header row)")
    names, body = [c.strip() for c in rows[0]], rows[1:]
    known = {c: g for g in GROUPS for c in columns(g)}
    for g in GROUPS:  # joints beyond 4 (q_m5, ...) name the real problem
        if f"{g}{JOINTS + 1}" in names and g != "t":
            raise bad(f"column {g}{JOINTS + 1}: the log has more than {JOINTS} joints")
    unknown = [c for c in names if c not in known]
    if unknown:
        raise bad(f"unknown column(s) {', '.join(unknown[:3])}; see the format's columns")
    if header.get("columns") != names:
        raise bad("the CSV's column names differ from the header's \"columns\"")
    for g in GROUPS:
        have = [c for c in columns(g) if c in names]
        if have and len(have) != GROUPS[g][1]:
            raise bad(f"column group {g} has {len(have)} of {GROUPS[g][1]} columns")
        if not have and g in REQUIRED:
            raise bad(f"required column group {g} is missing")
        if have and g not in units:
            raise bad(f"the header's units do not give column group {g}")
    try:
        table = np.array([[float(x) for x in r] for r in body], float) if body else np.zeros((0, len(names)))
    except ValueError as e:
        raise bad(f"a row holds a value that is not a number ({e})") from None
    if any(len(r) != len(names) for r in body):
        k = next(i for i, r in enumerate(body) if len(r) != len(names))
        raise bad(f"row {k + 1} has {len(body[k])} values, not {len(names)}")
    nonfinite = ~np.all(np.isfinite(table), axis=1)
    if nonfinite.any():
        first = int(np.argmax(nonfinite)) + 1
        raise bad(f"{int(nonfinite.sum())} row(s) hold NaN or infinite values (first: row {first})")
    n = table.shape[0]
    if n < 2:
        raise bad(f"the log has {n} sample(s); at least 2 are needed")
    if header.get("n_samples") != n:
        raise bad(f"the log has {n} rows but its header says n_samples = {header.get('n_samples')!r}")
    t = table[:, names.index("t")]
    if np.any(np.diff(t) <= 0):
        raise bad(f"time is not strictly increasing (row {int(np.argmax(np.diff(t) <= 0)) + 2})")
    dt = header.get("dt")
    if not is_number(dt) or not dt > 0:
        raise bad(f"the header's dt must be a positive number of seconds, got {dt!r}")
    off = np.abs(t - t[0] - dt * np.arange(n))
    if t[0] != 0 or off.max() > DT_TOL:
        k = int(np.argmax(off)) if t[0] == 0 else 0
        raise bad(
            f"sample times do not match dt = {dt!r} s: row {k + 1} is at t = {t[k]!r} s, not {k * dt!r} s "
            f"(a log starts at t = 0 with one row every dt)"
        )
    get = lambda g: table[:, [names.index(c) for c in columns(g)]] if columns(g)[0] in names else None
    return Log(header, t, get("q_d"), get("q_m"), get("tau_cmd"), get("q"), get("tau_app"), get("e"))
