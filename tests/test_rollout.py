"""The rollout driver: jit/no-jit, float32/float64, timing modes, saturation, divergence."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mmjax import RunSpec, validate
from mmjax.analysis.statistics import unresolved
from mmjax.core.rollout import rollout
from mmjax.domain.catalog import ANGLE_STEP_BOUND
from mmjax.domain.choices import Status


def _setup(**sections):
    cfg = validate({"simulation": {"horizon": 0.05, "transient": 0.02}, **sections})
    return RunSpec.from_config(cfg).system(), RunSpec.from_config(cfg).scenario(), RunSpec.from_config(cfg).params


def test_jit_equals_no_jit():
    # 20 steps (op by op without jit: each step costs what a compile of it does)
    system, scenario, gains = _setup(simulation={"horizon": 0.02, "transient": 0.01})
    jitted = jax.jit(lambda s, g: rollout(system, s, g, record_every=5))(scenario, gains)
    with jax.disable_jit():
        eager = rollout(system, scenario, gains, record_every=5)
    for k in jitted.metrics:
        np.testing.assert_allclose(jitted.metrics[k], eager.metrics[k], rtol=1e-12, atol=1e-14, err_msg=k)
    np.testing.assert_allclose(jitted.trajectory["q"], eager.trajectory["q"], rtol=1e-12, atol=1e-14)


RTOL = 1e-12  # how far apart two programs equal only by mathematics may be (test_friction_is_structure_only_...)


def test_friction_is_structure_only_when_sampled():
    """No friction configured: its terms are left out, which changes nothing (they are zero)."""
    system, scenario, gains = _setup()
    assert not system.friction
    assert RunSpec.from_config(validate({"uncertainty": {"coulomb": [0.0, 0.5]}})).system().friction
    run = lambda sys_: jax.jit(lambda s, g: rollout(sys_, s, g).metrics)(scenario, gains)  # noqa: E731
    without, with_zero = run(system), run(dataclasses.replace(system, friction=True))
    # Two programs equal only by mathematics (the friction terms are zero times something, added): XLA may
    # fuse and order them differently, and does on JAX 0.12.1 (bit for bit on 0.10.2): 1 ulp of
    # chattering[2], and up to 103 ulps (1.3e-14 relative) of rms_obs_error_late, the RMS of d̂ − d, a
    # difference of two near-equal terms that scales up the last bit. So a relative tolerance, deliberately:
    # RTOL, 75x that, where a real change of the loop moves the metrics by far more (1e-3, below); codes exact.
    for k in without:
        a, b = np.asarray(without[k]), np.asarray(with_zero[k])
        if a.dtype.kind != "f":
            np.testing.assert_array_equal(a, b, err_msg=k)
        else:
            np.testing.assert_allclose(a, b, rtol=RTOL, atol=0, err_msg=k)
    rubbing = dataclasses.replace(scenario.plant, viscous=jnp.full(3, 5.0))
    moved = jax.jit(lambda s, g: rollout(dataclasses.replace(system, friction=True), s, g).metrics)(
        dataclasses.replace(scenario, plant=rubbing), gains
    )
    # the observer takes the friction into the lumped disturbance, and τ compensates it
    assert abs(float(moved["rms_tau"][0]) / float(without["rms_tau"][0]) - 1.0) > 1e-3


def test_float32_agrees_with_float64(short_cfg, short_run):
    f64, scenario, gains = short_run
    system32 = dataclasses.replace(RunSpec.from_config(short_cfg).system(), dtype="float32")
    r32 = jax.jit(lambda s, g: rollout(system32, s, g, record_every=10))(scenario, gains)
    r64 = f64(scenario, gains)
    assert r32.trajectory["q"].dtype == jnp.float32
    np.testing.assert_allclose(r32.trajectory["q"], r64.trajectory["q"], atol=2e-5)
    # the late tracking error is ~1e-5..1e-4: float32 resolves it to a few percent
    np.testing.assert_allclose(r32.metrics["rms_z1_late"], r64.metrics["rms_z1_late"], rtol=0.05)


def test_recording_is_decimated_and_consistent(short_run):
    f, scenario, gains = short_run
    r = f(scenario, gains)
    tr = r.trajectory
    assert tr["q"].shape == (200, 3) and tr["t"].shape == (200,)
    np.testing.assert_allclose(tr["t"][1] - tr["t"][0], 0.01)
    np.testing.assert_allclose(tr["q_d"][:, 0], np.sin(tr["t"]), atol=1e-12)
    # the lumped disturbance equals d for the exact model
    np.testing.assert_allclose(tr["d_lumped"], tr["d"], atol=1e-9)


def test_sampled_mode_approaches_continuous_as_period_shrinks():
    errs = []
    base = None
    for mode, period in [("continuous", 1), ("sampled", 4), ("sampled", 1)]:
        system, scenario, gains = _setup(
            simulation={"horizon": 1.0, "transient": 0.5, "mode": mode, "control_period": period}
        )
        r = jax.jit(lambda s, g, system=system: rollout(system, s, g))(scenario, gains)
        if base is None:
            base = r.final.q
        else:
            errs.append(float(jnp.max(jnp.abs(r.final.q - base))))
    assert errs[1] < errs[0] and errs[1] < 1e-4  # Ts = 1 ms is closer than Ts = 4 ms


def test_actuator_saturation_flags_and_clips():
    system, scenario, gains = _setup(simulation={"horizon": 0.2, "transient": 0.1, "tau_max": [50.0, 20.0, 5.0]})
    r = jax.jit(lambda s, g: rollout(system, s, g, record_every=1))(scenario, gains)
    assert int(r.metrics["status"]) == Status.SATURATED
    assert float(r.metrics["saturation_fraction"]) > 0
    assert np.all(np.abs(r.trajectory["tau"]) <= np.array([50.0, 20.0, 5.0]) + 1e-12)
    assert np.any(np.abs(r.trajectory["tau_cmd"]) > np.array([50.0, 20.0, 5.0]))


def test_divergence_is_flagged_frozen_and_batch_goes_on():
    """A huge disturbance on one sample drives it out of bounds; its neighbour is unaffected."""
    system, scenario, gains = _setup(
        simulation={
            "horizon": 0.2,
            "transient": 0.1,
            "tau_max": [600.0, 100.0, 50.0],
            "q_bound": 2.0,
        },
        controller={"switching": "tanh"},
    )
    big = dataclasses.replace(scenario.plant.disturbance, bias=jnp.array([5000.0, 5000.0, 5000.0]))
    pushed = dataclasses.replace(scenario, plant=dataclasses.replace(scenario.plant, disturbance=big))
    batch = jax.tree.map(lambda a, b: jnp.stack([a, b]), scenario, pushed)
    run = jax.jit(jax.vmap(lambda s: rollout(system, s, gains)))
    r = run(batch)
    assert int(r.metrics["status"][1]) == Status.DIVERGED
    assert 0 < float(r.metrics["fail_time"][1]) < 0.2
    assert np.all(np.isfinite(np.asarray(r.final.q[1]))) and float(jnp.max(jnp.abs(r.final.q[1]))) <= 2.0
    # the angle step of a diverged sample is kept (finite, up to its failure step), its other metrics are NaN
    assert np.isnan(float(r.metrics["rms_z1"][1][0])) and 0 < float(r.metrics["max_angle_step"][1]) < 4.0
    # the neighbour as in a batch without the pushed sample (the same compiled program: one compile fewer)
    alone = run(jax.tree.map(lambda a: jnp.stack([a, a]), scenario))
    assert int(r.metrics["status"][0]) in (Status.OK, Status.SATURATED)
    np.testing.assert_allclose(r.metrics["rms_z1"][0], alone.metrics["rms_z1"][0], rtol=1e-12)

    # gradients through a batch containing a diverged sample stay finite
    def loss(g):
        return jnp.sum(jax.vmap(lambda s: rollout(system, s, g))(batch).metrics["rms_z1"])

    grads = jax.jit(jax.grad(loss))(gains)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(grads))


def test_an_angle_spinning_past_the_step_bound_is_marked_and_the_paper_loop_is_not():
    """A disturbance spins θ2 up to ~1 rad per step (1000 rad/s at dt = 1 ms), short of qd_bound: the sample is
    not diverged but its max_angle_step, the largest |Δ angle| of one step, passes ANGLE_STEP_BOUND, in both
    trigonometry modes; the paper's nominal loop moves its angles ~1e-3 rad per step. The metric equals the
    largest step of the recorded trajectory (every step recorded, the final state closing the last one)."""
    system, scenario, gains = _setup(
        simulation={"horizon": 0.3, "transient": 0.1, "tau_max": [600.0, 100.0, 50.0]},
        controller={"switching": "tanh"},
    )
    big = dataclasses.replace(scenario.plant.disturbance, bias=jnp.array([0.0, 0.0, 300.0]))
    pushed = dataclasses.replace(scenario, plant=dataclasses.replace(scenario.plant, disturbance=big))
    batch = jax.tree.map(lambda a, b: jnp.stack([a, b]), scenario, pushed)
    for fast in (True, False):
        sys_ = dataclasses.replace(system, angle_addition=fast)
        r = jax.jit(jax.vmap(lambda s, sys_=sys_: rollout(sys_, s, gains, record_every=1)))(batch)
        step = np.asarray(r.metrics["max_angle_step"])
        assert [int(x) for x in r.metrics["status"]] == [Status.OK, Status.SATURATED]
        assert unresolved(step).tolist() == [False, True]
        assert step[0] < 0.02 * ANGLE_STEP_BOUND and 5 * ANGLE_STEP_BOUND < step[1] < system.qd_bound * system.dt
        q = np.concatenate([np.asarray(r.trajectory["q"]), np.asarray(r.final.q)[:, None]], axis=1)
        moved = np.abs(np.diff(q[:, :, list(system.model.angles)], axis=1)).max(axis=(1, 2))
        np.testing.assert_array_equal(step, moved)


def test_record_every_must_divide_steps():
    system, scenario, gains = _setup()
    with pytest.raises(ValueError, match="record_every"):
        rollout(system, scenario, gains, record_every=7)
