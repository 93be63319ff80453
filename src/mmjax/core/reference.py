"""Desired trajectories q_d(t) with their first two derivatives (and optionally a desired pose).

A reference is a kind (static name) plus a parameter pytree; evaluating it
returns a `Reference` (q_d, q̇_d, q̈_d). References are shared by all samples of
a batch, so under vmap they are computed once per time step, not per sample.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp

from mmjax.core.control import Reference
from mmjax.core.fastmath import sincos
from mmjax.core.path import path_reference
from mmjax.core.pytree import pytree_dataclass
from mmjax.core.spline import spline_reference
from mmjax.domain.choices import ReferenceKind


@pytree_dataclass
class SineReference:
    """q_d,i(t) = offset_i + amplitude_i sin(frequency_i t + phase_i); frequency in rad/s. Each (n,)."""

    amplitude: jnp.ndarray
    frequency: jnp.ndarray
    phase: jnp.ndarray
    offset: jnp.ndarray


def sine_reference(rp: SineReference, t) -> Reference:
    arg = rp.frequency * t + rp.phase
    s, c = sincos(arg)
    w = rp.frequency
    return Reference(rp.offset + rp.amplitude * s, rp.amplitude * w * c, -rp.amplitude * w * w * s)


# kind -> evaluate(params, t) -> Reference; "path": a base path plus arm sines (see `mmjax.core.path`); "file": a
# planner's samples as a cubic spline (`mmjax.core.spline`)
REFERENCES: dict[ReferenceKind, Callable] = {
    ReferenceKind.SINE: sine_reference,
    ReferenceKind.PATH: path_reference,
    ReferenceKind.FILE: spline_reference,
}


def evaluate_reference(kind: str, rp, t) -> Reference:
    return REFERENCES[kind](rp, t)
