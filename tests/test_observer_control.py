"""NDO and SMC: closed-form convergence rates, closed-loop convergence, gradients at s = 0."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from mmjax import RunSpec, validate
from mmjax.core.control import NominalTerms, Reference, nominal_terms, sliding_mode
from mmjax.core.models import CART2LINK
from mmjax.core.observer import NDO
from mmjax.core.rollout import rollout


def test_observer_error_decays_like_exp_minus_L0_Minv_t():
    """Robot held at rest by τ = G − d: the estimate error obeys d̃(t) = exp(−L0 M̂⁻¹ t) d̃(0) exactly."""
    p = CART2LINK.nominal
    q = jnp.array([0.2, 0.4, -0.3])
    qd = jnp.zeros(3)
    d = jnp.array([5.0, -2.0, 1.0])
    L0 = jnp.array([40.0, 6.0, 1.0])
    gains = {**RunSpec.from_config(validate()).params, "L0": L0}
    obs = NDO
    terms = nominal_terms(CART2LINK, p, q, qd)
    tau = terms.gravity - d  # keeps q̈ = 0
    dt, steps = 2e-4, 1000

    def step(xi, _):
        f = lambda x: obs.rate(gains, terms, x, q, qd, tau)  # noqa: E731
        k1 = f(xi)
        k2 = f(xi + dt / 2 * k1)
        k3 = f(xi + dt / 2 * k2)
        k4 = f(xi + dt * k3)
        xi = xi + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return xi, d - obs.estimate(gains, terms, xi, q, qd)

    _, err = jax.lax.scan(step, obs.init(gains, q, qd), None, length=steps)
    A = np.diag(np.asarray(L0)) @ np.linalg.inv(np.asarray(terms.mass))
    t = dt * np.arange(1, steps + 1)
    expected = np.stack([scipy.linalg.expm(-A * ti) @ np.asarray(d) for ti in t])
    np.testing.assert_allclose(err, expected, rtol=1e-8, atol=1e-10)  # RK4 error at this dt
    # the rate itself: each eigen-mode of the error decays at its eigenvalue of L0 M̂⁻¹
    lam, V = np.linalg.eig(A)
    modes = np.linalg.solve(V, np.asarray(err).T)  # (3, steps)
    for i in range(3):
        slope = np.polyfit(t, np.log(np.abs(modes[i].real)), 1)[0]
        np.testing.assert_allclose(-slope, lam[i].real, rtol=1e-5)


def test_closed_loop_converges_with_exact_model(short_run):
    """Exact model, constant d, NDO: s → 0, z1 → 0 and d̂ → d."""
    f, scenario, gains = short_run
    dist = dataclasses.replace(scenario.plant.disturbance, sine_amplitude=jnp.zeros((3, 1)))
    scenario = dataclasses.replace(scenario, plant=dataclasses.replace(scenario.plant, disturbance=dist))
    r = f(scenario, gains)
    tr = r.trajectory
    s = np.abs(np.asarray(tr["s"]))
    z1 = np.abs(np.asarray(tr["q"] - tr["q_d"]))
    assert s[:10].max() > 0.5  # starts off the surface (q̇_d(0) = 1)
    assert s[-20:].max() < 1e-7 and z1[-20:].max() < 1e-8
    np.testing.assert_allclose(tr["d_hat"][-1], 5.0, atol=1e-7)


def test_stability_condition_refused_then_allowed():
    import pytest

    from mmjax import ConfigError

    bad = {"controller": {"c1": 0.1, "k": 0.0, "h": 1.0}}
    with pytest.raises(ConfigError, match=r"stability condition of law 'smc' fails on channel 0 .*h \(c1 \+ k\) > 1/4"):
        validate(bad)
    bad["controller"]["allow_unstable"] = True
    assert validate(bad)["controller"]["allow_unstable"]


def test_switching_functions_and_control_law():
    """τ = M̂ v + Ĉq̇ + Ĝ − d̂ with v from the backstepping law, for each switching function."""
    gains = RunSpec.from_config(validate()).params
    terms = NominalTerms(jnp.diag(jnp.array([2.0, 3.0, 4.0])), jnp.array([0.1, 0.2, 0.3]), jnp.array([1.0, 2.0, 3.0]))
    q, qd = jnp.array([0.01, -0.02, 0.0]), jnp.array([0.0, 0.1, -0.1])
    ref = Reference(jnp.zeros(3), jnp.zeros(3), jnp.ones(3))
    d_hat = jnp.array([0.5, 0.5, 0.5])
    c1, k, h, eta, phi = 5.0, 5.0, 20.0, 0.5, 0.05
    s = k * q + qd + c1 * q
    for name, sw in [
        ("sign", np.sign(s)),
        ("sat", np.clip(s / phi, -1, 1)),
        ("tanh", np.tanh(s / phi)),
    ]:
        tau, s_out, state = sliding_mode(name).control(gains, (), terms, q, qd, ref, d_hat)
        assert state == ()
        v = 1.0 - (k + c1) * qd - h * s - eta * sw
        np.testing.assert_allclose(s_out, s, atol=1e-15)
        np.testing.assert_allclose(
            tau,
            np.diag([2.0, 3.0, 4.0]) @ np.asarray(v) + np.array([1.1, 2.2, 3.3]) - 0.5,
            atol=1e-12,
        )


def test_tanh_rollout_gradients_finite_also_at_s_zero():
    """Start exactly on the surface (s = 0, z1 = 0 with q̇_d(0) = 0): gradients stay finite."""
    cfg = validate(
        {
            "controller": {"switching": "tanh"},
            "reference": {"phase": 1.5707963267948966},  # q_d = cos t: q̇_d(0) = 0
            "initial": {"q": 1.0},
            "simulation": {"horizon": 0.2, "transient": 0.1},
        }
    )
    system = RunSpec.from_config(cfg).system()
    scenario, gains = RunSpec.from_config(cfg).scenario(), RunSpec.from_config(cfg).params

    def loss(g):
        m = rollout(system, scenario, g).metrics
        return jnp.sum(m["rms_z1"] ** 2) + 1e-6 * jnp.sum(m["rms_tau"] ** 2)

    grads = jax.jit(jax.grad(loss))(gains)
    leaves = jax.tree_util.tree_leaves(grads)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in leaves)
    assert float(jnp.abs(grads["h"]).sum()) > 0  # the gradient is not trivially zero
