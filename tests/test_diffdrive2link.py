"""diffdrive2link: closed form against the d'Alembert autodiff builder and against an
independent multiplier simulation in full coordinates; invariants of the reduced model."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mmjax  # noqa: F401  (enables float64)
from mmjax.core.control import SMC
from mmjax.core.disturbance import paper_disturbance
from mmjax.core.loop import Plant, Scenario, System
from mmjax.core.models import (
    DIFFDRIVE2LINK,
    DIFFDRIVE2LINK_AUTODIFF,
    MODELS,
    DiffDrive2LinkParams,
    coriolis_matrix,
    lagrangian_model,
)
from mmjax.core.models.diffdrive2link import (
    full_coordinates,
    kinetic_energy,
    kinetic_energy_full,
    potential_energy,
    potential_energy_full,
    selector,
    tip_position,
    with_payload,
)
from mmjax.core.models.nonholonomic import full_mass_matrix, reduced_terms
from mmjax.core.observer import NDO
from mmjax.core.reference import SineReference
from mmjax.core.rollout import rollout

FIELDS = [f.name for f in dataclasses.fields(DiffDrive2LinkParams)]
P = DIFFDRIVE2LINK.nominal
CLOSED, AUTO = DIFFDRIVE2LINK, DIFFDRIVE2LINK_AUTODIFF
# Lagrange's equations applied to the constrained kinetic energy: wrong for this system
NAIVE = lagrangian_model(
    "diffdrive2link_naive",
    4,
    P,
    kinetic_energy,
    potential_energy,
    n_pose=3,
    pose_rate=DIFFDRIVE2LINK.pose_rate,
)


def perturbed_params(key, count):
    """Parameters scaled by uniform factors in [0.5, 1.5], batched (count,)."""
    factors = jax.random.uniform(key, (count, len(FIELDS)), minval=0.5, maxval=1.5)
    return DiffDrive2LinkParams(**{f: getattr(P, f) * factors[:, i] for i, f in enumerate(FIELDS)})


@pytest.fixture(scope="module")
def samples():
    kq, kv, kp, kpose = jax.random.split(jax.random.key(7), 4)
    count = 48
    q = jax.random.uniform(kq, (count, 4), minval=-3.0, maxval=3.0)
    qd = jax.random.uniform(kv, (count, 4), minval=-3.0, maxval=3.0)
    pose = jax.random.uniform(kpose, (count, 3), minval=-5.0, maxval=5.0)
    return perturbed_params(kp, count), q, qd, pose


def _terms(model):
    def f(p, q, qd):
        return model.mass_matrix(p, q), model.coriolis_force(p, q, qd), model.gravity(p, q)

    return jax.jit(jax.vmap(f))


CLOSED_TERMS = _terms(CLOSED)  # (M, h, G), batched


# ---------------------------------------------------------------------------- (a)


def test_registered():
    assert MODELS["diffdrive2link"] is CLOSED and MODELS["diffdrive2link_autodiff"] is AUTO
    for m in (CLOSED, AUTO):
        assert (m.n, m.n_pose, m.pose_names) == (4, 3, ("x", "y", "phi"))
        assert m.channels == ("thetaR", "thetaL", "theta1", "theta2")


def test_closed_form_matches_autodiff(samples):
    p, q, qd, _ = samples
    for a, b, what in zip(CLOSED_TERMS(p, q, qd), _terms(AUTO)(p, q, qd), ("M", "h", "G"), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10, err_msg=what)


def test_pose_independence(samples):
    """By SE(2) symmetry, the d'Alembert terms at a random pose equal the pose-free closed form."""
    p, q, qd, pose = samples

    def at_pose(p, q, qd, pose):
        args = (kinetic_energy_full, potential_energy_full, selector)
        return reduced_terms(*args, p, full_coordinates(q, pose), qd)

    got = jax.jit(jax.vmap(at_pose))(p, q, qd, pose)
    for a, b, what in zip(got, CLOSED_TERMS(p, q, qd), ("M", "h", "G"), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10, err_msg=what)
    rates = [jax.vmap(m.pose_rate)(p, q, qd, pose) for m in (CLOSED, AUTO)]
    np.testing.assert_allclose(rates[0], rates[1], rtol=0, atol=1e-13)


