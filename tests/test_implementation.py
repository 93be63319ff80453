"""The loop as it is built (`mmjax.core.implementation`): each effect against a hand-computed case, the
effects at zero equal to the ideal loop bit for bit, their config keys and their draws."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mmjax import ConfigError, RunSpec, float64_scope, validate
from mmjax.core.implementation import (
    Implementation,
    ImplementationParams,
    ImplementationState,
    actuator_torques,
    delay_line,
    init_state,
    quantize,
    sense,
)
from mmjax.core.rollout import rollout
from mmjax.core.svec import SVec
from mmjax.engine.sampling import draw_samples

N = 3
RES = 2 * math.pi / 4096


def sampled(sim=None, unc=None, horizon=0.4) -> dict:
    """The paper's scenario in sampled mode, Ts = 2 ms, over `horizon` s."""
    base = {"horizon": horizon, "transient": horizon / 2, "mode": "sampled", "control_period": 2}
    return {
        "simulation": {**base, **(sim or {})},
        "uncertainty": unc or {},
        "output": {"record_every": 1, "compare_without_observer": False},
    }


def run(raw, record_every=1):
    """(metrics, trajectory) of the nominal sample of `raw`, as NumPy arrays."""
    with float64_scope():
        spec = RunSpec.from_config(validate(raw))
        r = jax.jit(lambda s, g: rollout(spec.system(), s, g, record_every=record_every))(spec.scenario(), spec.params)
        metrics = {k: np.asarray(v) for k, v in r.metrics.items()}
        return metrics, (None if r.trajectory is None else {k: np.asarray(v) for k, v in r.trajectory.items()})


def params(**changes) -> ImplementationParams:
    return dataclasses.replace(ImplementationParams.ideal(N), **changes)


# ----------------------------------------------------------------------------- the pieces, by hand


def test_delay_line_shifts_by_the_traced_delay():
    for d in range(3):
        buf = (jnp.float64(-1.0),) * 2
        out = []
        for x in range(6):
            y, buf = delay_line(buf, jnp.float64(x), jnp.int32(d))
            out.append(float(y))
        assert out == [-1.0] * d + list(range(6 - d))


def test_quantize_to_multiples_of_the_resolution():
    q = SVec.of(jnp.array([0.3 * RES, 2.6 * RES, -1.4 * RES]))
    out = quantize(q, jnp.array([RES, RES, 0.0])).array()
    np.testing.assert_array_equal(out, [0.0, 3 * RES, -1.4 * RES])  # resolution 0: exact


@pytest.mark.parametrize("velocity", ["difference", "filter"])
def test_a_quantized_constant_position_has_zero_velocity(velocity):
    impl = Implementation(quantized=True, velocity=velocity)
    prm = params(resolution=jnp.full(N, RES), velocity_cutoff=jnp.float64(50.0))
    q0 = SVec.of(RES * jnp.array([16.0, -33.0, 49.0]))  # on the grid: a wiggle below RES/2 stays in its cell
    state = init_state(impl, prm, q0, SVec.of(jnp.zeros(N)), jax.random.key_data(jax.random.key(0)))
    for k in range(20):  # a wiggle below half the resolution: the encoder does not move
        q = q0 + 0.3 * RES * math.sin(k)
        (qm, qdm), state = sense(impl, prm, state, q, SVec.of(jnp.ones(N)), jnp.int32(k), 2e-3, None, 0.0, 0.0)
        np.testing.assert_array_equal(qdm.array(), 0.0)
        np.testing.assert_allclose(qm.array() / RES, np.round(qm.array() / RES), atol=1e-9)


