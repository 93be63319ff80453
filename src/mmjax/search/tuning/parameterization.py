"""Gains ↔ unconstrained parameters θ: log-parameterized, the law's stability condition kept by construction.

Every tuned positive (or non-negative) parameter is ``g = g0·exp(θ)`` relative to its start; a
real-valued one is ``g = g0 + θ``. A law that states a stability condition with a boundary
(`mmjax.core.law.Controller.boundary`, e.g. SMC's h (c1 + k) > ¼) keeps it **by
reparameterization**: one tuned parameter of its `boundary_params` carries a shift, e.g.
``h = 1/(4(c1 + k)) + (h0 − 1/(4(c1_0 + k0)))·exp(θ_h)``, so every θ satisfies the condition
exactly; no penalty, no projection.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from mmjax.domain.params import REAL


@dataclasses.dataclass(frozen=True)
class GainParam:
    """Unconstrained θ (dict name -> (n,) or ()) ↔ the law parameters (dict), relative to the start `gains0`.

    Non-carrier tuned parameters: g = g0·exp(θ) (g0 + θ for `REAL` ones, named in `additive`). The
    stability carrier (the first of the law's `boundary_params` that is tuned) is
    g = shift + (g0 − shift0)·exp(θ), where shift = relu(boundary) keeps the condition for every θ.
    θ is clipped to ±log(max_factor) (the free part of a gain stays within ×/÷ max_factor of its start).
    law: the `Controller` whose boundary is kept (None: none).
    """

    names: tuple
    per_channel: bool = True
    max_factor: float = 20.0
    additive: tuple = ()
    law: object = None

    @classmethod
    def of(cls, names, per_channel, max_factor, controller, params) -> GainParam:
        """For tuned `names` of a controller and its observer (`params`: their `Param`s)."""
        real = tuple(p.name for p in params if p.name in names and p.sign == REAL)
        return cls(tuple(names), per_channel, max_factor, real, controller if controller.boundary else None)

    @property
    def carrier(self) -> str | None:
        if self.law is None:
            return None
        return next((g for g in self.law.boundary_params if g in self.names), None)

    def init(self, gains0: dict) -> dict:
        n = jnp.shape(gains0[self.names[0]])[-1] if jnp.ndim(gains0[self.names[0]]) else 1
        shape = (n,) if self.per_channel else ()
        return {g: jnp.zeros(shape if jnp.ndim(gains0[g]) else (), jnp.float64) for g in self.names}

    def shift(self, name, values):
        """The carrier's value on the stability boundary (`Controller.boundary`), at least 0."""
        return jax.nn.relu(self.law.boundary(name, values))

    def gains(self, theta: dict, gains0: dict) -> dict:
        bound = math.log(self.max_factor)
        t = {g: jnp.clip(theta[g], -bound, bound) for g in self.names}
        vals = dict(gains0)
        for g in self.names:
            if g != self.carrier:
                vals[g] = vals[g] + t[g] if g in self.additive else vals[g] * jnp.exp(t[g])
        c = self.carrier
        if c is not None:
            free0 = gains0[c] - self.shift(c, gains0)
            vals[c] = self.shift(c, vals) + free0 * jnp.exp(t[c])
        return vals

    def clip(self, theta: dict) -> dict:
        bound = math.log(self.max_factor)
        return {g: jnp.clip(v, -bound, bound) for g, v in theta.items()}
