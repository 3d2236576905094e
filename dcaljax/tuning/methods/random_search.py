"""Random search around the best point so far: `popsize` points u + sigma N(0, I) per iteration,
scored in one vmapped batch (the baseline any tuner must beat)."""

from __future__ import annotations

import numpy as np

from .base import Eval, finite, floats, sample_around

DEFAULTS = dict(popsize=16, sigma=0.5, seed=0)


def init(obj, u0, opts):
    u0 = np.asarray(u0, np.float64)
    loss, t = obj.loss(u0)
    st = dict(
        u=u0.tolist(), loss=float(loss), terms=floats(t), rng=np.random.default_rng(opts["seed"]).bit_generator.state
    )
    return st, Eval(finite(loss), not finite(loss), st["loss"], st["terms"], len(obj.names), 0, "")


def step(obj, st, opts):
    st = dict(st)
    L, ok = sample_around(obj, st, opts["sigma"], opts["popsize"])
    return st, Eval(
        ok,
        bool(not np.isfinite(L).any()),
        st["loss"],
        {},
        len(L) * len(obj.names),
        0,
        f"{int(np.isfinite(L).sum())}/{len(L)} finite",
    )
