"""Levenberg-Marquardt's step, the one both fits of the project take: the tuner's gains
(`dcaljax.tuning.methods.lm`) and identification's plant (`dcaljax.studies.identification`).

From the Gauss-Newton model of a loss at x (gradient g, curvature H ~ J^T J), the step solves
(H + D) delta = -g with a diagonal damping D: Levenberg's mu max(diag H) I (flat directions damped
as much as steep ones) or Marquardt's mu diag(H) (each direction by its own curvature, floored).
How the damping is chosen and a step accepted is the caller's (DESIGN.md, *One LM*).
"""

from __future__ import annotations

import numpy as np


def levenberg(H, mu: float) -> np.ndarray:
    """Levenberg's damping: mu max(diag H) on every direction."""
    H = np.asarray(H)
    return np.full(len(H), mu * max(float(np.max(np.diag(H))), 1e-300))


def marquardt(H, mu: float, floor: float = 1e-9) -> np.ndarray:
    """Marquardt's damping: mu diag(H), each entry at least floor x the largest."""
    d = np.diag(np.asarray(H))
    return mu * np.maximum(d, floor * max(float(np.max(d)), 1e-300))


def step(g, H, damping) -> np.ndarray:
    """delta = -(H + diag(damping))^-1 g; -g / damping where the damped matrix is singular."""
    g, H = np.asarray(g), np.asarray(H)
    try:
        return -np.linalg.solve(H + np.diag(damping), g)
    except np.linalg.LinAlgError:
        return -g / damping


def clip(delta, max_norm: float) -> np.ndarray:
    """delta scaled down to 2-norm max_norm (a trust radius) when longer."""
    n = float(np.linalg.norm(delta))
    return delta * min(1.0, max_norm / n) if n > 0 else delta
