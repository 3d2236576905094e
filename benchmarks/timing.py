"""Shared helpers of the benchmarks: timing (median, min-max), machine description, tasks."""

from __future__ import annotations

import os
import platform
import statistics
import subprocess
import time
from datetime import datetime, timezone

import jax

import dcaljax as dj
from dcaljax import cli
from dcaljax.model import trajectory as tr


def timed(fn, *args, repeats=5):
    """Run fn(*args) `repeats` times after one warm-up; seconds per run (list, wall clock)."""
    jax.block_until_ready(fn(*args))
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        out.append(time.perf_counter() - t0)
    return out


def compile_time(jitted, *args):
    """(compiled executable, seconds to lower and compile) of a jax.jit function for args."""
    t0 = time.perf_counter()
    c = jitted.lower(*args).compile()
    return c, time.perf_counter() - t0


def stats(ts):
    return {"median": statistics.median(ts), "min": min(ts), "max": max(ts), "n": len(ts)}


def rate(work, ts):
    """work / time: median and the range over the runs (min-max of the rate)."""
    return {"median": work / statistics.median(ts), "min": work / max(ts), "max": work / min(ts)}


def fmt_rate(r, unit=""):
    k = lambda v: f"{v / 1e3:,.1f} k" if v < 1e6 else f"{v / 1e6:,.2f} M"
    return f"{k(r['median'])}{unit} (range {k(r['min'])}-{k(r['max'])})"


def machine() -> dict:
    """CPU model, cores, `cli.provenance` (versions, commit, devices), date: what the results were measured on."""
    cpu = platform.processor() or "?"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    prov = {k: v for k, v in cli.provenance().items() if k != "config"}  # versions, commit, devices
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        **prov,
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "loadavg_at_start": None if load is None else [round(v, 2) for v in load],
    }


def s1_task(robot=None, n_steps=None, dtype=None):
    """(robot, scenario, task) of S1, the task truncated to n_steps (default: full horizon)."""
    robot = robot or dj.T3KR()
    sc = dj.scenario("S1")
    if dtype is not None:
        robot, sc = robot.astype(dtype), _float_as(sc, dtype)
    task = dj.pick_and_throw(sc.a_max, robot, n_steps=tr.default_horizon())
    if n_steps is not None:
        n = task.t.shape[0]
        task = jax.tree_util.tree_map(lambda a: a[:n_steps] if a.ndim and a.shape[0] == n else a, task)
    return robot, sc, task


def _float_as(tree, dtype):
    """The float leaves of `tree` (a Scenario) as `dtype`, the others unchanged."""
    import jax.numpy as jnp

    floating = lambda v: isinstance(v, float) or jnp.issubdtype(jnp.asarray(v).dtype, jnp.floating)
    return jax.tree_util.tree_map(lambda v: jnp.asarray(v, dtype) if floating(v) else v, tree)


def git_rev(path=".") -> str:
    try:
        return subprocess.run(
            ["git", "-C", path, "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "?"
