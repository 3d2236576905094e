"""The running Summary of a closed-loop run: the accumulators every metric is read from, so that
tuning and Monte Carlo never hold trajectories (`metrics` reads them)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

DIVERGENCE_RAD = 0.2  # a joint error above this (or a non-finite state) flags the run as diverged


class Summary(NamedTuple):
    """Metric accumulators over the task's mask (what tuning and Monte Carlo need).

    n samples; se_cart sum of ex^2+ey^2+ez^2 (m^2); se_joint sum of sum_i e_qi^2 (rad^2);
    tau_peak (4,) max |tau| joint side (N m); sat_steps samples with some |tau_i| >= limit;
    over2 sum of relu(|tau| - limit)^2 dt (N^2 m^2 s); tv total variation sum |tau_k - tau_k-1|
    (N m); release_state (8, 8) true [X, Xdot] at each release sample; diverged; se_cart_m the sum of
    the Cartesian error's square through the forward model of what the encoders read (m^2).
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
    se_cart_m: jax.Array


def summary_init(dtype, diverged) -> Summary:
    """The empty Summary (diverged: a flag known before the first step)."""
    z = jnp.zeros((), dtype)
    return Summary(z, z, z, jnp.zeros(4, dtype), z, z, z, jnp.zeros((8, 8), dtype), diverged, z)


def summary_update(s: Summary, st, X, Xd, q, X_m, tau, tau_prev, lim, release_index, dt, bad) -> Summary:
    """s after step st.k (st: the reference's `Step`: mask, desired pose st.X and joints st.ref.q):
    true pose X, velocity Xd and joints q, the pose X_m of the encoders' reading, the commanded
    torque tau (tau_prev the step before) against the limit lim, inside the mask (0 or 1). The run
    diverges with `bad` (None: no other check) or a joint error above DIVERGENCE_RAD or a non-finite
    pose."""
    mask, k = st.mask, st.k
    ex, em = X[:3] - st.X[:3], X_m[:3] - st.X[:3]
    eq = q - st.ref.q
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
        s.se_cart_m + mask * jnp.sum(em * em),
    )
