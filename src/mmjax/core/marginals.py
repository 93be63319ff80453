"""Inverse CDFs of the scalar marginals of ``[uncertainty.params]`` (pure JAX, float64, traceable).

Each maps a probability u ∈ [0, 1] (scalar or any shape) to a value of the unit variable the
sampler scales (`mmjax.engine.sampling`, `mmjax.engine.dependence`):

- `beta_ppf`: Beta(a, b) on [0, 1]: bisection on the regularized incomplete beta function
  `betainc_fixed` (JAX has no ``betaincinv``); its derivative in u is 1 / pdf (a custom JVP, not
  the bisection's zero).
- `betainc_fixed`: I_x(a, b) by its continued fraction (Lentz, DLMF 8.17.22) with a fixed number of
  terms. ``jax.scipy.special.betainc`` iterates until every element of the batch has converged, so
  a value's last bits depend on the batch it is computed in; a sample's draw must not.
- `triangular_ppf`: triangular on [−1, 1] with mode c ∈ [−1, 1], closed form.
- `truncated_normal_ppf`: standard normal truncated to [−t, t].
- `empirical_ppf`: the inverse of the empirical CDF of a sorted column of values (resampling it).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.scipy.special import betaln, gammaln, ndtr, ndtri

BETA_BISECTIONS = 52  # halvings of [0, 1]: the quantile to 2^-52 (float64's ulp of 1)
BETA_TERMS = 64  # continued-fraction steps (two terms each): I_x(a, b) to ~1e-13 for a, b up to 1000
_TINY = 1e-300


def _nonzero(v):
    return jnp.where(jnp.abs(v) < _TINY, _TINY, v)


def betainc_fixed(a: float, b: float, x):
    """The regularized incomplete beta function I_x(a, b) of x (...) in [0, 1] (a, b in (0, 1000]: what
    `mmjax.config.dependence` allows), with a
    fixed number of continued-fraction terms (the same operations for every element of a batch)."""
    x = jnp.asarray(x, jnp.float64)
    swap = x > (a + 1) / (a + b + 2)  # there I_x(a, b) = 1 - I_{1-x}(b, a), whose fraction converges fast
    p, q, y = jnp.where(swap, b, a), jnp.where(swap, a, b), jnp.where(swap, 1 - x, x)

    def step(m, state):
        c, d, h = state
        m = (m + 1).astype(jnp.float64)
        for aa in (
            m * (q - m) * y / ((p - 1 + 2 * m) * (p + 2 * m)),
            -(p + m) * (p + q + m) * y / ((p + 2 * m) * (p + 1 + 2 * m)),
        ):
            d = 1 / _nonzero(1 + aa * d)
            c = _nonzero(1 + aa / c)
            h = h * d * c
        return c, d, h

    d = 1 / _nonzero(1 - (p + q) * y / (p + 1))
    _, _, h = jax.lax.fori_loop(0, BETA_TERMS, step, (jnp.ones_like(y), d, d))
    front = jnp.exp(p * jnp.log(y) + q * jnp.log1p(-y) - (gammaln(p) + gammaln(q) - gammaln(p + q)))
    r = front * h / p
    return jnp.where(swap, 1 - r, r)


@functools.partial(jax.custom_jvp, nondiff_argnums=(1, 2))
def beta_ppf(u, a: float, b: float):
    """x with I_x(a, b) = u (u (...) in [0, 1]; a, b > 0 static): the Beta(a, b) quantile, shape of u."""
    u = jnp.asarray(u, jnp.float64)

    def halve(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        below = betainc_fixed(a, b, mid) < u
        return jnp.where(below, mid, lo), jnp.where(below, hi, mid)

    lo, hi = jax.lax.fori_loop(0, BETA_BISECTIONS, halve, (jnp.zeros_like(u), jnp.ones_like(u)))
    return 0.5 * (lo + hi)


@beta_ppf.defjvp
def _beta_ppf_jvp(a, b, primals, tangents):
    (u,), (du,) = primals, tangents
    x = beta_ppf(u, a, b)
    xs = jnp.clip(x, 1e-300, 1 - 1e-16)  # the density at the ends may be 0 or ∞
    log_pdf = (a - 1) * jnp.log(xs) + (b - 1) * jnp.log1p(-xs) - betaln(a, b)
    return x, du * jnp.exp(-log_pdf)


def triangular_ppf(u, c):
    """The triangular(−1, c, 1) quantile of u (...) in [0, 1]; mode c ∈ [−1, 1]."""
    u = jnp.asarray(u, jnp.float64)
    p = 0.5 * (c + 1)  # CDF at the mode
    left = -1 + jnp.sqrt(jnp.maximum(2 * u * (c + 1), 0.0))
    right = 1 - jnp.sqrt(jnp.maximum(2 * (1 - u) * (1 - c), 0.0))
    return jnp.where(u < p, left, right)


def truncated_normal_ppf(u, t: float):
    """The quantile of u (...) in [0, 1] of N(0, 1) truncated to [−t, t]."""
    lo = ndtr(-t)
    return jnp.clip(ndtri(lo + jnp.asarray(u, jnp.float64) * (ndtr(t) - lo)), -t, t)


def empirical_ppf(u, sorted_values):
    """The inverse empirical CDF of `sorted_values` (m,) (ascending) at u (...): one of the values.

    Value k (0-based) for u in [k/m, (k+1)/m), so a uniform u draws each value with probability 1/m.
    """
    v = jnp.asarray(sorted_values, jnp.float64)
    m = v.shape[0]
    k = jnp.clip(jnp.floor(jnp.asarray(u, jnp.float64) * m).astype(jnp.int32), 0, m - 1)
    return v[k]


__all__ = [
    "BETA_BISECTIONS",
    "BETA_TERMS",
    "beta_ppf",
    "betainc_fixed",
    "empirical_ppf",
    "triangular_ppf",
    "truncated_normal_ppf",
]
