"""Batched rollouts sharded over every device: the one driver behind every study of many runs.

    import dcaljax as dj
    dj.use_cpu_devices()                      # first thing in a program: one host device per core
    keys = jax.random.split(jax.random.key(0), 256)
    s = dj.simulate_batch(dj.T3KR(), "rdcal_ag", dj.paper_gains("rdcal_ag"), dj.scenario("S1"), keys)
    dj.rmse_cartesian(s)                      # (256,) mm, one per noise key

`run_batch` vmaps record=False runs in chunks of fixed size (bounded memory, one compilation),
pads the last chunk with its last run, shards each chunk's batch axis over `jax.devices()` (a
1-D mesh), gives run i the noise key fold_in(key, i) (or its own key), runs gains scheduled over
the task's phases where asked, and keeps of each run what a reducer returns (all of its Rollout
by default). `simulate_batch`, the Monte Carlo study, the tuner's held-out validation and its
margins' probe all run through it; run i's numbers depend only on its own inputs, not on the
batch size, the chunk size or the device count.
"""

from __future__ import annotations

import time
from functools import partial
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..checks import positive_int
from ..devices import batch_sharding, pad_index, put_batch
from ..model.robot import T3KR
from ..model.trajectory import Task, TaskPlan, default_horizon, task_plan
from ..mujoco.loop import mujoco_reduced
from ..sim import controllers as ctl
from ..sim.plant import substeps_for
from ..sim.rollout import Rollout
from ..sim.scenarios import Scenario, validate
from ..sim.simulation import schedule_phases, simulate_jit


MUJOCO_RUNS = 32  # MuJoCo runs stepped together (their streamed references: ~3 MB each)


def whole(out: Rollout, task) -> Rollout:
    """The default reducer: a run's whole (record=False) Rollout."""
    return out


