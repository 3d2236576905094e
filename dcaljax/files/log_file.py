"""Run logs: one run as a CSV table plus a JSON header (docs/LOGS.md), as `python -m dcaljax.cli.record` writes them.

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

from ..model.robot import T3KR
from ..studies.closed_loop import controller_inertia
from ..version import versions
from .gains_file import atomic_open, gains_to_json
from .json_file import is_number, read_json
from .scenario_file import robot_to_json, scenario_to_json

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
LIMIT = {"s": 1e6, "rad": 1e3, "N m": 1e6, "m": 1e3}  # |value| beyond these is no robot's: a damaged log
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


def _table_of(rollout, q_m, scenario) -> np.ndarray:
    """The (N, 24) columns of a recorded Rollout in GROUPS' order; q_m None: the Rollout's own."""
    tau = np.asarray(rollout.tau, float)
    if rollout.tau_applied is not None:
        tau_app = np.asarray(rollout.tau_applied, float)
    else:
        lim = float(rollout.tau_limit)
        tau_app = np.clip(tau, -lim, lim) if float(scenario.saturate) > 0 else tau
    data = dict(
        t=np.asarray(rollout.t, float)[:, None],
        q_d=np.asarray(rollout.q_d, float),
        q_m=np.asarray(rollout.q_m if q_m is None else q_m, float),
        q=np.asarray(rollout.q, float),
        tau_cmd=tau,
        tau_app=tau_app,
        e=np.asarray(rollout.X, float)[:, :3] - np.asarray(rollout.X_d, float)[:, :3],
    )
    return np.concatenate([data[g] for g in GROUPS], axis=1)


def save_log(
    rollout, path, *, controller: str, gains: dict, scenario, robot=None, q_m=None, **extra
) -> tuple[str, str]:
    """Write a recorded Rollout (`simulate(..., record=True)`) to `path` (RUN.csv) and its header
    (RUN.json); returns both paths. q_m (N, 4): the measured joints (None: the Rollout's own
    `q_m`, what the controller read). controller, gains, scenario, robot: what the run used (the
    header keeps them, and controller_I_arm: the controller's model inertia of `simulate` on
    them, unless `extra` gives another). `extra` JSON items go in the header; without any, the
    header holds everything `tune.identify` needs. ValueError for a Rollout without trajectories."""
    if rollout.q is None:
        raise ValueError("save_log needs a recorded Rollout (simulate(..., record=True))")
    robot = robot or T3KR()
    table = _table_of(rollout, q_m, scenario)
    n, cols = table.shape[0], [c for g in GROUPS for c in columns(g)]
    header = {
        "format": FORMAT,
        "version": VERSION,
        "dt": float(np.asarray(rollout.t)[1] - np.asarray(rollout.t)[0]) if n > 1 else None,
        "n_samples": n,
        "joints": JOINTS,
        "columns": cols,
        "units": {g: u for g, (u, _) in GROUPS.items()},
        "controller": controller,
        "gains": gains_to_json(gains),
        "scenario": scenario_to_json(scenario),
        "robot": robot_to_json(robot),
        "controller_I_arm": float(controller_inertia(robot, scenario)),
        "task": {"a_max": float(scenario.a_max), "n_steps": n},
        "versions": versions(),
        **extra,
    }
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
    ValueError with one line naming the file and the problem. A UTF-8 byte-order mark before
    the column names (spreadsheets write one) is read past."""
    hp = header_path(path)
    header = read_json(hp, "log header")
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:  # a byte-order mark (Excel's) is not a column
            rows = list(csv.reader(f))
    except OSError as e:
        raise ValueError(f"cannot read log {path}: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise ValueError(f"log {path} is not a text CSV file") from None
    return check_log(header, rows, str(path))


def _table(names, body, bad, group_of) -> np.ndarray:
    """The (N, columns) float table of the CSV's data rows; ValueError (`bad`) naming the first
    row (1 = the first after the column names) that is ragged, holds a value that is not a
    number, NaN or an infinity, or a magnitude beyond LIMIT of its column's unit."""
    for k, r in enumerate(body):
        if len(r) != len(names):
            raise bad(f"row {k + 1} has {len(r)} values, not {len(names)} (a truncated or ragged row)")
    table = np.zeros((len(body), len(names)))
    for k, r in enumerate(body):
        for j, x in enumerate(r):
            try:
                table[k, j] = float(x)
            except ValueError:
                raise bad(f"row {k + 1}, column {names[j]}: {x.strip()[:40]!r} is not a number") from None
    nonfinite = ~np.all(np.isfinite(table), axis=1)
    if nonfinite.any():
        k = int(np.argmax(nonfinite))
        j = int(np.argmax(~np.isfinite(table[k])))
        raise bad(
            f"{int(nonfinite.sum())} row(s) hold NaN or infinite values (first: row {k + 1}, column "
            f"{names[j]} = {body[k][j].strip()[:40]})"
        )
    lim = np.array([LIMIT[GROUPS[group_of[c]][0]] for c in names])
    over = np.abs(table) > lim
    if over.any():
        k = int(np.argmax(over.any(1)))
        j = int(np.argmax(over[k]))
        unit = GROUPS[group_of[names[j]]][0]
        raise bad(
            f"row {k + 1}, column {names[j]}: {body[k][j].strip()[:40]} {unit} is beyond +-{lim[j]:g} {unit}, "
            "not a value of a robot's run"
        )
    return table


def _check_times(t, dt, bad) -> None:
    """ValueError (`bad`) unless t is strictly increasing, t_k = k dt within DT_TOL, dt > 0."""
    if np.any(np.diff(t) <= 0):
        raise bad(f"time is not strictly increasing (row {int(np.argmax(np.diff(t) <= 0)) + 2})")
    if not is_number(dt) or not dt > 0:
        raise bad(f"the header's dt must be a positive number of seconds, got {dt!r}")
    off = np.abs(t - t[0] - dt * np.arange(t.shape[0]))
    if t[0] != 0 or off.max() > DT_TOL:
        k = int(np.argmax(off)) if t[0] == 0 else 0
        raise bad(
            f"sample times do not match dt = {dt!r} s: row {k + 1} is at t = {t[k]!r} s, not {k * dt!r} s "
            f"(a log starts at t = 0 with one row every dt)"
        )


def check_log(header, rows, source: str = "log") -> Log:
    """A Log from a header dict and CSV rows (the first one the column names); ValueError naming
    `source` and the first problem: not a dcaljax log, units other than the format's (s, rad,
    N m, m), a number of joints other than 4, missing or unknown columns, a ragged or
    non-numeric row or a value beyond LIMIT (each named by row, column and value), NaN or
    infinite values, time not strictly increasing, steps other than the header's dt, a row
    count other than n_samples."""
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
    table = _table(names, body, bad, known)
    n = table.shape[0]
    if n < 2:
        raise bad(f"the log has {n} sample(s); at least 2 are needed")
    if header.get("n_samples") != n:
        raise bad(f"the log has {n} rows but its header says n_samples = {header.get('n_samples')!r}")
    t = table[:, names.index("t")]
    _check_times(t, header.get("dt"), bad)
    get = lambda g: table[:, [names.index(c) for c in columns(g)]] if columns(g)[0] in names else None
    return Log(header, t, get("q_d"), get("q_m"), get("tau_cmd"), get("q"), get("tau_app"), get("e"))
