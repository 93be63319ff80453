"""Gains ↔ unconstrained parameters θ: log-parameterized, the Lyapunov condition kept by construction.

Every tuned gain is ``g = g0·exp(θ)`` relative to its start (positive), and
h (c1 + k) > ¼ is kept **by reparameterization**: one tuned gain of (h, c1, k)
carries a shift, e.g. ``h = 1/(4(c1 + k)) + (h0 − 1/(4(c1_0 + k0)))·exp(θ_h)``,
so every θ gives h (c1 + k) > ¼ exactly; no penalty, no projection.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from mmjax.config.tune import TUNABLE
from mmjax.core.gains import Gains
from mmjax.domain.stability import boundary


@dataclasses.dataclass(frozen=True)
class GainParam:
    """Unconstrained θ (dict gain name -> (n,) or ()) ↔ `Gains`, relative to the start `gains0`.

    Non-carrier tuned gains: g = g0·exp(θ). The stability carrier (h if tuned, else c1, else k)
    is g = shift + (g0 − shift0)·exp(θ), where shift keeps h (c1 + k) > ¼ for every θ:
    h: 1/(4(c1 + k)); c1: relu(1/(4h) − k); k: relu(1/(4h) − c1). θ is clipped to
    ±log(max_factor) (the free part of a gain stays within ×/÷ max_factor of its start).
    """

    names: tuple
    per_channel: bool = True
    max_factor: float = 20.0

    @property
    def carrier(self) -> str | None:
        return next((g for g in ("h", "c1", "k") if g in self.names), None)

    def init(self, gains0: Gains) -> dict:
        n = gains0.c1.shape[-1]
        shape = (n,) if self.per_channel else ()
        return {g: jnp.zeros(shape, jnp.float64) for g in self.names}

    @staticmethod
    def shift(name, c1, k, h):
        """The carrier's value on the stability boundary (`mmjax.domain.stability.boundary`), at least 0."""
        return jax.nn.relu(boundary(name, c1, k, h))

    def gains(self, theta: dict, gains0: Gains) -> Gains:
        bound = math.log(self.max_factor)
        t = {g: jnp.clip(theta[g], -bound, bound) for g in self.names}
        vals = {g: getattr(gains0, g) for g in TUNABLE}
        for g in self.names:
            if g != self.carrier:
                vals[g] = vals[g] * jnp.exp(t[g])
        c = self.carrier
        if c is not None:
            g0 = {x: getattr(gains0, x) for x in ("c1", "k", "h")}
            free0 = g0[c] - self.shift(c, g0["c1"], g0["k"], g0["h"])
            shift = self.shift(c, vals["c1"], vals["k"], vals["h"])
            vals[c] = shift + free0 * jnp.exp(t[c])
        return Gains(**vals)

    def clip(self, theta: dict) -> dict:
        bound = math.log(self.max_factor)
        return {g: jnp.clip(v, -bound, bound) for g, v in theta.items()}
