"""Tuning methods as (init, step) pairs over an Objective, like the control laws.

    init(obj, u0, opts) -> (state, Eval)      state: a JSON-able dict holding "u" and "loss"
    step(obj, state, opts) -> (state, Eval)   one iteration: a proposal scored, kept or refused

An Eval (dcaljax/tuning/methods/base.py) says what the iteration did: accepted (state["u"] moved),
rejected (a proposal refused as non-finite, blown up or not decreasing: counts towards the
shared loop's stop rule), loss and terms at state["u"], rollouts spent (forward rollouts; a
Jacobian pass with n tangents counts as one), and a short info string for the progress line.
`dcaljax.tuning.loop.run` drives any method with the same checkpoints, rejected-step bookkeeping, resume
and progress output. NAMES are the tuner's methods; `gd` (projected normalised gradient
descent in a box) serves the model calibration (tune/calibrate.py).
"""

from __future__ import annotations

from . import adam, cmaes, gd, lm, random_search
from .base import Eval, Method

_METHODS = {"lm": lm, "adam": adam, "cmaes": cmaes, "random": random_search, "gd": gd}
NAMES = ("lm", "adam", "cmaes", "random")  # the methods of `python -m tune.optimize --method`


def get(name: str) -> Method:
    if name not in _METHODS:
        raise ValueError(f"unknown method {name!r}; choose one of {', '.join(NAMES)}")
    m = _METHODS[name]
    return Method(m.init, m.step, dict(m.DEFAULTS))


__all__ = ["Method", "Eval", "NAMES", "get"]
