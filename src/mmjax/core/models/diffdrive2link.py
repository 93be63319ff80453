"""Model B, ``diffdrive2link``: a differential-drive base carrying a 2-link pitch arm.

Full coordinates q_f = [x, y, φ, θR, θL, θ1, θ2]: base pose (axle midpoint
x, y in m, heading φ in rad), wheel angles θR, θL (rad), shoulder angle θ1
from the horizontal forward (heading) direction and elbow angle θ2 relative to
link 1 (rad). The arm moves in the vertical plane that contains the heading;
gravity g along −z. Rolling without slipping (wheel radius r, half track b):

    ẋ = (r/2)(θ̇R + θ̇L) cos φ,  ẏ = (r/2)(θ̇R + θ̇L) sin φ,  φ̇ = (r/2b)(θ̇R − θ̇L),

i.e. q̇_f = S(q_f) q̇ with the reduced coordinates q = [θR, θL, θ1, θ2], fully
actuated by τ = [τR, τL, τ1, τ2] (N m). The pose is an extra kinematic state
(`Model.n_pose` = 3) integrated from the constraint.

Reduced dynamics by the Lagrange–d'Alembert principle (see `nonholonomic`),
M_r(q) q̈ + h_r(q, q̇) + G_r(q) = τ. By SE(2) symmetry none of the terms depends
on the pose. Two implementations: `DIFFDRIVE2LINK` (closed form, the fast
path) and `DIFFDRIVE2LINK_AUTODIFF` (autodiff of the full-coordinate energies
projected with S, the check).

Closed form. With the base's forward speed u = (r/2)(θ̇R + θ̇L), yaw rate
ω = (r/2b)(θ̇R − θ̇L) and the arm rates α = (θ̇1, θ̇2), the kinetic energy is

    T = ½ m_t u² + u B(θ)·α + ½ αᵀ M_a(θ) α + ½ I_z(θ) ω² + ½ Iw (θ̇R² + θ̇L²),

with m_t = m0 + m1 + m2, A(θ) = m1 lc1 cos θ1 + m2 (l1 cos θ1 + lc2 cos(θ1+θ2))
the first moment of the arm's forward reach, B = ∂A/∂θ, M_a the planar 2-link
mass matrix and I_z = I0 + Σ mi ai² + J1 cos² θ1 + J2 cos²(θ1+θ2) the yaw
inertia (ai the forward reach of COM i). The d'Alembert equations in
(u, ω, α), with the non-holonomic terms −A ω² (forward) and + u A ω (yaw), are
mapped to the wheels by the transpose of (θ̇R, θ̇L) -> (u, ω).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mmjax.core.fastmath import sincos
from mmjax.core.models.base import Model
from mmjax.core.models.nonholonomic import nonholonomic_model
from mmjax.core.pytree import pytree_dataclass, replace


@pytree_dataclass
class DiffDrive2LinkParams:
    """Physical parameters (SI).

    Base: wheel radius r (m), half track b (m), mass m0 (kg, wheels included,
    COM on the axle midpoint), yaw inertia I0 (kg m²) about the axle midpoint,
    wheel spin inertia Iw (kg m²) each; the shoulder sits above the axle
    midpoint at height h0 (m) (z measured from the floor). Link i (slender
    rod): mass mi (kg), length li (m), COM at lci (m) from its joint, inertia
    Ji (kg m²) about any axis through its COM normal to the rod (none about
    the rod). g (m/s²).
    """

    r: float = 0.1
    b: float = 0.25
    m0: float = 10.0
    I0: float = 0.5
    Iw: float = 0.005
    h0: float = 0.2
    m1: float = 2.0
    m2: float = 1.5
    l1: float = 0.5
    l2: float = 0.4
    lc1: float = 0.25
    lc2: float = 0.2
    J1: float = 2.0 * 0.5**2 / 12.0
    J2: float = 1.5 * 0.4**2 / 12.0
    g: float = 9.81


CHANNELS = ("thetaR", "thetaL", "theta1", "theta2")
POSE_NAMES = ("x", "y", "phi")
FULL_COORDINATES = ("x", "y", "phi", "thetaR", "thetaL", "theta1", "theta2")


def full_coordinates(q, pose):
    """q_f = [x, y, φ, θR, θL, θ1, θ2] (7,) from q (4,) and pose [x, y, φ] (3,)."""
    return jnp.concatenate([pose, q])


# ----------------------------------------------------------------------------
# full-coordinate description (the reference; written in the world frame)


def com_positions(p, q_f):
    """World positions (m) of the link COMs, (2, 3): rows link 1, link 2; columns x, y, z."""
    x, y, phi, _, _, t1, t2 = q_f
    heading = jnp.stack([jnp.cos(phi), jnp.sin(phi), jnp.zeros_like(phi)])
    up = jnp.array([0.0, 0.0, 1.0], dtype=heading.dtype)
    shoulder = jnp.stack([x, y, p.h0 + jnp.zeros_like(x)])
    reach = jnp.stack([p.lc1 * jnp.cos(t1), p.l1 * jnp.cos(t1) + p.lc2 * jnp.cos(t1 + t2)])
    height = jnp.stack([p.lc1 * jnp.sin(t1), p.l1 * jnp.sin(t1) + p.lc2 * jnp.sin(t1 + t2)])
    return shoulder + reach[:, None] * heading + height[:, None] * up


def tip_position(p, q_f):
    """World position (m) of the tip of link 2, (3,)."""
    x, y, phi, _, _, t1, t2 = q_f
    reach = p.l1 * jnp.cos(t1) + p.l2 * jnp.cos(t1 + t2)
    height = p.h0 + p.l1 * jnp.sin(t1) + p.l2 * jnp.sin(t1 + t2)
    return jnp.stack([x + reach * jnp.cos(phi), y + reach * jnp.sin(phi), height])


def kinetic_energy_full(p, q_f, qd_f):
    """T_f(q_f, q̇_f) (J) without constraints, q_f and q̇_f (7,).

    T_f = ½ m0 (ẋ² + ẏ²) + ½ I0 φ̇² + ½ Iw (θ̇R² + θ̇L²)
          + Σ_i [½ mi |v_ci|² + ½ Ji (β̇i² + φ̇² cos² βi)],  β1 = θ1, β2 = θ1 + θ2,
    with the COM velocities v_ci by differentiating `com_positions`.
    """
    xd, yd, phid, wr, wl, w1, w2 = qd_f
    _, vc = jax.jvp(lambda qf: com_positions(p, qf), (q_f,), (qd_f,))
    b1, b2 = q_f[5], q_f[5] + q_f[6]
    rods = p.J1 * (w1**2 + (phid * jnp.cos(b1)) ** 2) + p.J2 * ((w1 + w2) ** 2 + (phid * jnp.cos(b2)) ** 2)
    return 0.5 * (
        p.m0 * (xd**2 + yd**2)
        + p.I0 * phid**2
        + p.Iw * (wr**2 + wl**2)
        + p.m1 * jnp.sum(vc[0] ** 2)
        + p.m2 * jnp.sum(vc[1] ** 2)
        + rods
    )


def potential_energy_full(p, q_f):
    """V_f(q_f) (J) = g (m1 z_c1 + m2 z_c2); the base's COM height is constant and omitted."""
    z = com_positions(p, q_f)[:, 2]
    return p.g * (p.m1 * z[0] + p.m2 * z[1])


