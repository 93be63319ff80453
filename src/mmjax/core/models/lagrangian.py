"""Models derived automatically from their energies with JAX autodiff.

Give the kinetic energy T(p, q, q̇) (quadratic in q̇) and the potential energy
V(p, q); `lagrangian_model` returns a `Model` with

    M(q) = ∂²T/∂q̇²,   C(q, q̇) q̇ from the Christoffel symbols of M,   G(q) = ∂V/∂q.

This is the reference against which closed-form models are tested, and the way
to define a new holonomic model from its energies alone.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from mmjax.core.models.base import Model, coriolis_matrix


def lagrangian_model(
    name: str,
    n: int,
    nominal,
    kinetic_energy: Callable,
    potential_energy: Callable,
    **metadata,
) -> Model:
    """Build a `Model` from T(p, q, q̇) and V(p, q) (both in J).

    Args:
        name: model name.
        n: degrees of freedom.
        nominal: nominal parameters: a dict of floats, a dataclass, or a parameter pytree (see `parameters`).
        kinetic_energy: T(p, q, qd) -> scalar, quadratic in qd.
        potential_energy: V(p, q) -> scalar.
        metadata: further `Model` fields (channels, units, torque_units, with_payload, ...);
            channels default to "q1".."qn", units to "SI".
    Raises:
        ValueError: parameters or metadata that do not fit (e.g. 2 channel names for 3 coordinates),
            naming the field.
    """

    def mass_matrix(p, q):
        zeros = jnp.zeros_like(q)
        return jax.hessian(kinetic_energy, argnums=2)(p, q, zeros)

    def coriolis_force(p, q, qd):
        return coriolis_matrix(mass_matrix, p, q, qd) @ qd

    def gravity(p, q):
        return jax.grad(potential_energy, argnums=1)(p, q)

    return Model(
        name=name,
        n=n,
        nominal=nominal,
        mass_matrix=mass_matrix,
        coriolis_force=coriolis_force,
        gravity=gravity,
        kinetic_energy=kinetic_energy,
        potential_energy=potential_energy,
        **metadata,
    )