def test_difference_of_a_ramp_is_its_slope_and_the_filter_converges_to_it():
    ts, slope = 2e-3, np.array([0.5, -1.0, 2.0])
    for velocity, ticks in (("difference", 3), ("filter", 400)):
        impl = Implementation(velocity=velocity)
        prm = params(velocity_cutoff=jnp.float64(100.0))
        state = init_state(impl, prm, SVec.of(jnp.zeros(N)), SVec.of(jnp.zeros(N)), None)
        for k in range(ticks):
            q = SVec.of(jnp.asarray(slope * k * ts))
            (_, qdm), state = sense(impl, prm, state, q, SVec.of(jnp.zeros(N)), jnp.int32(k), ts, None, 0.0, 0.0)
        np.testing.assert_allclose(qdm.array(), slope, rtol=1e-9 if velocity == "difference" else 1e-6)
    # the filter's first steps: v_k = v_{k−1} + a (slope − v_{k−1}) from v_1 = a·slope, a = 1 − exp(−ω Ts)
    a = 1 - math.exp(-100.0 * ts)
    impl = Implementation(velocity="filter")
    state = init_state(impl, prm, SVec.of(jnp.zeros(N)), SVec.of(jnp.zeros(N)), None)
    v = np.zeros(N)
    for k in range(4):
        (_, qdm), state = sense(
            impl,
            prm,
            state,
            SVec.of(jnp.asarray(slope * k * ts)),
            SVec.of(jnp.zeros(N)),
            jnp.int32(k),
            ts,
            None,
            0.0,
            0.0,
        )
        v = v + a * ((slope if k else 0.0) - v)
        np.testing.assert_allclose(qdm.array(), v, rtol=1e-12)


def test_bias_is_added_exactly():
    impl = Implementation(bias=True)
    prm = params(q_bias=jnp.array([1e-3, 0.0, -2e-3]), qd_bias=jnp.array([0.0, 0.1, 0.0]))
    q, qd = SVec.of(jnp.array([0.5, 0.6, 0.7])), SVec.of(jnp.array([1.0, 2.0, 3.0]))
    (qm, qdm), _ = sense(impl, prm, init_state(impl, prm, q, qd, None), q, qd, jnp.int32(0), 2e-3, None, 0.0, 0.0)
    np.testing.assert_array_equal(qm.array(), q.array() + prm.q_bias)
    np.testing.assert_array_equal(qdm.array(), qd.array() + prm.qd_bias)


def test_a_delayed_measurement_starts_from_the_first_measured_sample():
    """Delay 2 with bias, quantization and white noise, by hand: ticks 0 and 1 see tick 0's measurement
    (q + b + w_0 quantized, with its own noise draw), never the true initial state; tick k ≥ 2 sees tick k − 2's."""
    impl = Implementation(measurement_delay_slots=3, quantized=True, bias=True, white_noise=True)
    prm = params(
        measurement_delay=jnp.int32(2),
        resolution=jnp.full(N, 1e-3),
        q_bias=jnp.array([4e-3, 0.0, -2e-3]),
        qd_bias=jnp.array([0.1, 0.2, 0.3]),
    )
    key = jax.random.key_data(jax.random.key(7))
    q_noise, qd_noise = jnp.full(N, 3e-3), jnp.full(N, 0.05)
    qs = [np.array([0.5, 0.6, 0.7]) + 0.01 * k for k in range(5)]
    qds = [np.array([1.0, 2.0, 3.0]) * (k + 1) for k in range(5)]

    def measured(k):  # step 1 and 2 of the module docstring, written out
        nq, nqd = np.asarray(jax.random.normal(jax.random.fold_in(jax.random.wrap_key_data(key), k), (2, N)))
        q = qs[k] + np.asarray(prm.q_bias) + 3e-3 * nq
        return 1e-3 * np.round(q / 1e-3), qds[k] + np.asarray(prm.qd_bias) + 0.05 * nqd

    state = init_state(impl, prm, SVec.of(jnp.asarray(qs[0])), SVec.of(jnp.asarray(qds[0])), key)
    for k in range(5):
        (qm, qdm), state = sense(
            impl,
            prm,
            state,
            SVec.of(jnp.asarray(qs[k])),
            SVec.of(jnp.asarray(qds[k])),
            jnp.int32(k),
            2e-3,
            key,
            q_noise,
            qd_noise,
        )
        q_expect, qd_expect = measured(max(k - 2, 0))
        np.testing.assert_allclose(qm.array(), q_expect, rtol=0, atol=1e-15)
        np.testing.assert_allclose(qdm.array(), qd_expect, rtol=1e-15)
        assert np.all(qm.array() != qs[0]) and np.all(qdm.array() != qds[0])  # never the true state


