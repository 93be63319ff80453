"""The third-order extended-state observer (`eso`, position only) against code written here from the equations:
the paper's scenario with SMC + ESO integrated by a NumPy RK4 of plant, law and observer (cart2link's M, Ċ
and G by hand), and the observer alone estimating a constant disturbance. The velocity-fed observer keeps
its equations under `eso_velocity`."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from mmjax import RunSpec, validate
from mmjax.core import baselines
from mmjax.core.control import NominalTerms
from mmjax.core.law import OBSERVERS
from mmjax.core.rollout import rollout

# cart2link nominal (SPEC, model A)
M0, M1, M2, L1, LC1, LC2 = 10.0, 2.0, 1.5, 0.5, 0.25, 0.2
J1, J2, GRAV = M1 * 0.5**2 / 12, M2 * 0.4**2 / 12, 9.81
C1, K, H, ETA, PHI = 5.0, 5.0, 20.0, 0.5, 0.05  # the SMC's defaults (sat switching)
W = baselines.ESO_BANDWIDTH
DT, HORIZON = 1e-3, 0.5


def mass(q):
    _, t1, t2 = q
    a = -(M1 * LC1 + M2 * L1) * np.sin(t1) - M2 * LC2 * np.sin(t1 + t2)
    b = -M2 * LC2 * np.sin(t1 + t2)
    m22 = M1 * LC1**2 + J1 + M2 * (L1**2 + LC2**2 + 2 * L1 * LC2 * np.cos(t2)) + J2
    m23 = M2 * (LC2**2 + L1 * LC2 * np.cos(t2)) + J2
    return np.array([[M0 + M1 + M2, a, b], [a, m22, m23], [b, m23, M2 * LC2**2 + J2]])


def mass_derivatives(q):
    """∂M/∂x (zero), ∂M/∂θ1, ∂M/∂θ2."""
    _, t1, t2 = q
    d1 = np.zeros((3, 3))
    d1[0, 1] = d1[1, 0] = -(M1 * LC1 + M2 * L1) * np.cos(t1) - M2 * LC2 * np.cos(t1 + t2)
    d1[0, 2] = d1[2, 0] = -M2 * LC2 * np.cos(t1 + t2)
    d2 = np.zeros((3, 3))
    d2[0, 1] = d2[1, 0] = d2[0, 2] = d2[2, 0] = -M2 * LC2 * np.cos(t1 + t2)
    d2[1, 1] = -2 * M2 * L1 * LC2 * np.sin(t2)
    d2[1, 2] = d2[2, 1] = -M2 * L1 * LC2 * np.sin(t2)
    return np.zeros((3, 3)), d1, d2


def coriolis(q, qd):
    """C(q, q̇) q̇ = Ṁ q̇ − ½ ∂(q̇ᵀ M q̇)/∂q."""
    dm = mass_derivatives(q)
    mdot = sum(d * v for d, v in zip(dm, qd, strict=True))
    return mdot @ qd - 0.5 * np.array([qd @ d @ qd for d in dm])


def gravity(q):
    _, t1, t2 = q
    g2 = M2 * LC2 * np.cos(t1 + t2)
    return GRAV * np.array([0.0, (M1 * LC1 + M2 * L1) * np.cos(t1) + g2, g2])


def eso_rate(z, q, tau, mhat, cqd, g):
    e = q - z[0]
    u0 = np.linalg.solve(mhat, tau - cqd - g)
    return np.stack([z[1] + 3 * W * e, z[2] + u0 + 3 * W**2 * e, W**3 * e])


def closed_loop(t, x):
    """x = (q, q̇, ẑ1, ẑ2, ẑ3), (5, 3): its rate and (τ, d̂)."""
    q, qd, z = x[0], x[1], x[2:]
    m, cqd, g = mass(q), coriolis(q, qd), gravity(q)
    d_hat = m @ z[2]
    z1, z1d = q - np.sin(t), qd - np.cos(t)
    s = K * z1 + z1d + C1 * z1
    v = -np.sin(t) - (K + C1) * z1d - H * s - ETA * np.clip(s / PHI, -1, 1)
    tau = m @ v + cqd + g - d_hat
    d = 5.0 + 0.15 * np.sin(t)
    qdd = np.linalg.solve(m, tau + d - cqd - g)
    return np.concatenate([[qd, qdd], eso_rate(z, q, tau, m, cqd, g)]), d_hat


def reference_run():
    """RK4 at dt = 1 ms from rest: q (steps + 1, 3) and d̂ (steps, 3) at the steps' starts."""
    x = np.zeros((5, 3))
    qs, dh = [x[0].copy()], []
    for i in range(round(HORIZON / DT)):
        t = i * DT
        k1, d_hat = closed_loop(t, x)
        k2, _ = closed_loop(t + DT / 2, x + DT / 2 * k1)
        k3, _ = closed_loop(t + DT / 2, x + DT / 2 * k2)
        k4, _ = closed_loop(t + DT, x + DT * k3)
        x = x + DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        qs.append(x[0].copy())
        dh.append(d_hat)
    return np.array(qs), np.array(dh), x