def test_energies_and_payload(samples):
    """T_r = ½ q̇ᵀ M_r q̇; a payload lumped into link 2 is exact for the slender-rod model."""
    p, q, qd, pose = samples
    m = jax.vmap(CLOSED.mass_matrix)(p, q)
    np.testing.assert_allclose(
        jax.vmap(CLOSED.kinetic_energy)(p, q, qd),
        0.5 * jnp.einsum("bi,bij,bj->b", qd, m, qd),
        rtol=1e-12,
    )
    # the full-coordinate energies of rod + point mass at the tip (free, unconstrained velocities)
    q_f = jnp.concatenate([pose, q], axis=1)
    qd_f = jnp.concatenate([jax.random.normal(jax.random.key(3), (q.shape[0], 3)), qd], axis=1)
    mass = 0.8

    def split(p, q_f, qd_f):
        _, v = jax.jvp(lambda x: tip_position(p, x), (q_f,), (qd_f,))
        t = kinetic_energy_full(p, q_f, qd_f) + 0.5 * mass * v @ v
        return t, potential_energy_full(p, q_f) + mass * p.g * tip_position(p, q_f)[2]

    def lumped(p, q_f, qd_f):
        pl = with_payload(p, mass)
        return kinetic_energy_full(pl, q_f, qd_f), potential_energy_full(pl, q_f)

    for a, b in zip(jax.vmap(split)(p, q_f, qd_f), jax.vmap(lumped)(p, q_f, qd_f), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12)


# ---------------------------------------------------------------------------- (b), (c)


def constraint_matrix(p, q_f):
    """A(q_f), (3, 7): no lateral slip; right and left wheel contact points roll.

    Written from the contact kinematics, independently of the model's S:
    −ẋ sin φ + ẏ cos φ = 0,  ẋ cos φ + ẏ sin φ ± b φ̇ − r θ̇R/L = 0.
    """
    phi = q_f[2]
    c, s = jnp.cos(phi), jnp.sin(phi)
    z = jnp.zeros_like(c)
    return jnp.stack(
        [
            jnp.stack([-s, c, z, z, z, z, z]),
            jnp.stack([c, s, z + p.b, z - p.r, z, z, z]),
            jnp.stack([c, s, z - p.b, z, z - p.r, z, z]),
        ]
    )


def multiplier_accel(p, q_f, qd_f, tau):
    """q̈_f (7,) and λ (3,) from [[M_f, Aᵀ], [A, 0]] [q̈_f; λ] = [Bτ − C_f q̇_f − G_f; −Ȧ q̇_f]."""
    m_f = full_mass_matrix(kinetic_energy_full, p, q_f)
    c_f = coriolis_matrix(lambda pp, x: full_mass_matrix(kinetic_energy_full, pp, x), p, q_f, qd_f)
    g_f = jax.grad(potential_energy_full, argnums=1)(p, q_f)
    a = constraint_matrix(p, q_f)
    _, adot_qd = jax.jvp(lambda x: constraint_matrix(p, x) @ qd_f, (q_f,), (qd_f,))
    force = jnp.concatenate([jnp.zeros(3), tau]) - c_f @ qd_f - g_f
    kkt = jnp.block([[m_f, a.T], [a, jnp.zeros((3, 3))]])
    sol = jnp.linalg.solve(kkt, jnp.concatenate([force, -adot_qd]))
    return sol[:7], sol[7:]


def torques(t, q, qd):
    """τ(t, q, q̇) (4,) (N m): the base turns (τR ≠ τL, time-varying) while a PD law with
    a constant gravity offset makes the arm reach forward (θ1 → 0.1, θ2 → 0) and back.
    The same law drives both simulations."""
    reach = 0.5 - 0.5 * jnp.cos(2.0 * t)  # 0 -> 1 -> 0 over π s
    target = jnp.stack([0.3 - 0.2 * reach, -0.6 + 0.6 * reach])
    arm = jnp.array([14.0, 2.5]) + 60.0 * (target - q[2:]) - 8.0 * qd[2:]
    base = jnp.stack([0.25 + 0.15 * jnp.sin(2.0 * t), 0.05 + 0.1 * jnp.cos(3.0 * t)])
    return jnp.concatenate([base, arm])