def test_gauss_markov_noise_has_its_std_and_correlation():
    """σ = 2e-3, τ_c = 20 ms sampled at 2 ms: stationary std σ and lag-1 autocorrelation φ = e^(−0.1), over
    4096 independent sequences of 64 ticks (the first tick already stationary)."""
    impl, ts, sigma = Implementation(markov_noise=True), 2e-3, 2e-3
    prm = params(q_markov=jnp.full(N, sigma), markov_time=jnp.float64(0.02))
    zero = SVec.of(jnp.zeros(N))

    def sequence(key):
        state = init_state(impl, prm, zero, zero, key)

        def tick(state, k):
            (qm, _), state = sense(impl, prm, state, zero, zero, k, ts, key, 0.0, 0.0)
            return state, qm.array()

        return jax.lax.scan(tick, state, jnp.arange(64, dtype=jnp.int32))[1]

    keys = jax.vmap(lambda i: jax.random.key_data(jax.random.fold_in(jax.random.key(1), i)))(jnp.arange(4096))
    g = np.asarray(jax.jit(jax.vmap(sequence))(keys))  # (4096, 64, N)
    assert np.std(g[:, 0]) == pytest.approx(sigma, rel=0.05)
    assert np.std(g[:, -1]) == pytest.approx(sigma, rel=0.05)
    phi = np.mean(g[:, 1:] * g[:, :-1]) / np.mean(g[:, :-1] ** 2)
    assert phi == pytest.approx(math.exp(-ts / 0.02), abs=0.01)


def test_actuator_stages_follow_the_exact_lag():
    impl = Implementation(actuator_lag=True)
    prm = params(actuator_bandwidth=jnp.array([100.0, 10.0, jnp.inf]))
    state = ImplementationState(tau_act=SVec.of(jnp.array([1.0, 1.0, 1.0])), tau_out=SVec.of(jnp.full(N, 3.0)))
    stages, end = actuator_torques(impl, prm, state, 1e-3)
    expect = lambda h: 3.0 - 2.0 * np.exp(-np.array([100.0, 10.0, np.inf]) * h)  # noqa: E731
    np.testing.assert_array_equal(stages[0].array(), [1.0, 1.0, 3.0])  # continuous, but inf: no lag at all
    for got, h in zip(stages[1:], (5e-4, 5e-4, 1e-3), strict=True):
        np.testing.assert_allclose(got.array(), expect(h), rtol=1e-15)
    np.testing.assert_allclose(end.array(), expect(1e-3), rtol=1e-15)


# ----------------------------------------------------------------------------- in the closed loop


@pytest.fixture(scope="module")
def ideal_run():
    return run(sampled())


def test_effects_at_zero_are_the_ideal_loop_bit_for_bit(ideal_run):
    """Every effect switched on with a value that does nothing: delay buffers with delay 0, zero resolution
    and bias, infinite bandwidth: the same loop to the last bit (so an effect that is off costs nothing)."""
    m0, tr0 = ideal_run
    with float64_scope():
        spec = RunSpec.from_config(validate(sampled()))
        impl = Implementation(
            input_delay_slots=2, measurement_delay_slots=1, quantized=True, actuator_lag=True, bias=True
        )
        system = dataclasses.replace(spec.system(), implementation=impl)
        r = jax.jit(lambda s, g: rollout(system, s, g, record_every=1))(spec.scenario(), spec.params)
    for k, v in m0.items():
        np.testing.assert_array_equal(np.asarray(r.metrics[k]), v, err_msg=k)
    for k in ("q", "tau", "tau_cmd", "d_hat"):
        np.testing.assert_array_equal(np.asarray(r.trajectory[k]), tr0[k], err_msg=k)


