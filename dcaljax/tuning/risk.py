"""Risk measures that aggregate the per-scenario losses l_1..l_S of the training set.

    mean        (1/S) sum_i l_i
    cvar:ALPHA  CVaR_alpha = the mean of the worst alpha fraction of the l_i: with the l_i
                sorted worst first and a = alpha S, weight 1/a on the first floor(a), the
                fraction (a - floor(a))/a on the next (Rockafellar-Uryasev, discrete)
    max         max_i l_i (CVaR as alpha -> 0)

Every measure is a weighted sum sum_i w_i l_i with w_i >= 0, sum w_i = 1, the weights set by the
ranking; the gradient (and the Gauss-Newton model of `objective`) uses the same weights, held
fixed: a subgradient of the measure. A non-finite l_i (a diverged scenario) makes the value NaN,
whatever the measure, so the step is rejected.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

KINDS = ("mean", "cvar", "max")


def parse(spec: str) -> float:
    """alpha of a risk spec: 'mean' -> 1.0, 'cvar:ALPHA' (0 < ALPHA <= 1) -> ALPHA, 'max' -> 0.0.
    ValueError naming the spec otherwise."""
    s = str(spec).strip().lower()
    if s == "mean":
        return 1.0
    if s == "max":
        return 0.0
    kind, _, a = s.partition(":")
    if kind == "cvar":
        try:
            alpha = float(a)
        except ValueError:
            alpha = math.nan
        if 0 < alpha <= 1:
            return alpha
        raise ValueError(f"risk {spec!r}: cvar:ALPHA needs 0 < ALPHA <= 1")
    raise ValueError(f"unknown risk {spec!r}; choose mean, cvar:ALPHA (0 < ALPHA <= 1) or max")


def sorted_weights(n: int, alpha: float) -> np.ndarray:
    """Weights (n,) of the values sorted worst first (numpy: n and alpha are static)."""
    if alpha <= 0 or alpha * n <= 1:
        w = np.zeros(n)
        w[0] = 1.0
        return w
    a = alpha * n
    k = int(math.floor(a + 1e-12))
    w = np.zeros(n)
    w[:k] = 1.0 / a
    if k < n:
        w[k] = (a - k) / a
    return w


def weights(values, alpha: float):
    """Per-scenario weights (S,) of values (S,) (no gradient through them): the worst get weight."""
    v = jax.lax.stop_gradient(jnp.asarray(values))
    n = v.shape[0]
    if alpha >= 1:
        return jnp.full((n,), 1.0 / n, v.dtype)
    order = jnp.argsort(-jnp.where(jnp.isfinite(v), v, jnp.inf))  # worst first
    return jnp.zeros((n,), v.dtype).at[order].set(jnp.asarray(sorted_weights(n, alpha), v.dtype))


def aggregate(values, alpha: float):
    """The risk of values (S,): sum_i w_i l_i, NaN if any value is not finite. Jittable."""
    v = jnp.asarray(values)
    if alpha >= 1:
        return jnp.mean(v)  # the mean as jnp.mean computes it (NaN if any is; bit for bit the old loss)
    bad = ~jnp.all(jnp.isfinite(v))
    safe = jnp.where(jnp.isfinite(v), v, 0.0)
    return jnp.where(bad, jnp.nan, jnp.sum(weights(safe, alpha) * safe))


def label(alpha: float) -> str:
    """The spec of alpha ('mean', 'max', 'cvar:0.25')."""
    return "mean" if alpha >= 1 else "max" if alpha <= 0 else f"cvar:{alpha:g}"