def rk4(f, x, t, dt):
    """One classical RK4 step; the four stages run in a scan so f is traced (compiled) once."""

    def stage(carry, cw):
        k, acc = carry
        c, w = cw[0], cw[1]
        k = f(x + (c * dt) * k, t + c * dt)
        return (k, acc + w * k), None

    coeffs = jnp.array([[0.0, 1.0], [0.5, 2.0], [0.5, 2.0], [1.0, 1.0]])
    (_, acc), _ = jax.lax.scan(stage, (jnp.zeros_like(x), jnp.zeros_like(x)), coeffs)
    return x + (dt / 6.0) * acc


@functools.partial(jax.jit, static_argnames=("model", "n_steps", "forced"))
def simulate_reduced(model, p, q0, qd0, pose0, dt, n_steps, forced=True, active=None):
    """RK4 of the reduced model; returns the states [q, q̇, pose] (n_steps + 1, 11).

    With `active` (traced int), steps from index `active` on are skipped (state held).
    """

    def f(x, t):
        q, qd, pose = x[:4], x[4:8], x[8:]
        tau = torques(t, q, qd) if forced else jnp.zeros(4)
        qdd = model.forward_dynamics(p, q, qd, tau)
        return jnp.concatenate([qd, qdd, model.pose_rate(p, q, qd, pose)])

    def step(x, i):
        new = rk4(f, x, i * dt, dt)
        x = new if active is None else jnp.where(i < active, new, x)
        return x, x

    x0 = jnp.concatenate([q0, qd0, pose0])
    _, xs = jax.lax.scan(step, x0, jnp.arange(n_steps))
    return jnp.concatenate([x0[None], xs])


@functools.partial(jax.jit, static_argnames=("n_steps",))
def simulate_multiplier(p, q_f0, qd_f0, dt, n_steps):
    """RK4 of the constrained full system; returns [q_f, q̇_f] (n_steps + 1, 14)."""

    def f(x, t):
        q_f, qd_f = x[:7], x[7:]
        tau = torques(t, q_f[3:], qd_f[3:])
        return jnp.concatenate([qd_f, multiplier_accel(p, q_f, qd_f, tau)[0]])

    def step(x, i):
        x = rk4(f, x, i * dt, dt)
        return x, x

    x0 = jnp.concatenate([q_f0, qd_f0])
    _, xs = jax.lax.scan(step, x0, jnp.arange(n_steps))
    return jnp.concatenate([x0[None], xs])


DT, N_STEPS = 1e-3, 2000  # 2 s
Q0 = jnp.array([0.0, 0.0, 0.3, -0.6])
QD0 = jnp.array([2.0, 0.5, 0.4, -0.3])
POSE0 = jnp.array([0.5, -0.2, 0.7])


@pytest.fixture(scope="module")
def trajectories():
    red = simulate_reduced(CLOSED, P, Q0, QD0, POSE0, DT, N_STEPS)
    q_f0 = full_coordinates(Q0, POSE0)
    full = simulate_multiplier(P, q_f0, selector(P, q_f0) @ QD0, DT, N_STEPS)
    return np.asarray(red), np.asarray(full)


def test_matches_multiplier_simulation(trajectories):
    red, full = trajectories
    dev_q = np.max(np.abs(red[:, :4] - full[:, 3:7]))
    dev_qd = np.max(np.abs(red[:, 4:8] - full[:, 10:14]))
    dev_pose = np.max(np.abs(red[:, 8:] - full[:, :3]))
    print(f"max deviation: q {dev_q:.2e} rad, qd {dev_qd:.2e} rad/s, pose {dev_pose:.2e}")
    # the scenario is not trivial: the base turns and travels, the arm swings
    assert np.ptp(red[:, 10]) > 0.5 and np.hypot(*(red[-1, 8:10] - red[0, 8:10])) > 0.2
    assert np.ptp(red[:, 3]) > 0.3 and np.ptp(red[:, 2]) > 0.1
    assert dev_q < 1e-8 and dev_qd < 1e-8 and dev_pose < 1e-8


