"""Small dense solves that vectorize well.

`jnp.linalg.solve` on a batch of 3×3 or 4×4 matrices goes through a batched
LU custom call that handles one tiny matrix at a time on the CPU; under `vmap`
over thousands of samples that dominates the whole step. Mass matrices are
symmetric positive definite, so an LDLᵀ factorization unrolled over the
(static, small) size is exact, stable without pivoting, and becomes plain
elementwise arithmetic that XLA fuses across the batch.
"""

from __future__ import annotations

import jax.numpy as jnp

from mmjax.core.fastmath import reciprocal
from mmjax.core.svec import SVec, unstack

UNROLL_MAX = 8  # above this size the unrolled code grows too large; use LAPACK


def entries(M) -> tuple:
    """The entries of a small (n, n) matrix as rows of scalars, ``M[i][j]`` (split once, see `unstack`)."""
    if isinstance(M, tuple):
        return M
    return tuple(unstack(row) for row in unstack(M))


def matvec(M, v):
    """M v for a small (n, n) matrix as a fused elementwise sum (a batched `dot` would not fuse).

    With an `SVec` v the result is an SVec of the n sums Σ_j M[i, j] v_j.
    """
    if isinstance(v, SVec):
        n = len(v)
        M = entries(M)
        out = []
        for i in range(n):
            acc = M[i][0] * v[0]
            for j in range(1, n):
                acc = acc + M[i][j] * v[j]
            out.append(acc)
        return SVec(out)
    return jnp.sum(M * v[None, :], axis=1)


def spd_solve(M, b):
    """Solve M x = b for a symmetric positive definite M (n, n), b (n,) or SVec; returns x like b."""
    n = len(M) if isinstance(M, tuple) else M.shape[-1]
    if n > UNROLL_MAX:
        M = jnp.asarray(M)
        if isinstance(b, SVec):
            return SVec.of(jnp.linalg.solve(M, b.array()))
        return jnp.linalg.solve(M, b)
    M = entries(M)
    L = [[None] * n for _ in range(n)]  # unit lower triangular factor
    inv_d = [None] * n  # 1 / D_jj
    d = [None] * n
    for j in range(n):
        dj = M[j][j]
        for k in range(j):
            dj = dj - L[j][k] * L[j][k] * d[k]
        d[j] = dj
        inv_d[j] = reciprocal(dj)
        for i in range(j + 1, n):
            lij = M[i][j]
            for k in range(j):
                lij = lij - L[i][k] * L[j][k] * d[k]
            L[i][j] = lij * inv_d[j]
    y = [None] * n  # L y = b
    for i in range(n):
        yi = b[i]
        for k in range(i):
            yi = yi - L[i][k] * y[k]
        y[i] = yi
    x = [None] * n  # D Lᵀ x = y
    for i in reversed(range(n)):
        xi = y[i] * inv_d[i]
        for k in range(i + 1, n):
            xi = xi - L[k][i] * x[k]
        x[i] = xi
    return SVec(x) if isinstance(b, SVec) else jnp.stack(x)
