"""CMA-ES (the `cma` package, pip install -e ".[bench]") on log-gains: one generation per
iteration, its population scored in one vmapped batch; a non-finite candidate is ranked last.
state["u"] is the best point so far. The optimiser is stored pickled (with NumPy's global
random state, which `cma` samples from), so a resumed run continues bit-identically.
"""

from __future__ import annotations

import base64
import pickle

import numpy as np

from .base import Eval, finite, floats, ranked

DEFAULTS = dict(sigma0=0.5, popsize=None, seed=0, bounds=None)  # bounds: [lo, hi] of every coordinate


def require_cma():
    """The `cma` module; ValueError saying how to install it when it is missing."""
    try:
        import cma  # here, not at the top: an optional dependency, needed only by this method
    except ImportError:
        raise ValueError('method cmaes needs the cma package: pip install -e ".[bench]"') from None
    return cma


def _dump(es) -> str:
    return base64.b64encode(pickle.dumps((es, np.random.get_state()))).decode()


def _load(s: str):
    es, rs = pickle.loads(base64.b64decode(s))
    np.random.set_state(rs)
    return es


def init(obj, u0, opts):
    cma = require_cma()
    u0 = np.asarray(u0, np.float64)
    o = {"seed": opts["seed"] + 1, "verbose": -9, "tolfun": 0, "tolx": 0, "tolfunhist": 0, "tolstagnation": 10**9}
    if opts["popsize"]:
        o["popsize"] = opts["popsize"]
    if opts.get("bounds") is not None:
        o["bounds"] = list(opts["bounds"])
    es = cma.CMAEvolutionStrategy(u0, opts["sigma0"], o)
    loss, t = obj.loss(u0)
    st = dict(u=u0.tolist(), loss=float(loss), terms=floats(t), es=_dump(es))
    return st, Eval(finite(loss), not finite(loss), st["loss"], st["terms"], len(obj.names), 0, f"popsize {es.popsize}")


def step(obj, st, opts):
    st = dict(st)
    es = _load(st["es"])
    X = np.asarray(es.ask())
    L = np.asarray(obj.batch_loss(X), float)
    es.tell(list(X), ranked(L).tolist())
    fin = np.isfinite(L)
    j = int(np.argmin(np.where(fin, L, np.inf)))
    ok = bool(fin.any() and L[j] < st["loss"])
    if ok:
        st.update(u=X[j].tolist(), loss=float(L[j]), terms={})
    st["es"] = _dump(es)
    return st, Eval(ok, not fin.any(), st["loss"], {}, len(X) * len(obj.names), 0, f"sigma {es.sigma:.3g}")