def test_rolling_constraint(trajectories):
    red, full = trajectories
    a_of = jax.vmap(constraint_matrix, in_axes=(None, 0))
    q_f = np.concatenate([red[:, 8:], red[:, :4]], axis=1)
    qd_f = np.einsum("bij,bj->bi", jax.vmap(selector, in_axes=(None, 0))(P, q_f), red[:, 4:8])
    pose_rates = jax.vmap(CLOSED.pose_rate, in_axes=(None, 0, 0, 0))(P, red[:, :4], red[:, 4:8], red[:, 8:])
    phi = red[:, 10]
    lateral = -pose_rates[:, 0] * np.sin(phi) + pose_rates[:, 1] * np.cos(phi)
    assert np.max(np.abs(lateral)) < 1e-14
    assert np.max(np.abs(np.einsum("bij,bj->bi", a_of(P, q_f), qd_f))) < 1e-13
    # multiplier simulation: velocity-level drift, and the one integrable combination
    # φ − (r/2b)(θR − θL) = const (difference of the wheel constraints)
    drift_v = np.max(np.abs(np.einsum("bij,bj->bi", a_of(P, full[:, :7]), full[:, 7:])))
    inv = full[:, 2] - P.r / (2 * P.b) * (full[:, 3] - full[:, 4])
    drift_p = np.max(np.abs(inv - inv[0]))
    print(f"multiplier constraint drift: |A q̇_f| {drift_v:.2e}, heading invariant {drift_p:.2e}")
    assert drift_v < 1e-9 and drift_p < 1e-9


def test_naive_lagrange_simulation_fails(trajectories):
    """Lagrange's equations on the constrained T give a different motion: the check can fail."""
    _, full = trajectories
    wrong = np.asarray(simulate_reduced(NAIVE, P, Q0, QD0, POSE0, DT, N_STEPS))
    dev = np.max(np.abs(wrong[:, :4] - full[:, 3:7]))
    print(f"naive Lagrange vs multiplier: max |Δq| {dev:.2e} rad")
    assert dev > 1e-2


# ---------------------------------------------------------------------------- (d)


@jax.jit
def energy_drift(p, dt, n_steps):
    """max |E − E0| (J) over n_steps (traced, ≤ 400) unforced RK4 steps of size dt, and E0."""
    qd0 = jnp.array([3.0, -1.0, 1.5, -2.0])
    x = simulate_reduced(CLOSED, p, Q0, qd0, POSE0, dt, 400, forced=False, active=n_steps)
    e = jax.vmap(CLOSED.energy, in_axes=(None, 0, 0))(p, x[:, :4], x[:, 4:8])
    return jnp.max(jnp.abs(e - e[0])), e[0]


def test_energy_conservation_order():
    p = dataclasses.replace(P, g=0.0)
    horizon = 2.0
    errs = []
    for dt in (0.02, 0.01, 0.005):
        err, e0 = energy_drift(p, dt, int(round(horizon / dt)))
        errs.append(float(err))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    print(f"E0 = {float(e0):.3f} J; max |E - E0| = {errs}; orders {orders}")
    assert errs[-1] < 1e-6 * float(e0)
    assert np.all((orders > 3.5) & (orders < 4.6))


# ---------------------------------------------------------------------------- (e)


def test_mass_matrix_and_power_balance(samples):
    p, q, qd, _ = samples

    def props(p, q, qd):
        m = CLOSED.mass_matrix(p, q)
        mdot = jax.jvp(lambda x: CLOSED.mass_matrix(p, x), (q,), (qd,))[1]
        c = coriolis_matrix(CLOSED.mass_matrix, p, q, qd)  # Christoffel C of M_r
        n = mdot - 2.0 * c
        h = CLOSED.coriolis_force(p, q, qd)
        return m, jnp.linalg.eigvalsh(m), n, qd @ h - 0.5 * qd @ mdot @ qd, c @ qd - h

    m, eig, n, power, diff = jax.jit(jax.vmap(props))(p, q, qd)
    np.testing.assert_allclose(m, np.swapaxes(m, 1, 2), rtol=0, atol=1e-14)
    assert np.all(eig > 0)
    np.testing.assert_allclose(n, -np.swapaxes(n, 1, 2), rtol=0, atol=1e-12)
    np.testing.assert_allclose(power, 0.0, atol=1e-12)
    # the d'Alembert velocity term is not the Christoffel term of M_r when the base turns
    omega = p.r / (2 * p.b) * (qd[:, 0] - qd[:, 1])
    turning = np.abs(omega) > 0.1
    assert turning.sum() > 10
    assert np.all(np.max(np.abs(diff[turning]), axis=1) > 1e-4)