def selector(p, q_f):
    """S(q_f), (7, 4): admissible full velocities q̇_f = S q̇ for q̇ = [θ̇R, θ̇L, θ̇1, θ̇2]."""
    phi = q_f[2]
    rho, sigma = 0.5 * p.r, 0.5 * p.r / p.b
    c, s = rho * jnp.cos(phi), rho * jnp.sin(phi)
    z = jnp.zeros_like(c)
    one = jnp.ones_like(c)
    base = jnp.stack(
        [
            jnp.stack([c, c, z, z]),
            jnp.stack([s, s, z, z]),
            jnp.stack([sigma * one, -sigma * one, z, z]),
        ]
    )
    return jnp.concatenate([base, jnp.eye(4, dtype=c.dtype)])


# ----------------------------------------------------------------------------
# closed form (reduced, pose-free)


def _arm(p, q):
    """Configuration-dependent quantities of the arm (see module docstring)."""
    t1, t2 = q[2], q[3]
    s1, c1 = sincos(t1)
    s12, c12 = sincos(t1 + t2)
    ka = p.m1 * p.lc1 + p.m2 * p.l1
    kb = p.m2 * p.lc2
    a1 = p.lc1 * c1
    a2 = p.l1 * c1 + p.lc2 * c12
    A = ka * c1 + kb * c12  # kg m, first moment of forward reach
    B1 = -ka * s1 - kb * s12  # ∂A/∂θ1
    B2 = -kb * s12  # ∂A/∂θ2
    Iz = p.I0 + p.m1 * a1**2 + p.m2 * a2**2 + p.J1 * c1**2 + p.J2 * c12**2
    dIz1 = (
        -2.0 * p.m1 * a1 * p.lc1 * s1
        - 2.0 * p.m2 * a2 * (p.l1 * s1 + p.lc2 * s12)
        - 2.0 * p.J1 * c1 * s1
        - 2.0 * p.J2 * c12 * s12
    )
    dIz2 = -2.0 * p.m2 * a2 * p.lc2 * s12 - 2.0 * p.J2 * c12 * s12
    return dict(
        s1=s1,
        c1=c1,
        s12=s12,
        c12=c12,
        ka=ka,
        kb=kb,
        A=A,
        B1=B1,
        B2=B2,
        Iz=Iz,
        dIz1=dIz1,
        dIz2=dIz2,
    )