def chunk_size(n: int, chunk: int | None, n_devices: int) -> int:
    """Runs per vmapped call: min(chunk or n, n) rounded up to a multiple of the device count."""
    positive_int(chunk, "chunk", none_ok=True, hint=" or None")
    c = min(chunk or n, n)
    return -(-c // n_devices) * n_devices


@partial(jax.jit, static_argnames=("controller", "per_run", "n_steps", "exact_sign", "substeps", "schedule", "reduce"))
def _chunk(robot, controller, gains, scs, keys, task, *, per_run, n_steps, exact_sign, substeps, schedule, reduce):
    def one(sc, key):
        t = task_plan(sc.a_max, robot, n_steps=n_steps) if task is None else task  # planned in the loop
        out = simulate_jit(
            robot,
            controller,
            gains,
            sc,
            key,
            t,
            exact_sign=exact_sign,
            record=False,
            substeps=substeps,
            schedule=schedule,
        )
        return reduce(out, t)

    return jax.vmap(one, in_axes=(0 if per_run else None, 0))(scs, keys)


def _gather(x):
    """A chunk's result on the host: all-gathered across processes (a multi-process run)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def _key_at(keys, idx):
    """The noise keys of runs idx: fold_in(keys, i) of one key, or the runs' own keys."""
    if keys.ndim == 0:
        return jax.vmap(lambda i: jax.random.fold_in(keys, i))(jnp.asarray(idx))
    return keys[jnp.asarray(idx)]


def run_batch(
    robot: T3KR,
    controller: str,
    gains: dict,
    scenarios: Scenario,
    keys,
    n: int,
    *,
    task=None,
    n_steps: int | None = None,
    chunk: int | None = None,
    schedule: str | None = None,
    exact_sign: bool = False,
    substeps: int | None = None,
    reduce: Callable = whole,
    devices=None,
    done: dict | None = None,
    on_chunk: Callable | None = None,
    progress: Callable | None = None,
    host: bool = True,
    mujoco: str | None = None,
    should_stop: Callable | None = None,
) -> tuple[dict, dict]:
    """n record=False runs of one law with one set of gains, in chunks (module doc).

    scenarios: batched (leading axis n) or one Scenario shared by every run; keys: one key (run i
    gets fold_in(key, i)) or n keys; task: None (each run's P&T task at its a_max on `n_steps`
    samples, planned inside the loop) or a Task / TaskPlan shared by every run; chunk: runs per
    vmapped call (None: all), rounded up to a multiple of the device count; schedule: `simulate`'s;
    substeps: None, those of the stiffest run (`substeps_for`); reduce(rollout, task) -> pytree: what is kept of each run
    (static: one compilation per reducer). done: {start: chunk result} computed before (same
    chunk size and devices), not run again; on_chunk(start, result) after each chunk run here;
    progress(done, n, elapsed_s) after each chunk. host: numpy results, all-gathered across
    processes (False: the device arrays, one chunk only). mujoco: None (the library's plant) or a
    MuJoCo mass model ("paper", "full": `dcaljax.mujoco.loop`, a MuJoCo model per run; should_stop()
    polled every 256 periods, `mujoco.loop.Stopped` once true: finished chunks kept). Returns (the
    reducer's pytree, leading axis n; {"compile_s", "run_s", "ran"}). Inputs are not checked here."""
    devices = list(devices or jax.devices())
    c = chunk_size(n, chunk, len(devices))
    starts, done = range(0, n, c), dict(done or {})
    g = {k: jnp.asarray(v, float) for k, v in gains.items()}
    todo = [s for s in starts if s not in done]
    common = (robot, controller, g, scenarios, keys, n, c)
    kw = dict(n_steps=int(n_steps or default_horizon()), schedule=schedule, exact_sign=exact_sign, reduce=reduce)
    t0 = time.perf_counter()
    if mujoco is None:
        run = _jax_runner(*common, task, substeps, devices, todo, **kw)
    else:
        run = _mujoco_runner(*common, mujoco, should_stop=should_stop, **kw)
    t1 = time.perf_counter()
    for start in todo:
        m = min(c, n - start)
        done[start] = jax.tree_util.tree_map(lambda a: _gather(a)[:m] if host else a[:m], run(start))
        if on_chunk is not None:
            on_chunk(start, done[start])
        if progress is not None:
            progress(sum(min(c, n - s) for s in done), n, time.perf_counter() - t1)
    timing = dict(compile_s=t1 - t0, run_s=time.perf_counter() - t1, ran=sum(min(c, n - s) for s in todo))
    parts = [done[s] for s in starts]
    return (parts[0] if len(parts) == 1 else jax.tree_util.tree_map(lambda *a: np.concatenate(a), *parts)), timing


def _jax_runner(robot, controller, g, scenarios, keys, n, c, task, substeps, devices, todo, *, n_steps, **kw):
    """start -> the reduced chunk of c runs from `start` on the library's plant (compiled here, on
    the first chunk to run, for the chunk's shapes: one program for every chunk)."""
    per_run = np.ndim(scenarios.a_max) == 1
    sub = substeps if substeps is not None else substeps_for(robot, scenarios, None if task is None else task.dt)
    batch = _batcher(scenarios, keys, n, c, per_run, batch_sharding(c, devices))
    if not todo:
        return None
    first = batch(todo[0])
    fn = _chunk.lower(robot, controller, g, *first, task, per_run=per_run, n_steps=n_steps, substeps=int(sub), **kw)
    fn = fn.compile()
    return lambda start: fn(robot, g, *(first if start == todo[0] else batch(start)), task)


def _mujoco_runner(
    robot, controller, g, scenarios, keys, n, c, masses, *, should_stop, n_steps, schedule, exact_sign, reduce
):
    """start -> the reduced chunk of the runs from `start` on MuJoCo robots of mass model `masses`
    (`dcaljax.mujoco.loop`: one process, a thread per core; no padding), MUJOCO_RUNS at a time (the
    streamed reference of a run holds the whole task)."""
    host = jax.tree_util.tree_map(np.asarray, scenarios)

    def part(idx):
        sc = jax.tree_util.tree_map(lambda a: a[idx], host)
        return mujoco_reduced(
            robot, controller, g, sc, _key_at(keys, idx), len(idx), masses=masses, n_steps=n_steps,
            schedule=schedule, exact_sign=exact_sign, reduce=reduce, should_stop=should_stop,
        )  # fmt: skip

    def run(start):
        idx = np.arange(start, min(start + c, n))
        parts = [part(idx[i : i + MUJOCO_RUNS]) for i in range(0, len(idx), MUJOCO_RUNS)]
        return jax.tree_util.tree_map(lambda *a: np.concatenate([np.asarray(x) for x in a]), *parts)

    return run


def _batcher(scenarios, keys, n: int, c: int, per_run: bool, sharding):
    """start -> (scenarios, keys) of the chunk of c runs from `start`, placed along `sharding`; a
    last short chunk repeats the last run."""
    host = jax.tree_util.tree_map(np.asarray, scenarios) if per_run else scenarios

    def batch(start):
        idx = pad_index(n, c, start)
        sc = put_batch(jax.tree_util.tree_map(lambda a: a[idx], host), sharding) if per_run else scenarios
        k = _key_at(keys, idx)  # placed as host data, shard by shard: a device array cannot span processes
        return sc, jax.random.wrap_key_data(
            put_batch(np.asarray(jax.random.key_data(k)), sharding), impl=jax.random.key_impl(k)
        )

    return batch


def _typed(keys):
    keys = jnp.asarray(keys) if not isinstance(keys, jax.Array) else keys
    if jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key):
        return keys
    if keys.dtype != jnp.uint32 or keys.ndim not in (1, 2) or keys.shape[-1] != 2:
        raise ValueError(f"keys must be PRNG keys (jax.random.key / split), got {keys.dtype} {keys.shape}")
    return jax.random.wrap_key_data(keys)  # legacy uint32 keys (jax.random.PRNGKey)


