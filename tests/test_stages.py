"""The step's stages (`mmjax.core.stages`) one by one, each against an independent computation in NumPy:
integrate of the plant under a held τ against a hand RK4, control of the SMC against the paper's formula,
observe against the NDO's equations, saturation at the limits, record's metrics and failure marking on hand
values, sensing, and the sampled loop's hold between ticks."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mmjax.core import stages
from mmjax.core.disturbance import rotations
from mmjax.core.implementation import Implementation, ImplementationState
from mmjax.core.loop import State
from mmjax.core.rollout import cast, channelwise
from mmjax.core.svec import SVec
from mmjax.domain.choices import Status, TimingMode

Q = np.array([0.3, -0.7, 1.1])
QD = np.array([0.5, 1.3, -0.8])
XI = np.array([0.2, -0.4, 0.9])
T = 0.137


@pytest.fixture(scope="module")
def loop(short_spec):
    """(continuous system without friction, scenario, channelwise params, state at Q, QD, XI)."""
    system = dataclasses.replace(short_spec.system(), friction=False)
    scenario = cast(short_spec.scenario(), jnp.float64)
    params = channelwise(cast(short_spec.params, jnp.float64))
    x = State(SVec.of(jnp.asarray(Q)), SVec.of(jnp.asarray(QD)), SVec.of(scenario.pose0), SVec.of(jnp.asarray(XI)))
    return system, scenario, params, x


def sampled(system, **impl):
    return dataclasses.replace(system, mode=TimingMode.SAMPLED, control_every=2, implementation=Implementation(**impl))


def terms_np(system, scenario, q, qd):
    return [np.asarray(a) for a in system.model.terms(scenario.nominal, jnp.asarray(q), jnp.asarray(qd))]


def test_integrate_under_a_held_tau_is_a_hand_rk4_of_the_forward_dynamics(loop):
    system, scenario, params, x = loop
    system = sampled(system)
    tau = np.array([4.0, -2.5, 1.5])
    rot = rotations(scenario.plant.disturbance, system.dt)
    held = (SVec.of(jnp.asarray(tau)),) * 4
    new, (qdd, d) = jax.jit(lambda x, t: stages.integrate(system, scenario, params, rot, x, t, held))(x, T)

    dist = jax.tree_util.tree_map(np.asarray, scenario.plant.disturbance)
    assert dist.step_time.shape[1] == 0

    def force(t):  # τ + bias + Σ a sin(ω t + φ)
        return tau + dist.bias + np.sum(dist.sine_amplitude * np.sin(dist.sine_frequency * t + dist.sine_phase), 1)

    fd = jax.jit(lambda q, qd, f: system.model.forward_dynamics(scenario.plant.params, q, qd, f))

    def f(q, qd, t):
        return qd, np.asarray(fd(q, qd, force(t)))

    h = system.dt
    k1 = f(Q, QD, T)
    k2 = f(Q + h / 2 * k1[0], QD + h / 2 * k1[1], T + h / 2)
    k3 = f(Q + h / 2 * k2[0], QD + h / 2 * k2[1], T + h / 2)
    k4 = f(Q + h * k3[0], QD + h * k3[1], T + h)
    step = [h / 6 * (a + 2 * b + 2 * c + e) for a, b, c, e in zip(k1, k2, k3, k4, strict=True)]
    np.testing.assert_allclose(new.q.array(), Q + step[0], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(new.qd.array(), QD + step[1], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(qdd.array(), k1[1], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(d.array(), force(T) - tau, rtol=1e-14, atol=1e-15)
    np.testing.assert_array_equal(new.xi.array(), XI)  # the law's states frozen between ticks


def test_control_of_the_smc_is_the_papers_law_and_observe_the_ndo(loop):
    system, scenario, params, x = loop
    tau_applied = SVec.of(jnp.array([3.0, -1.0, 0.5]))

    @jax.jit
    def law(x, t):
        y, _ = stages.sense(system, scenario, x, (), None)
        ref = stages.reference(system, scenario, t)
        ob = stages.observe(system, scenario, params, y, x.xi)
        cmd = stages.control(system, params, y, x.xc, ob, ref)
        return ref, ob.d_hat, cmd, stages.observer_rate(system, params, ob, x.xi, y, tau_applied)

    ref, d_hat, cmd, xi_rate = law(x, T)
    assert system.controller.name == "smc" and dict(system.controller.option_values)["switching"] == "sat"
    p = {k: np.asarray(v.array() if isinstance(v, SVec) else v) for k, v in params.items()}
    M, cqd, G = terms_np(system, scenario, Q, QD)
    qd_d, qdd_d = np.asarray(ref.qd), np.asarray(ref.qdd)
    # NDO: d̂ = ξ + L0 q̇, ξ̇ = −L0 M̂⁻¹ (ξ + L0 q̇ + τ − Ĉq̇ − Ĝ)
    expect_d_hat = XI + p["L0"] * QD
    np.testing.assert_allclose(d_hat.array(), expect_d_hat, rtol=1e-14)
    inner = XI + p["L0"] * QD + np.asarray(tau_applied.array()) - cqd - G
    np.testing.assert_allclose(xi_rate.array(), -p["L0"] * np.linalg.solve(M, inner), rtol=1e-12)
    # the paper's law: s = k z1 + ż1 + c1 z1, τ = M̂ [q̈_d − (k + c1) ż1 − h s − η sat(s/φ)] + Ĉq̇ + Ĝ − d̂
    z1, z1d = Q - np.asarray(ref.q), QD - qd_d
    s = p["k"] * z1 + z1d + p["c1"] * z1
    v = qdd_d - (p["k"] + p["c1"]) * z1d - p["h"] * s - p["eta"] * np.clip(s / p["phi"], -1, 1)
    np.testing.assert_allclose(cmd.s.array(), s, rtol=1e-14)
    np.testing.assert_allclose(cmd.tau.array(), M @ v + cqd + G - expect_d_hat, rtol=1e-12)
    assert cmd.xc_rate == ()


def test_saturate_clips_at_the_limits_and_actuate_holds_without_lag(loop):
    system, scenario, _, _ = loop
    plant = dataclasses.replace(scenario.plant, tau_max=jnp.array([1.0, 2.0, jnp.inf]))
    u = SVec.of(jnp.array([5.0, -5.0, 1e9]))
    np.testing.assert_array_equal(stages.saturate(plant, u).array(), [1.0, -2.0, 1e9])
    inside = SVec.of(jnp.array([0.5, -1.5, 3.0]))
    np.testing.assert_array_equal(stages.saturate(plant, inside).array(), inside.array())
    ist = ImplementationState(tau_out=u)
    act = stages.actuate(sampled(system), plant, ist, stages.saturate(plant, u), system.dt)
    assert len(act.tau) == 4 and all(t is act.tau[0] for t in act.tau)
    np.testing.assert_array_equal(act.before.array(), u.array())  # before saturation: the command itself


def test_sense_is_the_state_in_continuous_mode_and_the_sensors_in_sampled_mode(loop):
    system, scenario, _, x = loop
    y, _ = stages.sense(system, scenario, x, (), None)
    assert y.q is x.q and y.qd is x.qd
    biased = sampled(system, bias=True)
    prm = dataclasses.replace(
        scenario.plant.implementation, q_bias=jnp.array([1e-3, 0.0, -2e-3]), qd_bias=jnp.array([0.0, 0.1, 0.0])
    )
    sc = dataclasses.replace(scenario, plant=dataclasses.replace(scenario.plant, implementation=prm))
    y, _ = stages.sense(biased, sc, x, ImplementationState(), jnp.int32(4))
    np.testing.assert_array_equal(y.q.array(), Q + [1e-3, 0.0, -2e-3])
    np.testing.assert_array_equal(y.qd.array(), QD + [0.0, 0.1, 0.0])


def hand_signals(z1, tau, d_lumped, d_hat):
    zero = SVec.of(jnp.zeros(3))
    return dict(q=SVec.of(jnp.asarray(z1)), q_d=zero, tau=SVec.of(jnp.asarray(tau)), d_lumped=d_lumped, d_hat=d_hat)


def test_record_folds_hand_signals_into_the_metrics_and_marks_failures(loop):
    system, scenario, params, x = loop
    carry = stages.init_carry(system, scenario, params, None)._replace(state=x)
    z1, tau = np.array([0.1, -0.2, 0.3]), np.array([2.0, -7.0, 1.0])
    d_lumped, d_hat = SVec.of(jnp.array([1.0, 2.0, 3.0])), SVec.of(jnp.array([0.5, 2.5, 3.0]))
    sig = hand_signals(z1, tau, d_lumped, d_hat)
    saturated = SVec.of(jnp.array([False, True, False]))
    moved = x._replace(q=SVec.of(jnp.asarray(Q + [0.5, 0.01, -0.02])))
    record = jax.jit(lambda c, a, s, i: stages.record(system, None, c, a, s, saturated, i))

    out = record(carry, carry._replace(state=moved), sig, jnp.int32(3))
    acc = out.acc
    np.testing.assert_allclose(acc.sse.array(), z1**2, rtol=1e-15)
    np.testing.assert_array_equal(acc.sse_late.array(), 0.0)  # step 3 is inside the transient
    np.testing.assert_array_equal(acc.tau_sq.array(), tau**2)
    np.testing.assert_array_equal(acc.tau_peak.array(), np.abs(tau))
    np.testing.assert_array_equal(acc.chatter.array(), np.abs(tau))  # from the zero τ before
    np.testing.assert_array_equal(acc.obs_sq.array(), [0.25, 0.25, 0.0])
    np.testing.assert_array_equal(acc.last_bad.array(), [3, 3, 3])  # |z1| ≥ settle_tol
    assert int(acc.sat_steps) == 1 and int(acc.status) == Status.OK and bool(out.alive)
    assert float(acc.max_angle_step) == pytest.approx(0.02, rel=1e-12)  # the angles are θ1, θ2, not x
    np.testing.assert_array_equal(out.state.q.array(), moved.q.array())

    far = x._replace(qd=SVec.of(jnp.array([0.0, 2 * system.qd_bound, 0.0])))
    out = record(carry, carry._replace(state=far), sig, jnp.int32(5))
    assert int(out.acc.status) == Status.DIVERGED and int(out.acc.fail_step) == 5 and not bool(out.alive)
    np.testing.assert_array_equal(out.state.qd.array(), QD)  # frozen at its last good state
    assert float(out.acc.max_angle_step) == 0.0  # the failing step is not taken
    nan = x._replace(q=SVec.of(jnp.array([jnp.nan, 0.0, 0.0])))
    out = record(out, out._replace(state=nan), sig, jnp.int32(6))
    assert int(out.acc.status) == Status.DIVERGED and int(out.acc.fail_step) == 5  # the first failure stays
    out = record(carry, carry._replace(state=nan), sig, jnp.int32(6))
    assert int(out.acc.status) == Status.NON_FINITE and int(out.acc.fail_step) == 6


def test_the_sampled_law_ticks_every_control_period_and_holds_in_between(loop):
    system, scenario, params, x = loop
    system = sampled(system)
    carry = stages.init_carry(system, scenario, params, None)._replace(state=x)
    law = functools.partial(stages.tick, system, scenario, params)
    zoh = jax.jit(lambda c, i: stages.zero_order_hold(system, law, c, i, i * system.dt))

    x1, tau, d_hat, ist = zoh(carry, jnp.int32(0))  # a tick: the law at the exact state (ideal sensors)
    y, _ = stages.sense(dataclasses.replace(system, mode=TimingMode.CONTINUOUS), scenario, x, (), None)
    ref = stages.reference(system, scenario, 0.0)
    ob = stages.observe(system, scenario, params, y, x.xi)
    cmd = stages.control(system, params, y, x.xc, ob, ref)
    expect = stages.saturate(scenario.plant, cmd.tau)
    np.testing.assert_allclose(tau.array(), expect.array(), rtol=1e-13)
    np.testing.assert_allclose(d_hat.array(), ob.d_hat.array(), rtol=1e-14)
    ts = 2 * system.dt  # ξ by forward Euler over Ts, seeing the law's saturated τ
    rate = stages.observer_rate(system, params, ob, x.xi, y, expect)
    np.testing.assert_allclose(x1.xi.array(), XI + ts * np.asarray(rate.array()), rtol=1e-13)
    np.testing.assert_array_equal(x1.q.array(), Q)

    held = carry._replace(state=x1, tau_hold=tau, d_hat_hold=d_hat, impl=ist)
    for i in (1, 3):  # between ticks: everything as carried, bit for bit
        got = zoh(held, jnp.int32(i))
        want = (held.state, held.tau_hold, held.d_hat_hold, held.impl)
        for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want), strict=True):
            np.testing.assert_array_equal(a, b)
    _, tau2, _, _ = zoh(held, jnp.int32(2))  # the next tick: the law again, at the advanced ξ
    assert not np.array_equal(tau2.array(), tau.array())
