"""The files that let a tuning run resume: checkpoint.json (the loop state of each law), its
check against the run's configuration before any step, and history.csv."""

from __future__ import annotations

import csv
import math
import os
from typing import Optional

from dcaljax import cli
from dcaljax.files.json_file import is_number

from .config import Config, space_of

CHECKPOINT = "checkpoint.json"
CONFIG = "config.json"
RESULTS = "results.json"
KEYS = ("method", "step", "m", "init_u", "best_u", "best_loss", "best_step", "history", "elapsed_s", "stopped")


def law_dir(cfg: Config, name: str) -> str:
    """The subfolder of law `name` inside the output folder ('' for a single law)."""
    return name + "/" if len(cfg.controllers) > 1 else ""


def check_folder(cfg: Config, folder: str, remedy: str) -> dict:
    """Check every law's checkpoint (and results) in `folder` against cfg before any step:
    readable, of cfg's method, law and number of gains, consistent in itself. Returns
    {law: checkpoint state or None}. UsageError naming the file and `remedy` otherwise."""
    states = {}
    for name in cfg.controllers:
        d = os.path.join(folder, law_dir(cfg, name))
        ck = os.path.join(d, CHECKPOINT)
        states[name] = None
        if os.path.exists(ck):
            s = cli.read_json(ck, remedy, "file")
            bad = problem(s, cfg, name, space_of(cfg, name).size)
            if bad:
                raise cli.UsageError(
                    f"{ck} does not belong to the run of {os.path.join(folder, CONFIG)}: {bad}; {remedy}"
                )
            states[name] = s
        res = os.path.join(d, RESULTS)
        if os.path.exists(res):
            r = cli.read_json(res, remedy, "file")
            if not isinstance(r, dict) or r.get("controller") != name or not isinstance(r.get("steps"), int):
                raise cli.UsageError(f"{res} is not the results of {name} in this run; {remedy}")
            if states[name] is None:
                raise cli.UsageError(f"{res} has no {CHECKPOINT} beside it; {remedy}")
    return states


def problem(s, cfg: Config, name: str, size: int) -> Optional[str]:
    """What is wrong with checkpoint state s for law `name` of cfg (None: nothing)."""
    if not isinstance(s, dict):
        return "not a checkpoint (a JSON object was expected)"
    missing = [k for k in KEYS if k not in s]
    if missing:
        return f"missing {', '.join(missing)}"
    if s["method"] != cfg.method:
        return f"it is a checkpoint of --method {s['method']}, the run's is {cfg.method}"
    if s.get("controller", name) != name:
        return f"it is a checkpoint of {s['controller']}, not of {name}"
    for k in ("best_u", "init_u"):
        v = s[k]
        if not isinstance(v, list) or len(v) != size or not all(map(is_number, v)):
            return f"{k} is not {size} numbers (the gains of {name} in this run)"
    if not isinstance(s["m"], dict) or len(s["m"].get("u", ())) != size:
        return f"the method state does not hold {size} gains"
    where = non_finite(s)
    if where:
        return f"it holds a non-finite number (NaN or infinity) at {where}"
    st = s["step"]
    if not isinstance(st, int) or isinstance(st, bool) or st < 0:
        return f"step {st!r} is not a non-negative integer"
    if not isinstance(s["history"], list) or len(s["history"]) != st + 1:
        return f"its history does not hold steps 0..{st}"
    return None


def non_finite(x, at="") -> str | None:
    """The path (e.g. 'm.u[3]') of the first NaN or infinity in a JSON document (None: none)."""
    if isinstance(x, float) and not math.isfinite(x):
        return at or "the top level"
    items = x.items() if isinstance(x, dict) else enumerate(x) if isinstance(x, list) else ()
    for k, v in items:
        w = non_finite(v, f"{at}[{k}]" if isinstance(k, int) else f"{at}.{k}" if at else str(k))
        if w:
            return w
    return None


def resume_folder(resume: str, prog: str, given) -> tuple:
    """--resume DIR: UsageError for the options `given` (names) that would change the run, else
    (its OutputFolder, the folder holding the run: DIR.partial while unfinished, else DIR)."""
    if given:
        raise cli.UsageError(
            f"--resume takes its settings from the run's {CONFIG}; do not pass "
            + ", ".join("--" + k.replace("_", "-") for k in given)
        )
    out = cli.OutputFolder(resume, prog, resume=True, option="--resume")
    return out, (out.partial if os.path.isdir(out.partial) else out.path)


def over_interrupted(out, resume: str, prog: str):
    """The OutputFolder to resume in: over DIR when DIR stands beside DIR.partial (an interrupted
    --overwrite of DIR) and holds only what `prog` wrote (else UsageError), else `out`."""
    if not (os.path.isdir(out.path) and os.listdir(out.path)):
        return out
    check_own(out.path, prog, "--resume", out.partial)
    return cli.OutputFolder(resume, prog, resume=True, overwrite=True, option="--resume")


def check_own(path: str, prog: str, why: str, partial: str) -> None:
    """UsageError unless `path` holds only what `prog` wrote (checked before anything is moved)."""
    bad = cli.foreign(path, prog)
    if bad is None or bad:
        what = f"holds {', '.join(bad[:3])}{' and more' if len(bad) > 3 else ''}" if bad else "has no manifest"
        raise cli.UsageError(
            f"{why} refused: {path} {what}, which {prog} did not write; move that away first "
            f"(nothing was changed{'; the work is in ' + partial if os.path.isdir(partial) else ''})"
        )


def check_finite(folder: str, names, remedy: str) -> None:
    """UsageError naming the first JSON file of `names` in `folder` holding a NaN or infinity."""
    for n in names:
        p = os.path.join(folder, n)
        if n.endswith(".json") and os.path.exists(p):
            where = non_finite(cli.read_json(p, remedy))
            if where:
                raise cli.UsageError(f"{p} holds a non-finite number (NaN or infinity) at {where}; {remedy}")


def write_history(f, history):
    """history.csv (one row per step, the union of the rows' keys as columns) into open file f."""
    cols = []
    for row in history:
        cols += [k for k in row if k not in cols]
    w = csv.DictWriter(f, cols, restval="")
    w.writeheader()
    for row in history:
        w.writerow({k: (f"{v:.10g}" if isinstance(v, float) else v) for k, v in row.items()})