def _batch_size(scenarios: Scenario, keys) -> int:
    """The batch size B of scenarios (leading axis) and/or keys; ValueError where they disagree."""
    nk = int(keys.shape[0]) if keys.ndim == 1 else None
    ns = int(np.shape(scenarios.a_max)[0]) if np.ndim(scenarios.a_max) == 1 else None
    if ns is None and nk is None:
        raise ValueError("give a batched Scenario (leading axis B) or B keys (jax.random.split(key, B))")
    if ns is not None and nk is not None and ns != nk:
        raise ValueError(f"{ns} scenarios but {nk} keys")
    B = ns if ns is not None else nk
    if B == 0:
        raise ValueError("empty batch")
    return B


def simulate_batch(
    robot: T3KR,
    controller: str,
    gains: dict,
    scenarios: Scenario,
    keys,
    task=None,
    *,
    n_steps: int | None = None,
    exact_sign: bool = False,
    substeps: int | None = None,
    schedule: str | None = None,
    devices=None,
) -> Rollout:
    """B record=False rollouts of one law with one set of gains, sharded over `devices` (`run_batch`
    in one chunk).

    scenarios: a batched Scenario (leading axis B, e.g. `sample_scenarios` or `scenarios.stack`)
    or one Scenario shared by every run; keys: B noise keys (`jax.random.split`), or one key,
    which gives run i the key fold_in(key, i) (then B comes from the scenarios). task: None
    (each run's P&T task at its own a_max, evaluated inside the loop, on `n_steps` samples,
    default the full task) or a Task / TaskPlan shared by every run. schedule: gains scheduled
    over the task's phases (`simulate`). devices: default jax.devices(). Returns the batched
    Rollout (summary and diverged with a leading axis B); `rmse_cartesian`, `rmse_joint`,
    `peak_torque`, `saturation_fraction` apply to it directly (`landing_error` is per rollout:
    vmap it). Not jittable (it places data on devices); its inputs can be traced only as a whole
    under `jax.jit` of the caller, where the sharding is the caller's. ValueError for bad names,
    gains, scenarios (naming the field), mismatched batch sizes or an empty batch.
    """
    ctl.check_name(controller)
    ctl.validate_gains(controller, gains, phases=schedule_phases(schedule))
    validate(scenarios)
    keys = _typed(keys)
    if keys.ndim > 1:
        raise ValueError(f"keys must be one key or a 1-D array of keys, got shape {keys.shape}")
    B = _batch_size(scenarios, keys)
    if task is not None and not isinstance(task, (Task, TaskPlan)):
        raise ValueError(f"task must be None, a Task or a TaskPlan, got {type(task).__name__}")
    if task is not None and n_steps is not None:
        raise ValueError("n_steps sets the horizon of the runs' own tasks; a given task has its own")
    positive_int(n_steps, "n_steps", none_ok=True)
    if np.ndim(scenarios.a_max) == 0 and task is None:  # one shared scenario: one shared plan
        task = task_plan(scenarios.a_max, robot, n_steps=n_steps or default_horizon())
    out, _ = run_batch(
        robot,
        controller,
        gains,
        scenarios,
        keys,
        B,
        task=task,
        n_steps=n_steps,
        schedule=schedule,
        exact_sign=exact_sign,
        substeps=substeps,
        devices=devices,
        host=False,
    )
    return out
