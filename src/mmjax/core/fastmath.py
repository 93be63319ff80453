"""sin and cos for float64 that XLA's CPU backend vectorizes.

XLA's float64 sine/cosine on the CPU cost ~13 ns per element (measured here,
a scalar libm-style path), and the closed-loop step evaluates dozens of them
per sample: they dominate a Monte Carlo run. This is the classic fdlibm
algorithm written with elementwise jnp operations — Cody–Waite reduction by
π/2 in three parts, the fdlibm minimax kernels on [−π/4, π/4], quadrant
selection — which XLA fuses with the surrounding arithmetic and vectorizes
(≈1 ns per element). Accuracy: within 2 ulp of `jnp.sin`/`jnp.cos` for
|x| < 1e6 (checked in the tests); the engine bounds |q| far below that.
float32 inputs go to `jnp.sin`/`jnp.cos`, which XLA already vectorizes.
The choice is made per backend at lowering (`jax.lax.platform_dependent`):
a GPU or TPU uses its own sin/cos in every precision.

`sincos_shift` gives sin/cos of x + δ for a small increment δ from those of
x by angle addition with a short series for δ (the RK4 stages, whose angles
differ from the step's start by dt·q̇): a quarter of the work of `sincos`.

Derivatives are exact: d sin = cos dx, d cos = −sin dx (custom JVP).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

_TWO_OVER_PI = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e00  # first 33 bits of π/2: k·_PIO2_1 is exact for |k| < 2^20
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_S = (
    -1.66666666666666324348e-01,
    8.33333333332248946124e-03,
    -1.98412698298579493134e-04,
    2.75573137070700676789e-06,
    -2.50507602534068634195e-08,
    1.58969099521155010221e-10,
)
_C = (
    4.16666666666666019037e-02,
    -1.38888888888741095749e-03,
    2.48015872894767294178e-05,
    -2.75573143513906633035e-07,
    2.08757232129817482790e-09,
    -1.13596475577881948265e-11,
)


def _poly(z, coeffs):
    acc = coeffs[-1]
    for c in reversed(coeffs[:-1]):
        acc = c + z * acc
    return acc


def _sincos64(x):
    k = jnp.round(x * _TWO_OVER_PI)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    z = r * r
    s = r + r * z * _poly(z, _S)
    c = 1.0 - 0.5 * z + z * z * _poly(z, _C)
    # quadrant n = k mod 4 in floating point (integer ops do not vectorize as well here)
    half = k * 0.5
    odd = half != jnp.floor(half)  # n ∈ {1, 3}
    quarter = k * 0.25
    frac = quarter - jnp.floor(quarter)  # 0, .25, .5, .75 for n = 0..3
    sin = jnp.where(odd, c, s)
    cos = jnp.where(odd, s, c)
    sin = jnp.where(frac >= 0.5, -sin, sin)  # n ∈ {2, 3}
    cos = jnp.where((frac >= 0.25) & (frac < 0.75), -cos, cos)  # n ∈ {1, 2}
    return sin, cos


def _sincos_xla(x):
    return jnp.sin(x), jnp.cos(x)


@jax.custom_jvp
def sincos(x):
    """(sin x, cos x), elementwise, for any float array."""
    x = jnp.asarray(x)
    if x.dtype == jnp.float64:
        return jax.lax.platform_dependent(x, cpu=_sincos64, default=_sincos_xla)
    return _sincos_xla(x)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)


@jax.custom_jvp
def reciprocal(x):
    """1 / x, whose derivative −t/x² is (−r·r)·t with r = 1/x: no further division (JAX's derivative of
    1 / x divides again; the LDLᵀ pivots and the boundary layer are differentiated in every RK4 stage)."""
    return 1.0 / x


@reciprocal.defjvp
def _reciprocal_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    r = reciprocal(x)
    return r, -(r * r) * t


@jax.custom_jvp
def maximum(a, b):
    """`jnp.maximum` (the same values, NaN included) whose tangent is the larger argument's (a's at a tie):
    JAX's own splits ties evenly through two divisions per element, in every RK4 stage of a gradient."""
    return jnp.maximum(a, b)


@maximum.defjvp
def _maximum_jvp(primals, tangents):
    (a, b), (ta, tb) = primals, tangents
    return maximum(a, b), jnp.where(a >= b, ta, tb)


@jax.custom_jvp
def clip(x, lo, hi):
    """`jnp.clip` (the same values) whose tangent is x's inside [lo, hi] and the bound's outside (see `maximum`)."""
    return jnp.clip(x, lo, hi)


@clip.defjvp
def _clip_jvp(primals, tangents):
    (x, lo, hi), (tx, tlo, thi) = primals, tangents
    return clip(x, lo, hi), jnp.where(x < lo, tlo, jnp.where(x > hi, thi, tx))


def sin(x):
    return sincos(x)[0]


def cos(x):
    return sincos(x)[1]


# Taylor series of sin δ = δ + δ z P(z) and cos δ = 1 + z Q(z), z = δ², truncated per dtype:
# the first omitted term is δ¹³/13! (float64), δ⁹/9! (float32): below 1 ulp for |δ| ≤ 0.3 rad
_SIN_TAYLOR = tuple((-1.0) ** (j + 1) / math.factorial(2 * j + 3) for j in range(5))
_COS_TAYLOR = tuple((-1.0) ** (j + 1) / math.factorial(2 * j + 2) for j in range(6))
_SHIFT_TERMS = {jnp.dtype(jnp.float64): (5, 6), jnp.dtype(jnp.float32): (3, 4)}


def sincos_shift(s0, c0, delta):
    """(sin(x + δ), cos(x + δ)) from s0 = sin x, c0 = cos x and the increment δ (shapes that broadcast).

    Angle addition with sin δ, cos δ from their Taylor series (in float64 to δ¹¹ and δ¹², in
    float32 to δ⁷ and δ⁸): within a few ulp of `sincos(x + δ)` for |δ| ≤ 0.3 rad (checked in
    the tests), and for larger |δ| still far more accurate than an RK4 step over which an angle
    moves that much (whose local error is ~δ⁵/120). About 20 operations, a quarter of `sincos`.
    """
    n_sin, n_cos = _SHIFT_TERMS.get(jnp.result_type(delta), (5, 6))
    z = delta * delta
    sd = delta + delta * z * _poly(z, _SIN_TAYLOR[:n_sin])
    cd = 1.0 + z * _poly(z, _COS_TAYLOR[:n_cos])
    return s0 * cd + c0 * sd, c0 * cd - s0 * sd
