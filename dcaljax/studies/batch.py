"""Batched rollouts sharded over every device: the library's entry point for many runs at once.

    import dcaljax as dj
    dj.use_cpu_devices()                      # first thing in a program: one host device per core
    keys = jax.random.split(jax.random.key(0), 256)
    s = dj.simulate_batch(dj.T3KR(), "rdcal_ag", dj.paper_gains("rdcal_ag"), dj.scenario("S1"), keys)
    dj.rmse_cartesian(s)                      # (256,) mm, one per noise key

Runs are vmapped and their batch axis sharded over `jax.devices()` (a 1-D mesh), padded to a
multiple of the device count; run i's numbers depend only on its own inputs, not on the batch
size or the device count.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from ..checks import positive_int
from ..sim import controllers as ctl
from ..devices import batch_sharding, pad_index, put_batch
from ..model.robot import T3KR
from ..sim.scenarios import Scenario, validate
from ..sim.plant import substeps_for
from ..sim.rollout import Rollout
from ..sim.simulation import simulate_jit
from ..model.trajectory import Task, TaskPlan, default_horizon, task_plan


def _typed(keys):
    keys = jnp.asarray(keys) if not isinstance(keys, jax.Array) else keys
    if jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key):
        return keys
    if keys.dtype != jnp.uint32 or keys.ndim not in (1, 2) or keys.shape[-1] != 2:
        raise ValueError(f"keys must be PRNG keys (jax.random.key / split), got {keys.dtype} {keys.shape}")
    return jax.random.wrap_key_data(keys)  # legacy uint32 keys (jax.random.PRNGKey)


def _batch_size(scenarios: Scenario, keys) -> tuple[int | None, int | None]:
    nk = int(keys.shape[0]) if keys.ndim == 1 else None
    ns = int(np.shape(scenarios.a_max)[0]) if np.ndim(scenarios.a_max) == 1 else None
    return ns, nk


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
    devices=None,
) -> Rollout:
    """B record=False rollouts of one law with one set of gains, sharded over `devices`.

    scenarios: a batched Scenario (leading axis B, e.g. `sample_scenarios` or `scenarios.stack`)
    or one Scenario shared by every run; keys: B noise keys (`jax.random.split`), or one key,
    which gives run i the key fold_in(key, i) (then B comes from the scenarios). task: None
    (each run's P&T task at its own a_max, evaluated inside the loop, on `n_steps` samples,
    default the full task) or a Task / TaskPlan shared by every run. devices: default
    jax.devices(). Returns the batched Rollout (summary and diverged with a leading axis B);
    `rmse_cartesian`, `rmse_joint`, `peak_torque`, `saturation_fraction` apply to it directly
    (`landing_error` is per rollout: vmap it).
    Not jittable (it places data on devices); its inputs can be traced only as a whole
    under `jax.jit` of the caller, where the sharding is the caller's. ValueError for bad
    names, gains, scenarios (naming the field), mismatched batch sizes or an empty batch.
    """
    ctl.check_name(controller)
    ctl.validate_gains(controller, gains)
    validate(scenarios)
    keys = _typed(keys)
    if keys.ndim > 1:
        raise ValueError(f"keys must be one key or a 1-D array of keys, got shape {keys.shape}")
    ns, nk = _batch_size(scenarios, keys)
    if ns is None and nk is None:
        raise ValueError("give a batched Scenario (leading axis B) or B keys (jax.random.split(key, B))")
    if ns is not None and nk is not None and ns != nk:
        raise ValueError(f"{ns} scenarios but {nk} keys")
    B = ns if ns is not None else nk
    if B == 0:
        raise ValueError("empty batch")
    if task is not None and not isinstance(task, (Task, TaskPlan)):
        raise ValueError(f"task must be None, a Task or a TaskPlan, got {type(task).__name__}")
    if task is not None and n_steps is not None:
        raise ValueError("n_steps sets the horizon of the runs' own tasks; a given task has its own")
    positive_int(n_steps, "n_steps", none_ok=True)
    if ns is None:  # one shared scenario
        if task is None:
            task = task_plan(scenarios.a_max, robot, n_steps=n_steps or default_horizon())
    if nk is None:
        keys = jax.vmap(lambda i: jax.random.fold_in(keys, i))(jnp.arange(B))
    if substeps is None:
        substeps = substeps_for(robot, scenarios, None if task is None else task.dt)
    devices = list(devices or jax.devices())
    Bp = -(-B // len(devices)) * len(devices)  # padded to a multiple of the device count: sharded over all
    sh, idx = batch_sharding(Bp, devices), pad_index(B, Bp)
    put = lambda tree: put_batch(jax.tree_util.tree_map(lambda a: jnp.asarray(a)[idx] if Bp > B else a, tree), sh)
    sc_b = put(scenarios) if ns is not None else scenarios
    keys_b = put(keys)
    g = {k: jnp.asarray(v, float) for k, v in gains.items()}
    out = _batched(
        robot,
        controller,
        g,
        sc_b,
        keys_b,
        task,
        ns is not None,
        int(n_steps or default_horizon()),
        exact_sign,
        int(substeps),
    )
    return jax.tree_util.tree_map(lambda a: a[:B] if Bp > B else a, out)


@partial(jax.jit, static_argnums=(1, 6, 7, 8, 9))
def _batched(robot, controller, gains, scenarios, keys, task, per_run, n_steps, exact_sign, n_sub):
    def one(sc, key):
        t = task_plan(sc.a_max, robot, n_steps=n_steps) if task is None else task
        return simulate_jit(robot, controller, gains, sc, key, t, exact_sign=exact_sign, record=False, substeps=n_sub)

    return jax.vmap(one, in_axes=(0 if per_run else None, 0))(scenarios, keys)