def mass_matrix(p, q):
    """M_r(q) = Sᵀ M_f S, (4, 4); depends on θ1, θ2 only."""
    a = _arm(p, q)
    rho, sigma = 0.5 * p.r, 0.5 * p.r / p.b
    mt = p.m0 + p.m1 + p.m2
    lin, yaw = rho**2 * mt, sigma**2 * a["Iz"]
    mrr = lin + yaw + p.Iw
    mrl = lin - yaw
    m1w, m2w = rho * a["B1"], rho * a["B2"]
    m22 = p.m2 * p.lc2**2 + p.J2
    c2 = sincos(q[3])[1]
    m12 = m22 + p.m2 * p.l1 * p.lc2 * c2
    m11 = p.m1 * p.lc1**2 + p.J1 + p.m2 * (p.l1**2 + 2.0 * p.l1 * p.lc2 * c2) + m22
    return jnp.stack(
        [
            jnp.stack([mrr, mrl, m1w, m2w]),
            jnp.stack([mrl, mrr, m1w, m2w]),
            jnp.stack([m1w, m1w, m11, m12]),
            jnp.stack([m2w, m2w, m12, m22]),
        ]
    )


def coriolis_force(p, q, qd):
    """Velocity term h_r(q, q̇) = Sᵀ(M_f Ṡ q̇ + C_f S q̇), (4,) (N m).

    Not the Christoffel term of M_r: it contains the non-holonomic terms
    −A ω² (forward) and + u A ω (yaw), which do no work.
    """
    a = _arm(p, q)
    rho, sigma = 0.5 * p.r, 0.5 * p.r / p.b
    wr, wl, w1, w2 = qd
    u = rho * (wr + wl)
    om = sigma * (wr - wl)
    w12 = w1 + w2
    izdot = a["dIz1"] * w1 + a["dIz2"] * w2
    h_u = -(a["ka"] * a["c1"] * w1**2 + a["kb"] * a["c12"] * w12**2) - a["A"] * om**2
    h_om = izdot * om + u * a["A"] * om
    e = p.m2 * p.l1 * p.lc2 * sincos(q[3])[0]
    h1 = -e * (2.0 * w1 * w2 + w2**2) - 0.5 * a["dIz1"] * om**2
    h2 = e * w1**2 - 0.5 * a["dIz2"] * om**2
    return jnp.stack([rho * h_u + sigma * h_om, rho * h_u - sigma * h_om, h1, h2])