@pytest.mark.parametrize("delay", [1, 3])
def test_an_input_delay_of_k_periods_shifts_tau_by_k_periods(delay):
    """The applied τ is the command of k control periods (2k plant steps) before, and zero before that."""
    _, tr = run(sampled({"input_delay": delay}))
    shift = 2 * delay
    np.testing.assert_array_equal(tr["tau"][:shift], 0.0)
    np.testing.assert_array_equal(tr["tau"][shift:], tr["tau_cmd"][:-shift])


def test_a_measurement_delay_changes_the_loop_and_starts_from_the_initial_state(ideal_run):
    """The law's first command is the same (it sees the initial state either way); at the second tick it
    still sees the initial state, where the ideal loop sees the state after one period."""
    _, tr0 = ideal_run
    _, tr = run(sampled({"measurement_delay": 1}))
    np.testing.assert_array_equal(tr["tau_cmd"][:2], tr0["tau_cmd"][:2])  # tick 0, held over two plant steps
    assert np.all(tr["tau_cmd"][2] != tr0["tau_cmd"][2])


def test_actuator_lag_in_the_loop_is_a_first_order_response_to_the_held_command():
    """Within a control period the applied τ approaches the held command as e^(−ω dt) per plant step."""
    w = 2 * math.pi * 50
    _, tr = run(sampled({"actuator_bandwidth": w}))
    tau, cmd = tr["tau"], tr["tau_cmd"]
    j = np.arange(20, 300, 2)  # a tick's step and the one after it share the held command
    np.testing.assert_allclose(tau[j + 1] - cmd[j], (tau[j] - cmd[j]) * math.exp(-w * 1e-3), rtol=1e-9, atol=1e-9)


def test_saturation_is_counted_in_sampled_mode():
    m, tr = run(sampled({"tau_max": 20.0}))
    assert 0 < float(m["saturation_fraction"]) <= 1
    assert np.max(np.abs(tr["tau"])) <= 20.0 < np.max(np.abs(tr["tau_cmd"]))


def test_white_sensor_noise_reaches_the_loop(ideal_run):
    """A Monte Carlo sample of a config with white sensor noise: the law's τ chatters with the noise."""
    m0, _ = ideal_run
    with float64_scope():
        spec = RunSpec.from_config(validate(sampled(unc={"q_noise": 1e-3})))
        scenarios, _ = draw_samples(spec, jnp.arange(1, dtype=jnp.int32))
        one = jax.tree.map(lambda x: x[0], scenarios)
        m = jax.jit(lambda s, g: rollout(spec.system(), s, g).metrics)(one, spec.params)
    assert np.all(np.asarray(m["chattering"]) > 1.5 * m0["chattering"])  # 2.6×, 2.0×, 1.9×


# ----------------------------------------------------------------------------- config and draws


@pytest.mark.parametrize(
    ("raw", "match"),
    [
        ({"simulation": {"input_delay": 1}}, r"^simulation\.input_delay: .*needs simulation\.mode = 'sampled'"),
        ({"simulation": {"encoder_resolution": 1e-3}}, r"^simulation\.encoder_resolution: .*'sampled'"),
        ({"uncertainty": {"actuator_bandwidth": [100.0, 200.0]}}, r"^uncertainty\.actuator_bandwidth: .*'sampled'"),
        (sampled({"input_delay": -1}), r"^simulation\.input_delay: expected a non-negative integer"),
        (sampled({"velocity": "kalman"}), r"^simulation\.velocity: 'kalman' is not allowed"),
        (sampled(unc={"input_delay": [0, 1.5]}), r"^uncertainty\.input_delay: expected a range \[lo, hi\] of whole"),
        (sampled(unc={"measurement_delay": [2, 1]}), r"^uncertainty\.measurement_delay: expected 0 <= lo <= hi"),
        (sampled(unc={"actuator_bandwidth": [0.0, 10.0]}), r"^uncertainty\.actuator_bandwidth: .*> 0 rad/s"),
        (sampled(unc={"actuator_bandwidth": [[1.0, 2.0]] * 2}), r"^uncertainty\.actuator_bandwidth: .*3 of them"),
        (sampled(unc={"markov_time": 0.1}), r"^uncertainty\.markov_time: .*not set"),
        (sampled(unc={"q_markov": 1e-3, "markov_time": 0.0}), r"^uncertainty\.markov_time: must be a positive"),
    ],
)
def test_bad_keys_are_refused_naming_them(raw, match):
    with pytest.raises(ConfigError, match=match):
        validate(raw)


