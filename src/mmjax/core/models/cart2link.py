"""Model A, ``cart2link``: a base on a horizontal line carrying a planar 2-link arm.

Vertical x–z plane, gravity g along −z. q = [x, θ1, θ2]: base position (m),
shoulder angle from horizontal (rad), elbow angle relative to link 1 (rad).
Inputs τ = [F_base (N), τ1 (N m), τ2 (N m)].

Two implementations of the same dynamics: `CART2LINK` (closed form, the fast
path) and `CART2LINK_AUTODIFF` (from the energies with autodiff, the check).
"""

from __future__ import annotations

import jax.numpy as jnp

from mmjax.core.fastmath import sincos
from mmjax.core.models.base import Model
from mmjax.core.models.lagrangian import lagrangian_model
from mmjax.core.pytree import pytree_dataclass, replace


@pytree_dataclass
class Cart2LinkParams:
    """Physical parameters (SI). Link i: mass mi (kg), length li (m), COM at lci (m)
    from its joint, inertia Ji about its COM (kg m²). Base mass m0 (kg); g (m/s²)."""

    m0: float = 10.0
    m1: float = 2.0
    m2: float = 1.5
    l1: float = 0.5
    l2: float = 0.4
    lc1: float = 0.25
    lc2: float = 0.2
    J1: float = 2.0 * 0.5**2 / 12.0
    J2: float = 1.5 * 0.4**2 / 12.0
    g: float = 9.81


def _com_velocities(p, q, qd):
    _, t1, t2 = q
    xd, w1, w2 = qd
    s1, c1 = jnp.sin(t1), jnp.cos(t1)
    s12, c12 = jnp.sin(t1 + t2), jnp.cos(t1 + t2)
    v1 = (xd - p.lc1 * s1 * w1, p.lc1 * c1 * w1)
    v2 = (
        xd - p.l1 * s1 * w1 - p.lc2 * s12 * (w1 + w2),
        p.l1 * c1 * w1 + p.lc2 * c12 * (w1 + w2),
    )
    return v1, v2


def kinetic_energy(p, q, qd):
    """T (J) = ½ m0 ẋ² + Σ ½ mi |v_ci|² + ½ J1 θ̇1² + ½ J2 (θ̇1 + θ̇2)²."""
    (v1x, v1z), (v2x, v2z) = _com_velocities(p, q, qd)
    _, w1, w2 = qd
    return 0.5 * (
        p.m0 * qd[0] ** 2 + p.m1 * (v1x**2 + v1z**2) + p.m2 * (v2x**2 + v2z**2) + p.J1 * w1**2 + p.J2 * (w1 + w2) ** 2
    )


def potential_energy(p, q):
    """V (J) = g (m1 z_c1 + m2 z_c2)."""
    _, t1, t2 = q
    return p.g * (p.m1 * p.lc1 * jnp.sin(t1) + p.m2 * (p.l1 * jnp.sin(t1) + p.lc2 * jnp.sin(t1 + t2)))


def _trig(q, trig=None):
    """sin/cos of θ1, θ2 and θ1 + θ2 (shared by M, C, G) from those of θ1, θ2 (``trig``, or two sincos)."""
    (s1, c1), (s2, c2) = (sincos(q[1]), sincos(q[2])) if trig is None else trig
    return s1, c1, s2, c2, s1 * c2 + c1 * s2, c1 * c2 - s1 * s2


def mass_matrix(p, q):
    """M(q), (3, 3)."""
    return _mass(p, _trig(q))


def _mass(p, trig):
    a = p.m1 * p.lc1 + p.m2 * p.l1
    b = p.m2 * p.lc2
    s1, _, _, c2, s12, _ = trig
    m00 = p.m0 + p.m1 + p.m2
    m01 = -a * s1 - b * s12
    m02 = -b * s12
    m22 = p.m2 * p.lc2**2 + p.J2
    m12 = m22 + p.m2 * p.l1 * p.lc2 * c2
    m11 = p.m1 * p.lc1**2 + p.J1 + p.m2 * (p.l1**2 + 2.0 * p.l1 * p.lc2 * c2) + m22
    return jnp.stack(
        [
            jnp.stack([m00, m01, m02]),
            jnp.stack([m01, m11, m12]),
            jnp.stack([m02, m12, m22]),
        ]
    )


def coriolis_force(p, q, qd):
    """C(q, q̇) q̇, (3,)."""
    return _coriolis(p, _trig(q), qd)


def _coriolis(p, trig, qd):
    _, w1, w2 = qd
    _, c1, s2, _, _, c12 = trig
    a = p.m1 * p.lc1 + p.m2 * p.l1
    b = p.m2 * p.lc2
    e = p.m2 * p.l1 * p.lc2 * s2
    h0 = -a * c1 * w1**2 - b * c12 * (w1 + w2) ** 2
    h1 = -e * (2.0 * w1 * w2 + w2**2)
    h2 = e * w1**2
    return jnp.stack([h0, h1, h2])


def gravity(p, q):
    """G(q) = ∂V/∂q, (3,)."""
    return _gravity(p, _trig(q))


def _gravity(p, trig):
    _, c1, _, _, _, c12 = trig
    g2 = p.g * p.m2 * p.lc2 * c12
    g1 = p.g * (p.m1 * p.lc1 + p.m2 * p.l1) * c1 + g2
    return jnp.stack([jnp.zeros_like(g1), g1, g2])


def terms(p, q, qd):
    """(M, C q̇, G) sharing one evaluation of the trigonometry."""
    return trig_terms(p, None, q, qd)


def trig_terms(p, trig, q, qd):
    """`terms` from ((sin θ1, cos θ1), (sin θ2, cos θ2)) (``Model.angles`` = (1, 2)); None: from q."""
    trig = _trig(q, trig)
    return _mass(p, trig), _coriolis(p, trig, qd), _gravity(p, trig)


def with_payload(p, mass):
    """Lump a point mass (kg) at the tip of link 2 into link 2's mass, COM and inertia."""
    m2 = p.m2 + mass
    lc2 = (p.m2 * p.lc2 + mass * p.l2) / m2
    J2 = p.J2 + p.m2 * (p.lc2 - lc2) ** 2 + mass * (p.l2 - lc2) ** 2
    return replace(p, m2=m2, lc2=lc2, J2=J2)


_META = dict(
    channels=("x", "theta1", "theta2"),
    units=("m", "rad", "rad"),
    torque_units=("N", "N m", "N m"),
    with_payload=with_payload,
)

CART2LINK = Model(
    name="cart2link",
    n=3,
    nominal=Cart2LinkParams(),
    mass_matrix=mass_matrix,
    coriolis_force=coriolis_force,
    gravity=gravity,
    terms_fn=terms,
    angles=(1, 2),
    trig_terms_fn=trig_terms,
    kinetic_energy=kinetic_energy,
    potential_energy=potential_energy,
    **_META,
)

CART2LINK_AUTODIFF = lagrangian_model(
    "cart2link_autodiff",
    3,
    Cart2LinkParams(),
    kinetic_energy,
    potential_energy,
    **_META,
)
