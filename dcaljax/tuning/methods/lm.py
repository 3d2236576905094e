"""Levenberg-Marquardt on log-gains with Gauss-Newton curvature from forward mode, after a short
batched random warm-up.

Warm-up ("smooth start"): at Table 2's gains the loss ripples at the scale of an optimiser step
(the adaptation loop rings), so the exact gradient there says little. The first `warmup`
iterations each score `popsize` points u + sigma N(0, I) in one vmapped batch and move to the
best if it improves (else sigma is halved): a (1, lambda) search that leaves the ripple.

LM: from the loss's Jacobian-built model (gradient g, Gauss-Newton matrix H, `Objective.
gauss_newton`) each iteration solves (H + mu_j s I) delta_j = -g for the damping factors
mu_j = mu x `mu_factors` (s = max diag H, Levenberg's scaling: flat directions are damped as
much as steep ones), clips each |delta_j| to `max_step`, scores u + delta_j and u + 2 delta_j
(an extrapolated step) in one batch of `popsize` (a batch this wide costs little more than one
rollout per scenario, and shares the warm-up's compiled batch) and moves to the best if the loss
falls; mu becomes that candidate's damping. If none falls, mu grows by `mu_up` and the
iteration counts as rejected.
"""

from __future__ import annotations

import numpy as np

from ... import lm
from .base import Eval, finite, floats, sample_around

DEFAULTS = dict(warmup=3, popsize=16, sigma=1.0, mu0=1e-2, mu_up=1e3, max_step=2.0, mu_min=1e-12, seed=0)


def mu_factors(popsize: int) -> np.ndarray:
    """popsize // 2 damping factors, geometric from 1e-3 to 1e4 (each scored at 1x and 2x)."""
    return np.logspace(-3, 4, max(popsize // 2, 1))


def _model(obj, u, st):
    loss, g, H, t = obj.gauss_newton(u)
    st.update(
        u=np.asarray(u, float).tolist(),
        loss=float(loss),
        g=np.asarray(g, float).tolist(),
        H=np.asarray(H, float).tolist(),
        terms=floats(t),
    )
    return finite(loss, g, H)


def init(obj, u0, opts):
    u0 = np.asarray(u0, np.float64)
    st = dict(
        mu=float(opts["mu0"]),
        sigma=float(opts["sigma"]),
        warmup_left=int(opts["warmup"]),
        rng=np.random.default_rng(opts["seed"]).bit_generator.state,
        g=None,
        H=None,
    )
    if st["warmup_left"] > 0:
        loss, t = obj.loss(u0)
        st.update(u=u0.tolist(), loss=float(loss), terms=floats(t))
        ok, jac = finite(loss), 0
    else:
        ok, jac = _model(obj, u0, st), 1
    return st, Eval(ok, not ok, st["loss"], st["terms"], len(obj.names), jac, f"mu {st['mu']:.2g}")


def _warmup_step(obj, st, opts):
    L, improved = sample_around(obj, st, st["sigma"], opts["popsize"])
    if not improved:
        st["sigma"] *= 0.5
    st["warmup_left"] -= 1
    jac = 0
    if st["warmup_left"] == 0:  # the model at the warm start, for the first LM iteration
        ok = _model(obj, np.asarray(st["u"]), st)
        jac = 1
        if not ok:
            raise ValueError("the loss's Gauss-Newton model is not finite at the warm start")
    n_roll = len(L) * len(obj.names)
    info = (
        f"warm-up {opts['warmup'] - st['warmup_left']}/{opts['warmup']}: best of {len(L)} "
        f"{'kept' if improved else 'no better'}, sigma {st['sigma']:.2g}"
    )
    return st, Eval(bool(improved), False, st["loss"], st["terms"], n_roll, jac, info)


def candidates(g, H, mu, factors, max_step):
    """LM steps for the dampings mu x factors (Levenberg's scaling), each clipped to 2-norm
    max_step: (len(factors), n)."""
    return np.asarray([lm.clip(lm.step(g, H, lm.levenberg(H, mu * f)), max_step) for f in factors])


def step(obj, st, opts):
    st = dict(st)
    if st["warmup_left"] > 0:
        return _warmup_step(obj, st, opts)
    u = np.asarray(st["u"])
    factors = mu_factors(opts["popsize"])
    D = candidates(st["g"], st["H"], st["mu"], factors, opts["max_step"])
    C = u + np.concatenate([D, 2 * D])
    factors = np.concatenate([factors, factors])
    L = np.asarray(obj.batch_loss(C), float)
    L = np.where(np.isfinite(L), L, np.inf)
    j = int(np.argmin(L))
    n_roll = len(C) * len(obj.names)
    if L[j] < st["loss"]:
        mu = max(st["mu"] * factors[j], opts["mu_min"])
        if not _model(obj, C[j], st):
            raise ValueError("the loss's Gauss-Newton model is not finite at an accepted point")
        st["mu"] = mu
        return st, Eval(
            True, False, st["loss"], st["terms"], n_roll, 1, f"mu {mu:.2g} | step {np.linalg.norm(C[j] - u):.3g}"
        )
    st["mu"] *= opts["mu_up"]
    return st, Eval(
        False, True, st["loss"], {}, n_roll, 0, f"REJECTED (no candidate lowers the loss), mu -> {st['mu']:.2g}"
    )
