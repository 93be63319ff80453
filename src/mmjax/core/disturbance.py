"""External disturbance d(t) per channel: a sum of families.

    d_i(t) = bias_i + Σ_k A_ik sin(ω_ik t + φ_ik) + Σ_j H_ij 1[t ≥ t_ij]

The paper's f = 5 + 0.15 sin t is bias 5 plus one sine mode. Random
multi-sines and band-limited noise (random Fourier modes) are more sine modes;
steps at random times are the step terms. Shapes: bias (n,), sine_* (n, K),
step_* (n, S); K or S may be 0.
"""

from __future__ import annotations

import jax.numpy as jnp

from mmjax.core.fastmath import sin
from mmjax.core.pytree import pytree_dataclass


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
