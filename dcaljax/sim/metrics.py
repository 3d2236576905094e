"""Performance indices: eq. (15) RMSE_Tc (mm), eq. (16) RMSE_J (deg), torque peaks, landing error.

The closed loop accumulates a running `Summary` (`summary_init`, `summary_update`); the
indices read it, or a Rollout's trajectories where recorded, over the task's mask. A
diverged run gives NaN, never a number that could be averaged in unnoticed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp

from ..model.trajectory import ballistic_flight

if TYPE_CHECKING:
    from .simulation import Rollout

DIVERGENCE_RAD = 0.2  # a joint error above this (or a non-finite state) flags the run as diverged


class Summary(NamedTuple):
    """Metric accumulators over the task's mask (what tuning and Monte Carlo need).

    n samples; se_cart sum of ex^2+ey^2+ez^2 (m^2); se_joint sum of sum_i e_qi^2 (rad^2);
    tau_peak (4,) max |tau| joint side (N m); sat_steps samples with some |tau_i| >= limit;
    over2 sum of relu(|tau| - limit)^2 dt (N^2 m^2 s); tv total variation sum |tau_k - tau_k-1|
    (N m); release_state (8, 8) true [X, Xdot] at each release sample; diverged.
    """

    n: jax.Array
    se_cart: jax.Array
    se_joint: jax.Array
    tau_peak: jax.Array
    sat_steps: jax.Array
    over2: jax.Array
    tv: jax.Array
    release_state: jax.Array
    diverged: jax.Array


def summary_init(dtype, diverged) -> Summary:
    """The empty Summary (diverged: a flag known before the first step)."""
    z = jnp.zeros((), dtype)
    return Summary(z, z, z, jnp.zeros(4, dtype), z, z, z, jnp.zeros((8, 8), dtype), diverged)


def summary_update(s: Summary, mask, X, Xd, X_d, q, q_d, tau, tau_prev, lim, k, release_index, dt, bad) -> Summary:
    """s after step k: true pose X, velocity Xd and joints q against the desired X_d, q_d, the
    commanded torque tau (tau_prev the step before) against the limit lim, inside the mask
    (0 or 1). The run diverges with `bad` (None: no other check) or a joint error above DIVERGENCE_RAD or a
    non-finite pose."""
    ex = X[:3] - X_d[:3]
    eq = q - q_d
    over = jnp.maximum(jnp.abs(tau) - lim, 0.0)
    hit = (k == release_index)[:, None]
    div = ~jnp.all(jnp.isfinite(X)) | (jnp.max(jnp.abs(eq)) > DIVERGENCE_RAD)
    div = div if bad is None else div | bad
    return Summary(
        s.n + mask,
        s.se_cart + mask * jnp.sum(ex * ex),
        s.se_joint + mask * jnp.sum(eq * eq),
        jnp.maximum(s.tau_peak, mask * jnp.abs(tau)),
        s.sat_steps + mask * jnp.any(jnp.abs(tau) >= lim),
        s.over2 + mask * dt * jnp.sum(over * over),
        s.tv + mask * jnp.where(k > 0, jnp.sum(jnp.abs(tau - tau_prev)), 0.0),
        jnp.where(hit, jnp.concatenate([X, Xd])[None], s.release_state),
        s.diverged | div,
    )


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
