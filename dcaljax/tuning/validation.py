"""Held-out hardware Monte Carlo of tuned gains: the tuner's own proof that they survive the plant.

    runs = held_out(robot, law, gains, scs, key)    per-draw RMSE_Tc, peak motor torque, diverged
    s = summarize(runs, tau_max)                     mean / p95 / max RMSE_Tc, diverged, within limit

Draw i runs its own P&T task (at its a_max) with the noise key fold_in(key, i), as in
`dcaljax.studies.montecarlo`, record=False, vmapped in chunks sharded over the host devices; gains may
be scheduled (`schedule`), which the Monte Carlo module does not run.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

import dcaljax as dj
from dcaljax.sim.plant import substeps_for
from dcaljax.model.trajectory import default_horizon, task_plan


def _one(robot, controller, gains, sc, key, n_steps, schedule, substeps):
    task = task_plan(sc.a_max, robot, n_steps=n_steps)
    out = dj.simulate(robot, controller, gains, sc, key, task, record=False, schedule=schedule, substeps=substeps)
    rc = dj.rmse_cartesian(out)
    bad = out.diverged | ~jnp.isfinite(rc)
    return {
        "rmse_tc": jnp.where(bad, jnp.nan, rc),
        "peak_motor": jnp.where(bad, jnp.nan, jnp.max(dj.peak_torque(out))),
        "diverged": bad,
    }


@partial(jax.jit, static_argnums=(1, 5, 6, 7))
def _chunk(robot, controller, gains, scs, keys, n_steps, schedule, substeps):
    return jax.vmap(lambda s, k: _one(robot, controller, gains, s, k, n_steps, schedule, substeps))(scs, keys)


def held_out(
    robot,
    controller: str,
    gains: dict,
    scs,
    key,
    *,
    n_steps: int | None = None,
    schedule: str | None = None,
    chunk: int = 64,
    substeps: int | None = None,
    progress=None,
) -> dict:
    """Per-draw metrics (numpy (n,)) of `gains` on the batched Scenario scs with noise keys
    fold_in(key, i): rmse_tc (mm, NaN if diverged), peak_motor (N m, max over joints), diverged.
    progress(done, total) after each chunk. Not jittable (it loops over chunks on the host)."""
    n = int(np.shape(scs.a_max)[0])
    c = max(1, min(int(chunk), n))
    nd = jax.device_count()
    c = -(-c // nd) * nd
    n_steps = int(n_steps or default_horizon())
    sub = substeps or substeps_for(robot, scs)
    g = {k: jnp.asarray(v, float) for k, v in gains.items()}
    host = jax.tree_util.tree_map(np.asarray, scs)
    parts = []
    for start in range(0, n, c):
        idx = np.minimum(np.arange(start, start + c), n - 1)  # the last chunk padded with its last draw
        sc_b = jax.tree_util.tree_map(lambda a: a[idx], host)
        keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.asarray(idx))
        sc_b, keys = dj.shard_batch((sc_b, keys), c)
        m = min(c, n - start)
        parts.append(
            {k: np.asarray(v)[:m] for k, v in _chunk(robot, controller, g, sc_b, keys, n_steps, schedule, sub).items()}
        )
        if progress is not None:
            progress(start + m, n)
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def summarize(runs: dict, tau_max: float) -> dict:
    """n, n_diverged, RMSE_Tc mean / p95 (linear interpolation) / max over the draws that did not
    diverge (None if all did), p95 / mean, and within_limit: the fraction of all draws that did
    not diverge and kept the peak motor torque <= tau_max."""
    div = np.asarray(runs["diverged"], bool)
    rm = np.asarray(runs["rmse_tc"], float)[~div]
    pk = np.asarray(runs["peak_motor"], float)
    ok = ~div & (np.where(div, np.inf, pk) <= tau_max)
    st = lambda f: float(f(rm)) if rm.size else None
    mean, p95 = st(np.mean), st(lambda x: np.percentile(x, 95))
    return dict(
        n=int(div.size),
        n_diverged=int(div.sum()),
        rmse_tc_mean=mean,
        rmse_tc_p95=p95,
        rmse_tc_max=st(np.max),
        p95_over_mean=(p95 / mean if mean else None),
        within_limit=float(ok.mean()),
        peak_motor_max=float(np.max(pk[~div])) if (~div).any() else None,
    )


def k01(controller: str) -> dict:
    """Table 2 with K x 0.1 (the stable reference of docs/RESULTS.md sections 3 and 7)."""
    g = dict(dj.paper_gains(controller))
    return {**g, "K": 0.1 * g["K"]} if "K" in g else g
