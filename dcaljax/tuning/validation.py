"""Held-out hardware Monte Carlo of tuned gains: the tuner's own proof that they survive the plant.

    runs = held_out(robot, law, gains, scs, key)    per-draw RMSE_Tc, peak motor torque, diverged
    s = summarize(runs, tau_max)                     mean / p95 / max RMSE_Tc, diverged, within limit

Draw i runs its own P&T task (at its a_max) with the noise key fold_in(key, i), as in
`dcaljax.studies.montecarlo`, record=False, through the one batched driver (`batch.run_batch`);
gains may be scheduled (`schedule`).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

import dcaljax as dj
from dcaljax.mujoco.loop import BATCH
from dcaljax.studies.batch import run_batch
from dcaljax.studies.statistics import describe


def draw_metrics(out, task):
    """What the validation keeps of a draw (`run_batch`'s reducer): RMSE_Tc of the true platform
    and through FK of the measured joints (NaN if diverged), the peak motor torque (max over
    joints), diverged."""
    rc = dj.rmse_cartesian(out)
    bad = out.diverged | ~jnp.isfinite(rc)
    return {
        "rmse_tc": jnp.where(bad, jnp.nan, rc),
        "rmse_tc_measured": jnp.where(bad, jnp.nan, dj.rmse_cartesian_measured(out)),
        "peak_motor": jnp.where(bad, jnp.nan, jnp.max(dj.peak_torque(out))),
        "diverged": bad,
    }


def held_out(
    robot,
    controller: str,
    gains: dict,
    scs,
    key,
    *,
    n_steps: int | None = None,
    schedule: str | None = None,
    chunk: int | None = None,
    substeps: int | None = None,
    progress=None,
    mujoco: str | None = None,
) -> dict:
    """Per-draw metrics (numpy (n,)) of `gains` on the batched Scenario scs with noise keys
    fold_in(key, i): rmse_tc (mm, NaN if diverged), peak_motor (N m, max over joints), diverged
    (`batch.run_batch` in chunks of `chunk`, default 64, on MuJoCo `mujoco.loop.BATCH`; `mujoco`: on the
    MuJoCo robot of that mass model).
    progress(done, total) after each chunk. Not jittable (it loops over chunks on the host)."""
    n = int(np.shape(scs.a_max)[0])
    prog = None if progress is None else (lambda d, total, _: progress(d, total))
    runs, _ = run_batch(
        robot,
        controller,
        gains,
        scs,
        key,
        n,
        n_steps=n_steps,
        chunk=chunk or (BATCH if mujoco else 64),
        schedule=schedule,
        substeps=substeps,
        reduce=draw_metrics,
        progress=prog,
        mujoco=mujoco,
    )
    return runs


def summarize(runs: dict, tau_max: float) -> dict:
    """n, n_diverged, RMSE_Tc mean / p95 (linear interpolation) / max over the draws that did not
    diverge (None if all did), the mean of RMSE_Tc through FK of the measured joints, p95 / mean, and within_limit: the fraction of all draws that did
    not diverge and kept the peak motor torque <= tau_max."""
    div = np.asarray(runs["diverged"], bool)
    pk = np.asarray(runs["peak_motor"], float)
    ok = ~div & (np.where(div, np.inf, pk) <= tau_max)
    d = describe(np.asarray(runs["rmse_tc"], float)[~div], ("mean", "p95", "max"))
    dm = describe(np.asarray(runs.get("rmse_tc_measured", np.full(div.size, np.nan)), float)[~div], ("mean",))
    mean, p95 = d["mean"], d["p95"]
    return dict(
        n=int(div.size),
        n_diverged=int(div.sum()),
        rmse_tc_mean=mean,
        rmse_tc_p95=p95,
        rmse_tc_max=d["max"],
        rmse_tc_measured_mean=dm["mean"],
        p95_over_mean=(p95 / mean if mean else None),
        within_limit=float(ok.mean()),
        peak_motor_max=float(np.max(pk[~div])) if (~div).any() else None,
    )


def k01(controller: str) -> dict:
    """Table 2 with K x 0.1 (the stable reference of docs/RESULTS.md sections 3 and 7)."""
    g = dict(dj.paper_gains(controller))
    return {**g, "K": 0.1 * g["K"]} if "K" in g else g
