"""Small linear solves written element-wise (no call to a linear-algebra kernel), so a batch of
4 x 4 systems inside the closed loop is one vectorised pass: the SPD solve of the platform's
dynamics and the general solve of the regressor and of the measured pose."""

from __future__ import annotations

import jax.numpy as jnp


def spd_solve(A, b):
    """x = A^-1 b for a small symmetric positive definite A (..., n, n), b (..., n): an unrolled
    LDL^T factorisation in element-wise operations (no pivoting, no call to a linear-algebra kernel)."""
    n = A.shape[-1]
    P = [[None] * n for _ in range(n)]  # P_ij = L_ij d_j (i > j)
    inv_d = [None] * n
    for j in range(n):
        for i in range(j, n):
            v = A[..., i, j]
            for k in range(j):
                v = v - P[i][k] * P[j][k] * inv_d[k]
            P[i][j] = v
        inv_d[j] = 1 / P[j][j]
    y = []
    for i in range(n):  # L y = b
        v = b[..., i]
        for k in range(i):
            v = v - P[i][k] * inv_d[k] * y[k]
        y.append(v)
    x = [None] * n
    for i in reversed(range(n)):  # D L^T x = y
        v = y[i] * inv_d[i]
        for k in range(i + 1, n):
            v = v - P[k][i] * inv_d[i] * x[k]
        x[i] = v
    return jnp.stack(x, -1)


def small_solve(A, b):
    """x = A^-1 b for a small general A (..., n, n), b (..., n): Gaussian elimination with partial
    pivoting (the pivots of LAPACK's getrf), unrolled in element-wise operations, so a batch of
    systems is one vectorised pass instead of a batched kernel call with a pivoting loop."""
    n = A.shape[-1]
    M = jnp.concatenate([A, b[..., None]], -1)
    rows = [M[..., i, :] for i in range(n)]
    for j in range(n):
        piv = jnp.argmax(jnp.stack([jnp.abs(rows[i][..., j]) for i in range(j, n)], -1), -1) + j
        top = rows[j]
        sel = lambda i: (piv == i)[..., None]
        p = top
        for i in range(j + 1, n):
            p = jnp.where(sel(i), rows[i], p)
        for i in range(j + 1, n):
            rows[i] = jnp.where(sel(i), top, rows[i])
        rows[j] = p
        for i in range(j + 1, n):
            rows[i] = rows[i] - (rows[i][..., j] / p[..., j])[..., None] * p
    x = [None] * n
    for i in reversed(range(n)):
        v = rows[i][..., n]
        for k in range(i + 1, n):
            v = v - rows[i][..., k] * x[k]
        x[i] = v / rows[i][..., i]
    return jnp.stack(x, -1)
