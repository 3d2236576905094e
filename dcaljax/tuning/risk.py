"""Risk measures that aggregate the per-scenario losses l_1..l_S of the training set.

    mean        (1/S) sum_i l_i
    cvar:ALPHA  CVaR_alpha = the mean of the worst alpha fraction of the l_i: with the l_i
                sorted worst first and a = alpha S, weight 1/a on the first floor(a), the
                fraction (a - floor(a))/a on the next (Rockafellar-Uryasev, discrete)
    max         max_i l_i (CVaR as alpha -> 0)

and two smooth ones, whose Gauss-Newton model holds where the hard ranking's active set changes:

    softcvar:ALPHA:TAU  min_t t + 1/(alpha S) sum_i TAU softplus((l_i - t)/TAU): Rockafellar-
                        Uryasev's CVaR with (x)_+ smoothed at scale TAU (the loss's unit);
                        CVaR_alpha as TAU -> 0 (0 < ALPHA < 1; at ALPHA = 1 it is the mean)
    entropic:THETA      (1/THETA) log (1/S) sum_i exp(THETA l_i): the mean as THETA -> 0, the
                        max as THETA -> inf (THETA in 1 / the loss's unit)

Every measure is a weighted sum sum_i w_i l_i with w_i >= 0, sum w_i = 1, the weights set by the
ranking; the gradient (and the Gauss-Newton model of `objective`) uses the same weights, held
fixed: a subgradient of the measure. A non-finite l_i (a diverged scenario) makes the value NaN,
whatever the measure, so the step is rejected. A smooth measure's weights are its exact
gradient dR/dl (they sum to 1), and its curvature d2R/dl2 (PSD: R is convex) enters the
Gauss-Newton model as G^T (d2R/dl2) G over the per-scenario gradients G (`objective`).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

KINDS = ("mean", "cvar", "max", "softcvar", "entropic")
SMOOTH = ("softcvar", "entropic")


def _number(spec, text, ok, need):
    try:
        x = float(text)
    except ValueError:
        x = math.nan
    if not ok(x):
        raise ValueError(f"risk {spec!r}: {need}")
    return x


def smooth(spec: str):
    """The smooth measure of a spec: ('softcvar', ALPHA, TAU), ('entropic', THETA), or None for
    mean, cvar and max. ValueError naming the spec where its numbers are out of range."""
    kind, _, rest = str(spec).strip().lower().partition(":")
    if kind == "softcvar":
        a, _, tau = rest.partition(":")
        need = "softcvar:ALPHA:TAU needs 0 < ALPHA < 1 and a finite TAU > 0"
        pos = lambda x: math.isfinite(x) and x > 0
        return (kind, _number(spec, a, lambda x: 0 < x < 1, need), _number(spec, tau, pos, need))
    if kind == "entropic":
        need = "entropic:THETA needs a finite THETA > 0"
        return (kind, _number(spec, rest, lambda x: math.isfinite(x) and x > 0, need))
    return None


def parse(spec: str) -> float:
    """alpha of a risk spec: 'mean' -> 1.0, 'cvar:ALPHA' (0 < ALPHA <= 1) -> ALPHA, 'max' -> 0.0;
    a smooth one's limit: 'softcvar:ALPHA:TAU' -> ALPHA, 'entropic:THETA' -> 0.0 (the max).
    ValueError naming the spec otherwise."""
    s = str(spec).strip().lower()
    sm = smooth(s)
    if sm is not None:
        return sm[1] if sm[0] == "softcvar" else 0.0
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
    raise ValueError(
        f"unknown risk {spec!r}; choose mean, cvar:ALPHA (0 < ALPHA <= 1), max, softcvar:ALPHA:TAU or entropic:THETA"
    )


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


def label(alpha: float, sm=None) -> str:
    """The spec of alpha ('mean', 'max', 'cvar:0.25') or of a smooth measure `sm` (`smooth`)."""
    if sm is not None:
        return ":".join([sm[0]] + [f"{x:g}" for x in sm[1:]])
    return "mean" if alpha >= 1 else "max" if alpha <= 0 else f"cvar:{alpha:g}"


def _softcvar_t(v, alpha: float, tau: float):
    """t* of softcvar: the root of sum_i sigmoid((v_i - t)/tau) = alpha S (decreasing in t), by
    100 bisections of a bracket that holds it, then one Newton step whose derivative is t*'s by
    the implicit-function theorem (so that R's first and second derivatives are exact)."""
    S = v.shape[0]
    phi = lambda vv, t: jnp.sum(jax.nn.sigmoid((vv - t) / tau)) - alpha * S
    vs = jax.lax.stop_gradient(v)
    lo = jnp.min(vs) - tau * (math.log(1 / (1 - alpha)) + 1)
    hi = jnp.max(vs) + tau * (math.log(1 / alpha) + 1)

    def bisect(_, b):
        mid = 0.5 * (b[0] + b[1])
        right = phi(vs, mid) > 0  # the root lies above mid
        return jnp.where(right, mid, b[0]), jnp.where(right, b[1], mid)

    t0 = jax.lax.stop_gradient(0.5 * sum(jax.lax.fori_loop(0, 100, bisect, (lo, hi))))
    s = jax.nn.sigmoid((v - t0) / tau)
    dphi = jnp.maximum(jnp.sum(s * (1 - s)) / tau, 1e-300)
    return t0 + phi(v, t0) / dphi


def _smooth_value(v, sm):
    if sm[0] == "entropic":
        th = sm[1]
        return (jax.nn.logsumexp(th * v) - math.log(v.shape[0])) / th
    _, alpha, tau = sm
    t = _softcvar_t(v, alpha, tau)
    return t + jnp.sum(tau * jax.nn.softplus((v - t) / tau)) / (alpha * v.shape[0])


def smooth_aggregate(values, sm):
    """The smooth risk `sm` (`smooth`) of values (S,), NaN if any value is not finite; jittable,
    twice differentiable (the weights are its gradient, `smooth_curvature` its Hessian)."""
    v = jnp.asarray(values)
    bad = ~jnp.all(jnp.isfinite(v))
    return jnp.where(bad, jnp.nan, _smooth_value(jnp.where(bad, 0.0, v), sm))


def smooth_weights(values, sm):
    """dR/dl (S,) of the smooth risk at finite values: non-negative weights summing to 1."""
    return jax.grad(lambda x: _smooth_value(x, sm))(jnp.asarray(values))


def smooth_curvature(values, sm):
    """d2R/dl2 (S, S) of the smooth risk at finite values (positive semi-definite)."""
    return jax.hessian(lambda x: _smooth_value(x, sm))(jnp.asarray(values))
