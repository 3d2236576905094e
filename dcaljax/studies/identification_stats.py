"""What a fit of `identify` knows: Gauss-Newton covariance, intervals, correlations, the noise floor.

Cov(x) from the Gauss-Newton (J^T J)^-1 (r in units of NOISE_STD), with the Newey-West middle
term of residuals correlated in time (`covariance`), computed on the column-scaled J^T J by its
eigenvectors: a direction whose eigenvalue is below EIG_TOL of the largest is one the log does
not determine, and every parameter with weight in it has an infinite variance (not identified). A positive parameter's 95 % interval is exp(x +- 1.96 sigma)
(x its log); tau_dist's is x +- 1.96 sigma (N m). The noise level is the residual's white part,
std of its first differences / sqrt(2) (the closed loop's slow response to the noise cancels
there), the floor a perfect fit would reach.
"""

from __future__ import annotations

import numpy as np

from .identification import CI_Z, PARAMS, UNIDENTIFIED_REL, from_x, labels
from ..sim.scenarios import NOISE_STD

EIG_TOL = 1e-12
LAG = 250  # samples (0.1 s): the residual's correlation time, the loop's response to the noise (docs/RESULTS.md section 10)
WEIGHT_TOL = 1e-3


def covariance(J, r, n_samples=None, lag=LAG):
    """(Cov (P, P) of x, s^2). Inf on the diagonal (NaN in the row) of undetermined parameters.
    lag = 0: the Gauss-Newton covariance s^2 (J^T J)^-1 of white residuals. lag > 0 (logs of
    n_samples (N_i,) samples of 4 joints): the sandwich (J^T J)^-1 B (J^T J)^-1 with B the
    Newey-West (Bartlett) sum of the score g_t = J_t^T r_t over lags up to `lag` samples (N_i/4 at most),
    which holds for residuals correlated in time, as the loop's response to the noise makes them."""
    J, r = np.asarray(J, float), np.asarray(r, float)
    n, P = J.shape
    s2 = float(r @ r) / max(n - P, 1)
    A = J.T @ J
    D = np.sqrt(np.maximum(np.diag(A), 1e-300))
    w, V = np.linalg.eigh(A / np.outer(D, D))
    ok = w > EIG_TOL * max(w.max(), 1e-300)
    inv = (V[:, ok] / w[ok]) @ V[:, ok].T / np.outer(D, D)
    if lag and n_samples is not None:
        B, i = np.zeros((P, P)), 0
        for m in n_samples:
            g = (J[i : i + 4 * m] * r[i : i + 4 * m, None]).reshape(m, 4, P).sum(1)
            B += g.T @ g
            L = min(lag, m // 4)
            for k in range(1, L + 1):
                G = g[k:].T @ g[:-k]
                B += (1 - k / (L + 1)) * (G + G.T)
            i += 4 * m
        cov = inv @ B @ inv
    else:
        cov = inv * s2
    lost = np.any(np.abs(V[:, ~ok]) > WEIGHT_TOL, axis=1) | (np.diag(A) <= 1e-300)
    cov[lost, :] = np.nan
    cov[:, lost] = np.nan
    cov[lost, lost] = np.inf
    return cov, s2


def noise_level(r, n_logs_samples) -> float:
    """The white noise std (rad) in residuals r (units of NOISE_STD), per log of (N_i, 4) samples."""
    parts, i = [], 0
    for n in n_logs_samples:
        parts.append(np.diff(np.asarray(r[i : i + 4 * n]).reshape(n, 4), axis=0))
        i += 4 * n
    d = np.concatenate(parts)
    return float(np.sqrt(np.mean(d * d) / 2)) * NOISE_STD


def summary(fit, names, n_logs_samples) -> dict:
    """results.json's numbers: per coordinate value, sigma, 95 % interval, identified; the
    correlation matrix (None entries where undetermined); residual RMS, noise level, their ratio."""
    cov, s2 = covariance(fit.J, fit.r, n_logs_samples)
    sig = np.sqrt(np.diag(cov))
    vals = np.concatenate([np.ravel(np.asarray(v)) for v in from_x(fit.x, names).values()])
    kinds = [PARAMS[k][1] for k in names for _ in range(int(np.prod(PARAMS[k][0])))]
    params = {}
    for lab, x, v, s, is_log in zip(labels(names), fit.x, vals, sig, kinds):
        if is_log:
            lo, hi = np.exp(x - CI_Z * s), np.exp(x + CI_Z * s)
            ok = np.isfinite(s) and np.expm1(CI_Z * s) < UNIDENTIFIED_REL
        else:
            lo, hi = x - CI_Z * s, x + CI_Z * s
            ok = np.isfinite(s) and CI_Z * s < UNIDENTIFIED_REL
        params[lab] = dict(
            value=float(v),
            sigma_x=float(s) if np.isfinite(s) else None,
            ci95=[float(lo), float(hi)] if ok else None,
            identified=bool(ok),
            coordinate="log" if is_log else "N m",
        )
    sd = np.sqrt(np.where(np.isfinite(np.diag(cov)), np.diag(cov), np.nan))
    corr = cov / np.outer(sd, sd)
    corr = [[None if not np.isfinite(c) else round(float(c), 4) for c in row] for row in corr]
    rms = float(np.sqrt(np.mean(np.asarray(fit.r) ** 2))) * NOISE_STD
    noise = noise_level(fit.r, n_logs_samples)
    return dict(
        params=params,
        correlation={"labels": labels(names), "matrix": corr},
        residual_rms_rad=rms,
        noise_std_rad=noise,
        residual_over_noise=rms / noise,
        s2=s2,
        cost=float(fit.cost),
        iterations=int(fit.iterations),
        n_residuals=int(np.size(fit.r)),
    )
