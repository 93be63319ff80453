"""Nonholonomic models derived automatically by the Lagrange–d'Alembert principle.

A system with full coordinates q_f (N,), kinetic energy T_f(p, q_f, q̇_f)
(quadratic in q̇_f) and potential energy V_f(p, q_f), subject to linear velocity
constraints A(q_f) q̇_f = 0 whose admissible velocities are q̇_f = S(q_f) q̇ with
q̇ (n,) the independent (reduced) velocities. The constraint forces do no work
on admissible velocities (d'Alembert), so projecting the full equations on the
columns of S removes them:

    Sᵀ [M_f q̈_f + C_f q̇_f + G_f] = Sᵀ B τ,   q̈_f = S q̈ + Ṡ q̇,

which gives the reduced model M_r q̈ + h_r(q, q̇) + G_r = τ_r with

    M_r = Sᵀ M_f S,   h_r = Sᵀ (M_f Ṡ q̇ + C_f S q̇),   G_r = Sᵀ ∂V_f/∂q_f.

This is not Lagrange's equations applied to the constrained kinetic energy
T_f(q_f, S q̇): for nonholonomic constraints those are wrong (they miss the
terms from the non-integrability of S). `h_r` does no work beyond the change
of the kinetic energy (q̇ᵀ h_r = ½ q̇ᵀ Ṁ_r q̇), but it is in general not the
Christoffel term of M_r.

The reduced coordinates q are the entries of q_f that S maps to themselves
(e.g. wheel and joint angles); the others (the pose, n_pose entries) are
integrated beside q from the rows of S q̇. The builder assumes the dynamics are
invariant under changes of the pose (a symmetry, e.g. SE(2) for a planar base),
so M_r, h_r, G_r are evaluated at a reference pose and depend on q only.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.core.models.base import Model, coriolis_matrix


def full_mass_matrix(kinetic_full: Callable, p, q_f):
    """M_f(q_f) = ∂²T_f/∂q̇_f², (N, N)."""
    return jax.hessian(kinetic_full, argnums=2)(p, q_f, jnp.zeros_like(q_f))


def reduced_terms(kinetic_full: Callable, potential_full: Callable, selector: Callable, p, q_f, qd):
    """Lagrange–d'Alembert reduced terms at the full configuration q_f (N,).

    Args:
        kinetic_full: T_f(p, q_f, qd_f) -> scalar (J), quadratic in qd_f.
        potential_full: V_f(p, q_f) -> scalar (J).
        selector: S(p, q_f) -> (N, n), admissible velocities qd_f = S qd.
        p: parameter pytree.
        q_f: full coordinates (N,).
        qd: reduced velocities (n,).
    Returns:
        (M_r (n, n), h_r (n,), G_r (n,)): reduced mass matrix, velocity term
        Sᵀ(M_f Ṡ q̇ + C_f S q̇) and generalized gravity Sᵀ ∂V_f/∂q_f.
    """

    def mass(p_, qf):
        return full_mass_matrix(kinetic_full, p_, qf)

    def full_terms(qf, qd_f):
        M_f = mass(p, qf)
        c_f = coriolis_matrix(mass, p, qf, qd_f) @ qd_f
        return M_f, c_f, jax.grad(potential_full, argnums=1)(p, qf)

    return constrained_terms(full_terms, lambda qf: selector(p, qf), q_f, qd)


def constrained_terms(full_terms: Callable, selector: Callable, q_f, qd):
    """The reduced terms (M_r, h_r, G_r) from the full ones.

    Args:
        full_terms: (q_f, qd_f) -> (M_f (N, N), C_f q̇_f (N,), G_f (N,)).
        selector: q_f -> S (N, n), admissible velocities qd_f = S qd.
        q_f: full coordinates (N,); qd: reduced velocities (n,).
    Returns:
        (Sᵀ M_f S, Sᵀ (M_f Ṡ q̇ + C_f S q̇), Sᵀ G_f).
    """
    S = selector(q_f)
    qd_f = S @ qd
    # Ṡ q̇ = (dS/dt along qd_f) q̇: a directional derivative of q_f -> S(q_f) q̇
    _, sdot_qd = jax.jvp(lambda qf: selector(qf) @ qd, (q_f,), (qd_f,))
    M_f, c_f, g_f = full_terms(q_f, qd_f)
    return S.T @ M_f @ S, S.T @ (M_f @ sdot_qd + c_f), S.T @ g_f


def nonholonomic_model(
    name: str,
    n: int,
    nominal,
    kinetic_full: Callable,
    potential_full: Callable,
    selector: Callable,
    full_coordinates: Callable,
    pose_indices: Sequence[int],
    **metadata,
) -> Model:
    """Build a reduced `Model` from full-coordinate energies and the constraint basis S.

    Args:
        name: model name.
        n: number of reduced coordinates (= inputs).
        nominal: nominal parameter pytree.
        kinetic_full: T_f(p, q_f, qd_f) -> scalar (J), quadratic in qd_f.
        potential_full: V_f(p, q_f) -> scalar (J).
        selector: S(p, q_f) -> (N, n) with qd_f = S(q_f) qd.
        full_coordinates: (q (n,), pose (n_pose,)) -> q_f (N,).
        pose_indices: positions of the pose entries in q_f (n_pose of them);
            ``pose_rate`` returns those rows of S q̇.
        metadata: further `Model` fields (channels, units, with_payload, ...).
    Returns:
        A `Model` whose M, C q̇ (the velocity term h_r) and G are evaluated at
        the zero pose (valid by the assumed pose symmetry), whose energies are
        T_f(q_f, S q̇) and V_f(q_f) at that pose, and whose ``pose_rate`` is
        read from S q̇.
    """
    pose_idx = np.asarray(tuple(pose_indices), dtype=np.int32)
    n_pose = len(pose_idx)

    def at_zero_pose(q):
        return full_coordinates(q, jnp.zeros((n_pose,), dtype=q.dtype))

    def terms(p, q, qd):
        return reduced_terms(kinetic_full, potential_full, selector, p, at_zero_pose(q), qd)

    def mass_matrix(p, q):
        return terms(p, q, jnp.zeros_like(q))[0]

    def coriolis_force(p, q, qd):
        return terms(p, q, qd)[1]

    def gravity(p, q):
        q_f = at_zero_pose(q)
        return selector(p, q_f).T @ jax.grad(potential_full, argnums=1)(p, q_f)

    def kinetic_energy(p, q, qd):
        q_f = at_zero_pose(q)
        return kinetic_full(p, q_f, selector(p, q_f) @ qd)

    def potential_energy(p, q):
        return potential_full(p, at_zero_pose(q))

    def pose_rate(p, q, qd, pose):
        q_f = full_coordinates(q, pose)
        return (selector(p, q_f) @ qd)[pose_idx]

    return Model(
        name=name,
        n=n,
        nominal=nominal,
        mass_matrix=mass_matrix,
        coriolis_force=coriolis_force,
        gravity=gravity,
        kinetic_energy=kinetic_energy,
        potential_energy=potential_energy,
        n_pose=n_pose,
        pose_rate=pose_rate,
        **metadata,
    )
