"""Performance indices: eq. (15) RMSE_Tc (mm), eq. (16) RMSE_J (deg), torque peaks, landing error.

The closed loop accumulates a running `Summary` (`dcaljax.sim.summary`); the
indices read it, or a Rollout's trajectories where recorded, over the task's mask. A
diverged run gives NaN, never a number that could be averaged in unnoticed.
"""

from __future__ import annotations


import jax
import jax.numpy as jnp

from ..model.trajectory import ballistic_flight
from .rollout import Rollout


def _per_run(a, v):
    """a of shape () or (B,) (one rollout or a `simulate_batch` batch) broadcast over v's own axes."""
    return jnp.reshape(a, jnp.shape(a) + (1,) * (jnp.ndim(v) - jnp.ndim(a)))


def _nan_if_diverged(out: Rollout, v):
    return jnp.where(_per_run(out.diverged, v), jnp.nan, v)


def summary_rmse(s):
    """(RMSE_Tc in mm, RMSE_J in deg) from a running Summary, eqs. (15)-(16); no divergence flag."""
    return 1e3 * jnp.sqrt(s.se_cart / s.n), jnp.rad2deg(jnp.sqrt(s.se_joint / s.n))


def rmse_cartesian(out: Rollout):
    """RMSE_Tc = sqrt(mean(e_x^2 + e_y^2 + e_z^2)) in mm, eq. (15)."""
    if out.X is not None:
        e = (out.X - out.X_d)[..., :3]
        v = 1e3 * jnp.sqrt(jnp.sum(out.mask * jnp.sum(e * e, -1), -1) / jnp.sum(out.mask, -1))
    else:
        v = summary_rmse(out.summary)[0]
    return _nan_if_diverged(out, v)


def rmse_cartesian_measured(out: Rollout):
    """RMSE_Tc as the encoders see it (mm): eq. (15) with the platform pose the forward model gives
    for the joints the controller read (noise, encoder counts, the joints' deflection on two-mass
    joints with the rotor encoder) instead of the true platform. From the running Summary."""
    s = out.summary
    return _nan_if_diverged(out, 1e3 * jnp.sqrt(s.se_cart_m / s.n))


def rmse_joint(out: Rollout):
    """RMSE_J = sqrt(mean(sum_i e_qi^2)) in deg, eq. (16)."""
    if out.q is not None:
        e = out.q - out.q_d
        v = jnp.rad2deg(jnp.sqrt(jnp.sum(out.mask * jnp.sum(e * e, -1), -1) / jnp.sum(out.mask, -1)))
    else:
        v = summary_rmse(out.summary)[1]
    return _nan_if_diverged(out, v)


def peak_torque(out: Rollout, motor_side: bool = True):
    """Max |tau_i| over the task per joint (4,); motor side (tau / N) by default, N m."""
    v = out.summary.tau_peak / (_per_run(out.gear_ratio, out.summary.tau_peak) if motor_side else 1.0)
    return _nan_if_diverged(out, v)


def saturation_fraction(out: Rollout):
    """Fraction of the task's samples where some commanded |tau_i| reaches the limit."""
    return _nan_if_diverged(out, out.summary.sat_steps / out.summary.n)


def landing_points(out: Rollout):
    """Where each thrown object lands (8, 3): ballistic flight from the *actual* platform
    state at its release, down to the target's height. One rollout; vmap for a batch."""
    z_f = out.target[2]
    return jax.vmap(lambda s: ballistic_flight(s[:3], s[4:7], z_f)[0])(out.summary.release_state)


def landing_error(out: Rollout):
    """Horizontal distance (mm) of each object's landing point from P_f, (8,). vmap for a batch."""
    d = landing_points(out)[:, :2] - out.target[:2]
    return _nan_if_diverged(out, 1e3 * jnp.linalg.norm(d, axis=-1))
