"""External disturbance d(t) per channel: a sum of families.

    d_i(t) = bias_i + Σ_k A_ik sin(ω_ik t + φ_ik) + Σ_j H_ij 1[t ≥ t_ij]

The paper's f = 5 + 0.15 sin t is bias 5 plus one sine mode. Random
multi-sines and band-limited noise (random Fourier modes) are more sine modes;
steps at random times are the step terms. Shapes: bias (n,), sine_* (n, K),
step_* (n, S); K or S may be 0.

An RK4 step needs d at its start, midpoint and end. `step_disturbance` gives all three from one
sincos per sine mode: the later values by angle addition with the constant rotations by ω·dt/2
and ω·dt (`rotations`, computed once per rollout), each mode and channel a scalar per sample
(under `vmap` a contiguous (B,) array, like `mmjax.core.svec`), instead of three sines per mode
over (n, K) arrays whose short inner axes do not vectorize.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from mmjax.core.fastmath import sin, sincos
from mmjax.core.pytree import pytree_dataclass
from mmjax.core.svec import SVec


@pytree_dataclass
class Disturbance:
    """Disturbance parameters (units of the generalized forces; ω in rad/s, t in s)."""

    bias: jnp.ndarray
    sine_amplitude: jnp.ndarray
    sine_frequency: jnp.ndarray
    sine_phase: jnp.ndarray
    step_time: jnp.ndarray
    step_height: jnp.ndarray


def disturbance_force(dist: Disturbance, t):
    """d(t), (n,)."""
    d = dist.bias
    if dist.sine_amplitude.shape[-1]:
        d = d + jnp.sum(dist.sine_amplitude * sin(dist.sine_frequency * t + dist.sine_phase), axis=-1)
    if dist.step_time.shape[-1]:
        d = d + jnp.sum(jnp.where(t >= dist.step_time, dist.step_height, 0.0), axis=-1)
    return d


class Rotations(NamedTuple):
    """Per channel, per sine mode: (A, ω, φ, sin ωh, cos ωh, sin ω·dt, cos ω·dt) with h = dt/2; per channel,
    per step: (t_step, H). Scalars of one sample."""

    bias: tuple
    modes: tuple
    steps: tuple


def rotations(dist: Disturbance, dt: float) -> Rotations:
    """The constants of `step_disturbance` for step size dt (s); once per rollout, outside the time loop."""
    n, k = dist.sine_amplitude.shape
    sh, ch = sincos(dist.sine_frequency * (dt / 2))
    se, ce = sincos(dist.sine_frequency * dt)
    parts = (dist.sine_amplitude, dist.sine_frequency, dist.sine_phase, sh, ch, se, ce)
    modes = tuple(tuple(tuple(a[i, j] for a in parts) for j in range(k)) for i in range(n))
    steps = tuple(
        tuple((dist.step_time[i, j], dist.step_height[i, j]) for j in range(dist.step_time.shape[1])) for i in range(n)
    )
    return Rotations(tuple(dist.bias[i] for i in range(n)), modes, steps)


def step_disturbance(rot: Rotations, t, dt: float) -> tuple[SVec, SVec, SVec]:
    """d(t), d(t + dt/2), d(t + dt) as `SVec`s of n channels (the RK4 stages' disturbances)."""
    start, mid, end = [], [], []
    for bias, modes, steps in zip(rot.bias, rot.modes, rot.steps, strict=True):
        d0 = dm = d1 = bias
        for a, w, phi, sh, ch, se, ce in modes:
            s, c = sincos(w * t + phi)
            d0 = d0 + a * s
            dm = dm + a * (s * ch + c * sh)
            d1 = d1 + a * (s * ce + c * se)
        for ts, h in steps:
            d0 = d0 + jnp.where(t >= ts, h, 0.0)
            dm = dm + jnp.where(t + dt / 2 >= ts, h, 0.0)
            d1 = d1 + jnp.where(t + dt >= ts, h, 0.0)
        start.append(d0), mid.append(dm), end.append(d1)
    return SVec(start), SVec(mid), SVec(end)


def paper_disturbance(n: int, bias: float = 5.0, amplitude: float = 0.15, frequency: float = 1.0):
    """The paper's f = 5 + 0.15 sin t on every channel."""
    full = lambda v: jnp.full((n, 1), v)  # noqa: E731
    return Disturbance(
        bias=jnp.full((n,), bias),
        sine_amplitude=full(amplitude),
        sine_frequency=full(frequency),
        sine_phase=full(0.0),
        step_time=jnp.zeros((n, 0)),
        step_height=jnp.zeros((n, 0)),
    )
