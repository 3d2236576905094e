"""What every tuning method shares: the `Method` triple, the `Eval` of one iteration, and the
small helpers (finiteness, ranking, JSON floats, random-number state, a batched random search)."""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np


class Method(NamedTuple):
    init: Callable
    step: Callable
    defaults: dict


class Eval(NamedTuple):
    accepted: bool
    rejected: bool
    loss: float
    terms: dict
    rollouts: int
    jacobians: int
    info: str


def finite(*xs) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(x, float)))) for x in xs)


def ranked(L) -> np.ndarray:
    """Losses with every non-finite one ranked after every finite one (for ranking methods)."""
    L = np.asarray(L, float)
    fin = np.isfinite(L)
    worst = np.max(L[fin]) if fin.any() else 1.0
    return np.where(fin, L, 10.0 * abs(worst) + 1e6)


def floats(terms) -> dict:
    """terms dict of arrays -> dict of float lists (JSON)."""
    return {k: np.asarray(v, float).tolist() for k, v in (terms or {}).items()}


def rng_from(state) -> np.random.Generator:
    g = np.random.default_rng()
    g.bit_generator.state = state
    return g


def sample_around(obj, st, sigma, popsize):
    """Score popsize points u + sigma N(0, I) around st["u"] in one batch (non-finite losses
    as inf) and move st to the best if it lowers st["loss"]; st["rng"] advances. Returns
    (losses, improved)."""
    rng = rng_from(st["rng"])
    u = np.asarray(st["u"])
    U = u + sigma * rng.standard_normal((popsize, u.size))
    st["rng"] = rng.bit_generator.state
    L = np.asarray(obj.batch_loss(U), float)
    L = np.where(np.isfinite(L), L, np.inf)
    j = int(np.argmin(L))
    improved = bool(L[j] < st["loss"])
    if improved:
        st.update(u=U[j].tolist(), loss=float(L[j]), terms={})
    return L, improved