def test_naive_lagrange_agrees_only_without_turning():
    """Lagrange on the constrained T and d'Alembert agree for straight motion (ω = 0) only."""
    q = jnp.array([0.3, -1.0, 0.4, 0.7])
    straight, turning = jnp.array([1.0, 1.0, 0.8, -0.5]), jnp.array([2.5, -0.5, 0.8, -0.5])

    @jax.jit
    def diff(qd):
        dm = NAIVE.mass_matrix(P, q) - CLOSED.mass_matrix(P, q)
        return NAIVE.coriolis_force(P, q, qd) - CLOSED.coriolis_force(P, q, qd), dm

    (d_straight, dm), (d_turning, _) = diff(straight), diff(turning)
    assert np.max(np.abs(dm)) < 1e-13  # same mass matrix: the difference is in the velocity term
    assert np.max(np.abs(d_straight)) < 1e-12
    assert np.max(np.abs(d_turning)) > 1e-2


# ---------------------------------------------------------------------------- closed loop


def test_closed_loop_rollout_smoke():
    n, n_steps, dt = 4, 500, 1e-3
    system = System(CLOSED, SMC, NDO, n_steps=n_steps, dt=dt, transient_steps=250)
    zeros = jnp.zeros(n)
    plant = Plant(
        params=with_payload(P, 0.3),
        viscous=zeros,
        coulomb=zeros,
        disturbance=paper_disturbance(n),
        tau_max=jnp.full(n, jnp.inf),
        q_noise=zeros,
        qd_noise=zeros,
    )
    ref = SineReference(
        amplitude=jnp.array([4.0, 2.0, 0.3, 0.2]),
        frequency=jnp.array([2.0, 2.0, 1.0, 1.5]),
        phase=zeros,
        offset=jnp.array([0.0, 0.0, 0.5, -0.4]),
    )
    q0 = jnp.array([0.0, 0.0, 0.5, -0.4])
    scenario = Scenario(plant, P, ref, q0, zeros, jnp.zeros(3), jnp.zeros(2, jnp.uint32))
    l0 = 80.0 * jnp.diag(CLOSED.mass_matrix(P, q0))
    gains = {
        g: jnp.full(n, v) for g, v in zip(("c1", "k", "h", "eta", "phi"), (5.0, 5.0, 20.0, 0.5, 0.05), strict=True)
    }
    gains["L0"] = l0
    out = jax.jit(lambda s, g: rollout(system, s, g, record_every=1))(scenario, gains)
    assert int(out.metrics["status"]) == 0
    assert np.all(np.asarray(out.metrics["max_z1_late"]) < 0.1)
    q, qd, pose = (np.asarray(out.trajectory[k]) for k in ("q", "qd", "pose"))
    final = np.asarray(out.final.pose)
    assert np.hypot(final[0], final[1]) > 0.05 and abs(final[2]) > 0.05
    # heading is the integrable part of the constraint: φ = (r/2b)(θR − θL) from rest at 0
    qf = np.asarray(out.final.q)
    assert abs(final[2] - P.r / (2 * P.b) * (qf[0] - qf[1])) < 1e-12
    # x, y: the recorded trajectory integrates the rolling constraint (trapezoid, O(dt²))
    u = P.r / 2 * (qd[:, 0] + qd[:, 1])
    xd, yd = u * np.cos(pose[:, 2]), u * np.sin(pose[:, 2])
    x_trap = np.concatenate([[0.0], np.cumsum(0.5 * dt * (xd[1:] + xd[:-1]))])
    y_trap = np.concatenate([[0.0], np.cumsum(0.5 * dt * (yd[1:] + yd[:-1]))])
    assert np.max(np.abs(x_trap - pose[:, 0])) < 1e-5 and np.max(np.abs(y_trap - pose[:, 1])) < 1e-5