def gravity(p, q):
    """G_r(q) = Sᵀ ∂V_f/∂q_f, (4,) (N m); zero on the wheels."""
    a = _arm(p, q)
    g1 = p.g * a["A"]
    g2 = p.g * a["kb"] * a["c12"]
    z = jnp.zeros_like(g1)
    return jnp.stack([z, z, g1, g2])


def pose_rate(p, q, qd, pose):
    """[ẋ, ẏ, φ̇] (m/s, m/s, rad/s), (3,), from the rolling constraint."""
    u = 0.5 * p.r * (qd[0] + qd[1])
    om = 0.5 * p.r / p.b * (qd[0] - qd[1])
    s, c = sincos(pose[2])
    return jnp.stack([u * c, u * s, om])


def base_map(p):
    """(4, 2): wheel and joint rates per unit base speed and yaw rate, q̇ = B [v, ω].

    θ̇R = (v + b ω)/r, θ̇L = (v − b ω)/r (the inverse of the rolling constraint); the
    arm rows are zero. Used by the ``path`` reference (see `mmjax.core.path`).
    """
    inv_r = 1.0 / p.r
    z = jnp.zeros_like(inv_r)
    return jnp.stack(
        [
            jnp.stack([inv_r, p.b * inv_r]),
            jnp.stack([inv_r, -p.b * inv_r]),
            jnp.stack([z, z]),
            jnp.stack([z, z]),
        ]
    )


def kinetic_energy(p, q, qd):
    """Reduced T_r(q, q̇) = T_f(q_f, S q̇) (J); the pose does not matter (taken as 0)."""
    q_f = full_coordinates(q, jnp.zeros((3,), dtype=q.dtype))
    return kinetic_energy_full(p, q_f, selector(p, q_f) @ qd)


def potential_energy(p, q):
    """Reduced V_r(q) = V_f(q_f) (J)."""
    return potential_energy_full(p, full_coordinates(q, jnp.zeros((3,), dtype=q.dtype)))


def with_payload(p, mass):
    """Lump a point mass (kg) at the tip of link 2 into link 2's mass, COM and inertia.

    Exact for the slender-rod model: a point on the rod's axis has no inertia
    about that axis and mass·d² about every normal axis, like the rod itself.
    """
    m2 = p.m2 + mass
    lc2 = (p.m2 * p.lc2 + mass * p.l2) / m2
    J2 = p.J2 + p.m2 * (p.lc2 - lc2) ** 2 + mass * (p.l2 - lc2) ** 2
    return replace(p, m2=m2, lc2=lc2, J2=J2)


_META = dict(
    channels=CHANNELS,
    units=("rad", "rad", "rad", "rad"),
    torque_units=("N m", "N m", "N m", "N m"),
    with_payload=with_payload,
    pose_names=POSE_NAMES,
    initial_pose=(0.0, 0.0, 0.0),
    base_map=base_map,
    # a mobile manipulator follows a base path by default (a figure-eight, see `mmjax.core.path`);
    # its results go to results/diffdrive2link, not over the paper's
    config_defaults={"reference": {"kind": "path"}, "run": {"name": "diffdrive2link"}},
)

DIFFDRIVE2LINK = Model(
    name="diffdrive2link",
    n=4,
    nominal=DiffDrive2LinkParams(),
    mass_matrix=mass_matrix,
    coriolis_force=coriolis_force,
    gravity=gravity,
    kinetic_energy=kinetic_energy,
    potential_energy=potential_energy,
    n_pose=3,
    pose_rate=pose_rate,
    **_META,
)

DIFFDRIVE2LINK_AUTODIFF = nonholonomic_model(
    "diffdrive2link_autodiff",
    4,
    DiffDrive2LinkParams(),
    kinetic_energy_full,
    potential_energy_full,
    selector,
    full_coordinates,
    pose_indices=(0, 1, 2),
    **_META,
)
