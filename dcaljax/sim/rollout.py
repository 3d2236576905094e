"""A simulated run as the metrics, plots, logs and studies read it: `Rollout`, built by name."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .summary import Summary


class Rollout(NamedTuple):
    """A simulated run. Trajectory fields (N, ...) are None when simulated with record=False.

    t (N,); q true joints, q_d desired (N, 4); X true pose, X_d desired, Xdot true velocity
    (N, 4); tau commanded joint torque (N, 4) N m; m_hat (N,) kg; Lambda_p, Lambda_v (N, 4);
    m_tp (N,) true platform mass; mask (N,); release_times (8,); target (3,); tau_limit ()
    joint-side limit; gear_ratio (); summary; diverged; tau_applied (N, 4) the torque reaching
    the joints at t_k (after saturation, delay and the current loop; None with record=False or
    without delay, current loop and elastic joints); q_m (N, 4) the joint positions the
    controller read (the encoder: rotor or link side, noise, counts; None with record=False).
    """

    t: jax.Array | None
    q: jax.Array | None
    q_d: jax.Array | None
    X: jax.Array | None
    X_d: jax.Array | None
    Xdot: jax.Array | None
    tau: jax.Array | None
    m_hat: jax.Array | None
    Lambda_p: jax.Array | None
    Lambda_v: jax.Array | None
    m_tp: jax.Array | None
    mask: jax.Array | None
    release_times: jax.Array
    target: jax.Array
    tau_limit: jax.Array
    gear_ratio: jax.Array
    summary: Summary
    diverged: jax.Array
    tau_applied: jax.Array | None = None
    q_m: jax.Array | None = None


def rollout(robot, task, src, lim, summary: Summary, ys=None) -> Rollout:
    """The Rollout of a run on `task` (reference source src, joint-side limit lim) from its final
    Summary and, when recorded, the step outputs ys (`step.Out` stacked over time)."""
    traj = {}
    if ys is not None:
        traj = dict(
            t=task.t,
            q=ys.q,
            q_d=task.q,
            X=ys.X,
            X_d=task.X,
            Xdot=ys.Xd,
            tau=ys.tau,
            m_hat=ys.log["m_hat"],
            Lambda_p=ys.log["Lambda_p"],
            Lambda_v=ys.log["Lambda_v"],
            m_tp=src.xs[3],  # the streamed reference's true platform mass
            mask=task.mask,
            tau_applied=ys.tau_j,
            q_m=ys.q_m,
        )
    else:
        traj = dict.fromkeys(
            ("t", "q", "q_d", "X", "X_d", "Xdot", "tau", "m_hat", "Lambda_p", "Lambda_v", "m_tp", "mask")
        )
    return Rollout(
        **traj,
        release_times=task.release_times,
        target=task.target,
        tau_limit=lim,
        gear_ratio=jnp.asarray(robot.gear_ratio, lim.dtype),
        summary=summary,
        diverged=summary.diverged,
    )
