"""Derivative-free baselines for the tuner: CMA-ES and random search on the same log-gains u.

Both start from the same u0 as the gradient tuner and score candidates with
`Objective.batch_loss` (one vmapped batch of P candidates x S training scenarios), so a
candidate costs S rollouts. A candidate whose rollout diverges (non-finite loss) is ranked
last. Each returns a Trace: rollouts used and best loss so far after every batch.
CMA-ES needs the `cma` package (pip install -e ".[bench]").
"""
from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np


class Trace(NamedTuple):
    """rollouts (k,) cumulative rollouts after each batch; best (k,) best finite loss so far
    (inf before any finite one); wall_s (k,) seconds since the start; u_best (n,)."""
    rollouts: np.ndarray
    best: np.ndarray
    wall_s: np.ndarray
    u_best: np.ndarray


def _penalised(L):
    """Finite losses kept; non-finite ones ranked after every finite one."""
    L = np.asarray(L, float)
    fin = np.isfinite(L)
    worst = np.max(L[fin]) if fin.any() else 1.0
    return np.where(fin, L, 10.0 * abs(worst) + 1e6)


def _record(tr, n_roll, L, U, t0):
    L = np.asarray(L, float)
    fin = np.isfinite(L)
    if fin.any():
        i = int(np.argmin(np.where(fin, L, np.inf)))
        if L[i] < tr["best"]:
            tr["best"], tr["u"] = float(L[i]), np.asarray(U[i], float)
    tr["rollouts"].append(n_roll)
    tr["trace"].append(tr["best"])
    tr["wall"].append(time.perf_counter() - t0)


def _trace(tr):
    return Trace(np.asarray(tr["rollouts"]), np.asarray(tr["trace"]), np.asarray(tr["wall"]), tr["u"])


def cma_es(obj, u0, budget: int, *, sigma0: float = 0.5, popsize: int | None = None, seed: int = 0,
           log=None) -> Trace:
    """CMA-ES from u0 (step size sigma0 in log-gain units) until `budget` rollouts are used."""
    import cma
    u0 = np.asarray(u0, float)
    S = len(obj.names)
    opts = {"seed": seed + 1, "verbose": -9, "tolfun": 0, "tolx": 0, "tolfunhist": 0, "tolstagnation": 10**9}
    if popsize:
        opts["popsize"] = popsize
    es = cma.CMAEvolutionStrategy(u0, sigma0, opts)
    tr = dict(best=np.inf, u=u0, rollouts=[], trace=[], wall=[])
    n, t0 = 0, time.perf_counter()
    while n + es.popsize * S <= budget:
        X = np.asarray(es.ask())
        L = np.asarray(obj.batch_loss(X), float)
        n += len(X) * S
        es.tell(list(X), _penalised(L).tolist())
        _record(tr, n, L, X, t0)
        if log:
            log(f"cma-es {n}/{budget} rollouts: best {tr['best']:.5g}, sigma {es.sigma:.3g}")
    return _trace(tr)


def random_search(obj, u0, budget: int, *, sigma: float = 0.5, batch: int = 16, seed: int = 0, log=None) -> Trace:
    """Candidates u0 + sigma N(0, I), `batch` per call, until `budget` rollouts are used."""
    u0 = np.asarray(u0, float)
    S = len(obj.names)
    rng = np.random.default_rng(seed)
    tr = dict(best=np.inf, u=u0, rollouts=[], trace=[], wall=[])
    n, t0 = 0, time.perf_counter()
    while n + batch * S <= budget:
        X = u0 + sigma * rng.standard_normal((batch, u0.size))
        L = np.asarray(obj.batch_loss(X), float)
        n += batch * S
        _record(tr, n, L, X, t0)
        if log:
            log(f"random search {n}/{budget} rollouts: best {tr['best']:.5g}")
    return _trace(tr)
