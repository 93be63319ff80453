"""A sampled reference q_d(t) (a planner's output) as a cubic spline: q_d, q̇_d and q̈_d at any time.

`cubic_spline` fits the piecewise cubic in NumPy once (at config time): on each interval
[t_i, t_{i+1}], q_d(t) = c0 + c1 h + c2 h² + c3 h³ with h = t − t_i, C² at the knots, and one of three end
conditions: ``not-a-knot`` (the third derivative continuous at the second and last-but-one knots),
``clamped`` (q̇_d = 0 at both ends: a trajectory from rest to rest) or ``natural`` (q̈_d = 0 at both ends).
The knot slopes solve a tridiagonal system (the Thomas algorithm, one solve for every channel).
`spline_reference` evaluates it in JAX inside the rollout (one binary search of the knots per time step,
shared by every sample of a batch). Outside [t_0, t_N] the end cubics extend (the config refuses a
horizon the samples do not cover).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from mmjax.core.control import Reference
from mmjax.core.pytree import pytree_dataclass

END_CONDITIONS = ("not-a-knot", "clamped", "natural")
MIN_SAMPLES = 4  # not-a-knot needs four knots to be a cubic with a knot removed at each end


@pytree_dataclass
class SplineReference:
    """knots: (N,) times (s), increasing; coef: (N − 1, 4, n) the cubic's c0..c3 on each interval."""

    knots: jnp.ndarray
    coef: jnp.ndarray


def _tridiagonal(sub, diag, sup, rhs):
    """Solve the tridiagonal system (sub (N,), diag (N,), sup (N,); sub[0], sup[-1] unused) for rhs (N, n)."""
    n = len(diag)
    c, d = np.zeros(n), np.zeros_like(rhs)
    c[0], d[0] = sup[0] / diag[0], rhs[0] / diag[0]
    for i in range(1, n):
        m = diag[i] - sub[i] * c[i - 1]
        c[i] = sup[i] / m if i < n - 1 else 0.0
        d[i] = (rhs[i] - sub[i] * d[i - 1]) / m
    x = np.empty_like(rhs)
    x[-1] = d[-1]
    for i in range(n - 2, -1, -1):
        x[i] = d[i] - c[i] * x[i + 1]
    return x


def cubic_spline(t, y, end: str = "not-a-knot") -> tuple[np.ndarray, np.ndarray]:
    """(knots (N,), coef (N − 1, 4, n)) of the C² cubic through samples y (N, n) at times t (N,), increasing."""
    t, y = np.asarray(t, np.float64), np.asarray(y, np.float64)
    if end not in END_CONDITIONS:
        raise ValueError(f"end condition {end!r}; allowed: {list(END_CONDITIONS)}")
    if t.ndim != 1 or len(t) < MIN_SAMPLES or y.shape[0] != len(t) or np.any(np.diff(t) <= 0):
        raise ValueError(
            f"expected at least {MIN_SAMPLES} samples at increasing times, got times {t.shape}, values {y.shape}"
        )
    y2 = y.reshape(len(t), -1)
    dx = np.diff(t)
    slope = np.diff(y2, axis=0) / dx[:, None]
    n = len(t)
    sub, diag, sup = np.zeros(n), np.zeros(n), np.zeros(n)
    rhs = np.zeros_like(y2)
    # interior rows: continuity of the second derivative at knot i
    sub[1:-1], diag[1:-1], sup[1:-1] = dx[1:], 2 * (dx[:-1] + dx[1:]), dx[:-1]
    rhs[1:-1] = 3 * (dx[1:, None] * slope[:-1] + dx[:-1, None] * slope[1:])
    if end == "clamped":
        diag[0] = diag[-1] = 1.0  # s_0 = s_N = 0
    elif end == "natural":
        diag[0], sup[0], rhs[0] = 2.0, 1.0, 3 * slope[0]
        sub[-1], diag[-1], rhs[-1] = 1.0, 2.0, 3 * slope[-1]
    else:  # not-a-knot: the third derivative continuous at t_1 and t_{N-2}
        d0 = t[2] - t[0]
        diag[0], sup[0] = dx[1], d0
        rhs[0] = ((dx[0] + 2 * d0) * dx[1] * slope[0] + dx[0] ** 2 * slope[1]) / d0
        d1 = t[-1] - t[-3]
        sub[-1], diag[-1] = d1, dx[-2]
        rhs[-1] = (dx[-1] ** 2 * slope[-2] + (2 * d1 + dx[-1]) * dx[-2] * slope[-1]) / d1
    s = _tridiagonal(sub, diag, sup, rhs)
    h = dx[:, None]
    c2 = (3 * slope - 2 * s[:-1] - s[1:]) / h
    c3 = (s[:-1] + s[1:] - 2 * slope) / h**2
    coef = np.stack([y2[:-1], s[:-1], c2, c3], axis=1)
    return t, coef


def spline_values(knots, coef, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q_d, q̇_d, q̈_d (len(t), n) of the spline at times t, in NumPy (the config's limit check)."""
    t = np.asarray(t, np.float64)
    i = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(knots) - 2)
    h = (t - knots[i])[:, None]
    c0, c1, c2, c3 = (coef[i, k] for k in range(4))
    return c0 + h * (c1 + h * (c2 + h * c3)), c1 + h * (2 * c2 + 3 * h * c3), 2 * c2 + 6 * h * c3


def spline_reference(rp: SplineReference, t) -> Reference:
    """q_d, q̇_d, q̈_d (n,) at time t (s)."""
    i = jnp.clip(jnp.searchsorted(rp.knots, t, side="right") - 1, 0, rp.knots.shape[0] - 2)
    h = t - rp.knots[i]
    c0, c1, c2, c3 = (rp.coef[i, k] for k in range(4))
    return Reference(c0 + h * (c1 + h * (c2 + h * c3)), c1 + h * (2 * c2 + 3 * h * c3), 2 * c2 + 6 * h * c3)