def test_the_loop_has_exactly_the_configured_effects():
    spec = RunSpec.from_config(
        validate(
            sampled(
                {"input_delay": 1, "encoder_resolution": RES, "velocity": "filter"},
                {"measurement_delay": [0, 2], "q_markov": 1e-4},
            )
        )
    )
    assert spec.system().implementation == Implementation(
        input_delay_slots=1, measurement_delay_slots=2, quantized=True, velocity="filter", markov_noise=True
    )
    assert RunSpec.from_config(validate(sampled())).system().implementation.ideal


def test_drawn_delays_bandwidths_and_biases():
    unc = {
        "input_delay": [1, 3],
        "actuator_bandwidth": [[100.0, 200.0], [300.0, 400.0], [50.0, 60.0]],
        "q_bias": [1e-3, 0.0, 2e-3],
    }
    with float64_scope():
        spec = RunSpec.from_config(validate(sampled({"q_bias": 1e-2}, unc)))
        scenarios, draws = draw_samples(spec, jnp.arange(400, dtype=jnp.int32))
    d = np.asarray(draws["input_delay"])
    assert d.dtype == np.int32 and set(np.unique(d)) == {1, 2, 3}
    np.testing.assert_array_equal(np.asarray(scenarios.plant.implementation.input_delay), d)
    bw = np.asarray(draws["actuator_bandwidth"])
    assert np.all((bw >= [100, 300, 50]) & (bw <= [200, 400, 60]))
    bias = np.asarray(scenarios.plant.implementation.q_bias)
    assert np.all(np.abs(bias - 1e-2) <= [1e-3, 0.0, 2e-3]) and np.ptp(bias[:, 0]) > 1e-3


def test_the_sensor_scale_multiplies_the_sensor_errors_and_is_refused_without_them():
    from mmjax.engine.sampling import UncertaintyScales

    unc = {"q_noise": 1e-4, "q_markov": 2e-4, "q_bias": 1e-3}
    with float64_scope():
        spec = RunSpec.from_config(validate(sampled(unc=unc)))
        idx = jnp.arange(8, dtype=jnp.int32)
        one, _ = draw_samples(spec, idx)
        three, _ = draw_samples(spec, idx, UncertaintyScales(sensor=jnp.float64(3.0)))
    np.testing.assert_allclose(np.asarray(three.plant.q_noise), 3 * np.asarray(one.plant.q_noise), rtol=1e-15)
    imp1, imp3 = one.plant.implementation, three.plant.implementation
    np.testing.assert_allclose(np.asarray(imp3.q_markov), 3 * np.asarray(imp1.q_markov), rtol=1e-15)
    np.testing.assert_allclose(np.asarray(imp3.q_bias), 3 * np.asarray(imp1.q_bias), rtol=1e-12)
    axes = [{"name": "sensor", "values": [0.0, 1.0]}]
    validate({**sampled(unc=unc), "sweep": {"axes": axes}})
    with pytest.raises(ConfigError, match=r"^sweep\.axes\[0\].*scale 'sensor' changes nothing"):
        validate({**sampled(), "sweep": {"axes": axes}})