@pytest.fixture(scope="module")
def mmjax_run():
    raw = {"observer": {"kind": "eso"}, "simulation": {"horizon": HORIZON, "transient": 0.2}}
    spec = RunSpec.from_config(validate(raw))
    return rollout(spec.system(), spec.scenario(), spec.params, record_every=1)


def test_registered_under_both_names():
    assert OBSERVERS["eso"] is baselines.ESO and OBSERVERS["eso_velocity"] is baselines.ESO_VELOCITY
    assert baselines.ESO.error_rate({"omega_o": np.array(80.0)}, np.eye(3)) == 80.0


def test_closed_loop_against_a_numpy_rk4(mmjax_run):
    """SMC + ESO on the paper's scenario over 0.5 s: mmjax's rollout is the hand-written RK4 to 1e-10."""
    q_ref, d_hat_ref, final = reference_run()
    q = np.asarray(mmjax_run.trajectory["q"])
    np.testing.assert_allclose(q, q_ref[:-1], rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(mmjax_run.final.q), final[0], rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(mmjax_run.trajectory["d_hat"]), d_hat_ref, rtol=1e-10, atol=1e-8)
    xi = np.stack([np.asarray(c) for c in mmjax_run.final.xi])
    np.testing.assert_allclose(xi, final[2:], rtol=1e-10, atol=1e-10)
    # by then d̂ follows the lumped disturbance (exact model: d) within the lag of a moving M̂⁻¹ d (6 % here)
    np.testing.assert_allclose(d_hat_ref[-1], 5.0 + 0.15 * np.sin(HORIZON - DT), rtol=0.1)


def test_observer_alone_estimates_a_constant_disturbance():
    """Unit masses under τ = 0 and constant d (q̈ = d, q = d t²/2): the estimation error follows the linear
    error dynamics (closed form by the matrix exponential) and d̂ has reached d at t = 0.5 s."""
    n, d, w = 2, np.array([2.0, -3.0]), 40.0
    p = {"omega_o": jnp.asarray(w)}
    terms = NominalTerms(jnp.eye(n), jnp.zeros(n), jnp.zeros(n))

    def step(z, t):
        def f(z, t):
            return jnp.stack(baselines.ESO.rate(p, terms, tuple(z), 0.5 * d * t**2, d * t, jnp.zeros(n)))

        k1 = f(z, t)
        k2 = f(z + DT / 2 * k1, t + DT / 2)
        k3 = f(z + DT / 2 * k2, t + DT / 2)
        k4 = f(z + DT * k3, t + DT)
        z = z + DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return z, z

    z0 = jnp.stack(baselines.ESO.init(p, jnp.zeros(n), jnp.zeros(n)))
    z, path = jax.lax.scan(step, z0, jnp.arange(500) * DT)
    np.testing.assert_allclose(np.asarray(baselines.ESO.estimate(p, terms, tuple(z), None, None)), d, atol=1e-5)
    # the error e = ẑ − (q, q̇, d) obeys ė = A e from e(0) = (0, 0, −d), A with the triple eigenvalue −ω;
    # at t = 0.2 s (ωt = 8, |e3| ≈ 0.03 |d|) the RK4 at ω dt = 0.04 is that closed form to ~1e-7
    a = np.array([[-3 * w, 1.0, 0.0], [-3 * w**2, 0.0, 1.0], [-(w**3), 0.0, 0.0]])
    np.testing.assert_allclose(np.linalg.eigvals(a), -w, rtol=1e-4)
    t = 0.2
    e = scipy.linalg.expm(a * t) @ np.stack([np.zeros(n), np.zeros(n), -d])
    truth = np.stack([0.5 * d * t**2, d * t, d])
    np.testing.assert_allclose(np.asarray(path[199]) - truth, e, rtol=1e-4, atol=1e-9)
