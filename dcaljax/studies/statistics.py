"""Summary statistics of a set of runs, one function for every study: the Monte Carlo, the
tuner's held-out validation and its held-out noise seeds."""

from __future__ import annotations

import numpy as np

STATS = {
    "mean": np.mean,
    "median": np.median,
    "p95": lambda x: np.percentile(x, 95),  # linear interpolation
    "max": np.max,
    "sd": np.std,
}


def describe(x, stats=("mean", "median", "p95", "max")) -> dict:
    """{name: value} of `stats` (keys of STATS) over the finite values of x; each None when there is none."""
    x = np.asarray(x, float).ravel()
    x = x[np.isfinite(x)]
    return {k: float(STATS[k](x)) if x.size else None for k in stats}
