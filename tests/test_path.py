"""The mobile manipulator on a base path: path references (line, circle, figure-eight)
against finite differences and the rolling constraint, closed-loop figure-eight
tracking through `simulate`, a tiny Monte Carlo on diffdrive2link, config rules."""

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mmjax
from mmjax import ConfigError, RunSpec, validate
from mmjax.core.models import DIFFDRIVE2LINK
from mmjax.core.path import FIGURE8_PERIMETER, clock, path_reference, start_pose
from mmjax.domain.catalog import POSE_METRICS
from mmjax.domain.choices import PathKind, values

PATHS = values(PathKind)

P = DIFFDRIVE2LINK.nominal
ARM = {
    "amplitude": [0.0, 0.0, 0.8, -0.5],
    "frequency": [0.0, 0.0, 1.3, 0.7],
    "phase": [0.0, 0.0, 0.4, 0.0],
    "offset": [0.0, 0.0, 0.2, -0.3],
}


def path_cfg(path, **reference):
    return validate(
        {
            "model": {"name": "diffdrive2link"},
            "reference": {"kind": "path", "path": path, "heading": 0.3, **ARM, **reference},
        }
    )


_EVALUATE = jax.jit(jax.vmap(path_reference, in_axes=(None, 0)))


def evaluate(rp, ts):
    """`Reference` at the times ts, each leaf (len(ts), ...); padded to 64k points (fewer compiles)."""
    ts = np.asarray(ts, np.float64)
    padded = np.resize(ts, -(-len(ts) // 64) * 64)
    return jax.tree.map(lambda a: np.asarray(a)[: len(ts)], _EVALUATE(rp, jnp.asarray(padded)))


@pytest.mark.parametrize("path", PATHS)
def test_derivatives_match_finite_differences(path):
    rp = RunSpec.from_config(path_cfg(path)).reference_params()
    ts = np.array([0.21, 0.63, 0.97, 1.4, 2.9, 5.3, 8.75])  # inside the start ramp and after it
    h = 1e-4
    both = evaluate(rp, np.concatenate([ts, ts + h, ts - h]))
    ref, plus, minus = (jax.tree.map(lambda a, j=j: a[j * len(ts) : (j + 1) * len(ts)], both) for j in range(3))
    scale = lambda a: 1e-7 * (1.0 + np.max(np.abs(a)))  # noqa: E731  (central differences, O(h²))
    fd_qd = (plus.q - minus.q) / (2 * h)
    fd_qdd = (plus.qd - minus.qd) / (2 * h)
    np.testing.assert_allclose(ref.qd, fd_qd, rtol=0, atol=scale(ref.qd))
    np.testing.assert_allclose(ref.qdd, fd_qdd, rtol=0, atol=scale(ref.qdd))
    np.testing.assert_allclose(ref.qdd, (plus.q - 2 * ref.q + minus.q) / h**2, rtol=0, atol=1e-4)
    # the arm channels are the configured sines on the clock τ(t)
    tau = np.asarray(clock(rp.ramp, jnp.asarray(ts)))
    arm = np.array(ARM["offset"])[2:] + np.array(ARM["amplitude"])[2:] * np.sin(
        np.array(ARM["frequency"])[2:] * tau[:, None] + np.array(ARM["phase"])[2:]
    )
    np.testing.assert_allclose(ref.q[:, 2:], arm, rtol=0, atol=1e-14)
    # start from rest: q̇_d(0) = q̈_d(0) = 0 on every channel
    at0 = evaluate(rp, [0.0])
    assert np.max(np.abs(at0.qd)) < 1e-14 and np.max(np.abs(at0.qdd)) < 1e-14


@pytest.mark.parametrize("path", PATHS)
def test_wheel_references_reproduce_the_path(path):
    """Integrate the rolling constraint driven by the desired wheel motion: it gives the desired pose."""
    rp = RunSpec.from_config(path_cfg(path)).reference_params()
    dt, n = 2e-3, 5000  # 10 s, more than one figure-eight loop

    def rate(pose, t):
        ref = path_reference(rp, t)
        return DIFFDRIVE2LINK.pose_rate(P, ref.q, ref.qd, pose)

    def step(pose, i):
        t = i * dt
        k1 = rate(pose, t)
        k2 = rate(pose + dt / 2 * k1, t + dt / 2)
        k3 = rate(pose + dt / 2 * k2, t + dt / 2)
        k4 = rate(pose + dt * k3, t + dt)
        new = pose + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return new, new

    pose0 = start_pose(rp)
    _, poses = jax.jit(lambda p0: jax.lax.scan(step, p0, jnp.arange(n, dtype=jnp.float64)))(pose0)
    desired = evaluate(rp, dt * np.arange(1, n + 1)).pose
    np.testing.assert_allclose(poses, desired, rtol=0, atol=1e-9)
    # the heading is the integrable part: φ_d = φ_d(0) + (r/2b)(θR,d − θL,d) exactly
    ref = evaluate(rp, dt * np.arange(0, n, 50))
    phi = pose0[2] + P.r / (2 * P.b) * (ref.q[:, 0] - ref.q[:, 1])
    np.testing.assert_allclose(phi, ref.pose[:, 2], rtol=0, atol=1e-12)


def test_path_geometry():
    """Start pose, closed loops, the figure-eight's perimeter and heading swing."""
    size, speed, ramp = 0.75, 0.5, 1.0
    rp8 = RunSpec.from_config(path_cfg("figure8", heading=0.0)).reference_params()
    np.testing.assert_allclose(start_pose(rp8), [0.0, 0.0, np.pi / 4], atol=1e-15)
    # one loop of the figure-eight in τ: u = 2π at τ = perimeter / v̄, t = τ + ramp/2
    t_loop = FIGURE8_PERIMETER * size / speed + ramp / 2
    end = evaluate(rp8, [t_loop])
    np.testing.assert_allclose(end.pose[0], [0.0, 0.0, np.pi / 4], atol=1e-12)  # back, same heading
    np.testing.assert_allclose(P.r / 2 * (end.q[0, 0] + end.q[0, 1]), 6.0972234701049 * size, atol=1e-10)
    np.testing.assert_allclose(end.q[0, 0], end.q[0, 1], atol=1e-10)  # no net turn
    swing = evaluate(rp8, np.linspace(0.0, t_loop, 1024)).pose[:, 2]
    assert np.isclose(swing.min(), -5 * np.pi / 4, atol=1e-3) and np.isclose(swing.max(), np.pi / 4)
    # circle: a full turn of heading and radius `size` about (0, size) (path frame)
    rpc = RunSpec.from_config(path_cfg("circle", heading=0.0)).reference_params()
    t_turn = 2 * np.pi * size / speed + ramp / 2
    ref = evaluate(rpc, np.linspace(ramp, t_turn, 50))
    np.testing.assert_allclose(np.hypot(ref.pose[:, 0], ref.pose[:, 1] - size), size, atol=1e-12)
    np.testing.assert_allclose(evaluate(rpc, [t_turn]).pose[0], [0.0, 0.0, 2 * np.pi], atol=1e-12)
    # line along the heading at the configured speed after the ramp
    rpl = RunSpec.from_config(path_cfg("line", heading=0.3)).reference_params()
    ref = evaluate(rpl, [3.0])
    np.testing.assert_allclose(ref.pose[0], [2.5 * 0.5 * np.cos(0.3), 2.5 * 0.5 * np.sin(0.3), 0.3], atol=1e-14)
    np.testing.assert_allclose(ref.qd[0, :2], [speed / P.r] * 2, atol=1e-12)


# ---------------------------------------------------------------------------- closed loop


@pytest.fixture(scope="module")
def figure8_run(tmp_path_factory):
    """`simulate` on the default figure-eight (diffdrive2link's default reference), 3 s.

    Every step recorded: exact trajectory checks, and it compiles faster than a decimated recording.
    """
    out = tmp_path_factory.mktemp("figure8")
    cfg = {
        "model": {"name": "diffdrive2link"},
        "simulation": {"horizon": 3.0, "transient": 1.5},
        "output": {"record_every": 1, "compare_without_observer": False},
    }
    return mmjax.simulate(cfg, out=out), out


def test_figure8_tracks_q_and_base_error_is_small(figure8_run):
    res, _ = figure8_run
    assert res.config.reference.kind == "path" and res.config.reference.path == "figure8"
    m = res.metrics["ndo"]
    assert int(m["status"]) == 0
    assert np.all(m["max_z1_late"] < 2e-4), m["max_z1_late"]  # rad, wheels and arm
    assert float(m["rms_base_error_late"]) < 2e-5, m["rms_base_error_late"]  # m
    assert float(m["max_base_error_late"]) < 5e-5, m["max_base_error_late"]
    # the metric is the error of the reconstructed pose: recompute it from the trajectory
    tr = res.trajectories["ndo"]
    late = tr["t"] >= 1.5
    e = np.hypot(*(tr["pose"][late, :2] - tr["pose_d"][late, :2]).T)
    assert np.isclose(np.sqrt(np.mean(e**2)), float(m["rms_base_error_late"]), rtol=1e-9)
    assert np.max(e) <= float(m["max_base_error_late"]) * (1 + 1e-12)
    # the base really moved along the figure-eight (through the crossing, up the right lobe)
    assert np.hypot(*tr["pose_d"][-1, :2]) > 0.5
    np.testing.assert_allclose(tr["pose"][0], [0.0, 0.0, np.pi / 4], atol=1e-15)


def test_simulate_writes_pose_and_pose_d(figure8_run):
    res, out = figure8_run
    with h5py.File(out / "simulate.h5", "r") as f:
        g = f["ndo"]
        assert g["pose"].shape == g["pose_d"].shape == (3000, 3)
        assert list(g["pose_d"].attrs["component_units"]) == ["m", "m", "rad"]
        for name in POSE_METRICS:
            assert name in g["metrics"] and g["metrics"][name].attrs["units"] == "m"
        np.testing.assert_allclose(g["pose_d"][()], res.trajectories["ndo"]["pose_d"])
    assert (out / "fig5_path.png").stat().st_size > 20_000
    assert "base position error" in res.summary()


# ---------------------------------------------------------------------------- Monte Carlo


def test_tiny_monte_carlo_on_diffdrive(tmp_path):
    from mmjax.store.montecarlo import read_mc

    cfg = validate(
        {
            "run": {"name": "mc_dd"},
            "model": {"name": "diffdrive2link"},
            "simulation": {"horizon": 0.2, "transient": 0.1},
            # SMC alone (compiles in half the time of SMC + NDO), no external disturbance: over 0.2 s
            # from rest the base moves ~3 mm, so its error is the drawn initial offset
            "disturbance": {"bias": 0.0, "sine_amplitude": 0.0},
            "mc": {"samples": 8, "chunk_size": 8, "observers": ["none"], "failure": "max_base_error_late > 0.01"},
            "uncertainty": {
                "params": {k: {"dist": "uniform", "rel": 0.1} for k in ("r", "b", "m0", "I0", "Iw", "m1", "J1")},
                "payload": [0.0, 0.5],
                "viscous": [[0.0, 0.05], [0.0, 0.05], [0.0, 0.0], [0.0, 0.0]],
                "pose0": [0.01, 0.0, 0.0],
            },
        }
    )
    res = mmjax.monte_carlo(cfg, out=tmp_path, report=False)
    assert res.complete
    data = read_mc(res.path)
    m, d = data.metrics["none"], data.draws
    assert np.all(m["status"] == 0)
    for name in POSE_METRICS:
        assert m[name].shape == (8,) and np.all(np.isfinite(m[name]))
    assert d["param_r"].shape == (8,) and np.ptp(d["param_r"]) > 0
    assert d["friction_viscous"].shape == (8, 4) and np.all(d["friction_viscous"][:, 2:] == 0)
    # the initial x offset is a base error the wheel-angle controller never sees
    dx = np.abs(d["pose0"][:, 0])
    assert np.ptp(dx) > 0.003
    np.testing.assert_allclose(m["max_base_error_late"], dx, atol=3e-4)
    assert np.all(np.ptp(d["pose0"][:, 1:], axis=0) == 0)


# ---------------------------------------------------------------------------- config


def test_model_dependent_reference_defaults_and_refusals():
    dd = validate({"model": {"name": "diffdrive2link"}})
    assert dd["reference"]["kind"] == "path" and dd["reference"]["path"] == "figure8"
    assert validate({"model": {"name": "diffdrive2link"}, "reference": {"kind": "sine"}})["reference"]["kind"] == "sine"
    assert validate({})["reference"]["kind"] == "sine"
    with pytest.raises(ConfigError, match=r"reference.kind: 'path' drives a mobile base.*cart2link"):
        validate({"reference": {"kind": "path"}})
    with pytest.raises(ConfigError, match=r"reference.path: 'spiral' is not allowed"):
        validate({"model": {"name": "diffdrive2link"}, "reference": {"path": "spiral"}})
    with pytest.raises(ConfigError, match=r"initial.pose: model cart2link has no pose"):
        validate({"initial": {"pose": [0.0, 0.0, 0.0]}})
    with pytest.raises(ConfigError, match=r"mc.failure: 'rms_base_error_late' needs a model with a pose"):
        validate({"mc": {"failure": "rms_base_error_late > 0.01"}})
    with pytest.raises(ConfigError, match=r"uncertainty.viscous: expected \[lo, hi\] or 4 of them"):
        validate({"model": {"name": "diffdrive2link"}, "uncertainty": {"viscous": [[0.0, 1.0]]}})
    # an explicit initial pose replaces the path's start pose
    cfg = validate({"model": {"name": "diffdrive2link"}, "initial": {"pose": [0.1, -0.2, 0.5]}})
    np.testing.assert_allclose(RunSpec.from_config(cfg).scenario().pose0, [0.1, -0.2, 0.5])


def test_cart2link_metric_set_unchanged(short_cfg):
    from mmjax.core.rollout import rollout

    spec = RunSpec.from_config(short_cfg)
    system = spec.system()
    shapes = jax.eval_shape(lambda s, g: rollout(system, s, g).metrics, spec.scenario(), spec.params)
    assert not set(POSE_METRICS) & set(shapes)
    assert set(shapes) == {
        "rms_z1",
        "rms_z1_late",
        "rms_total",
        "rms_total_late",
        "max_z1_late",
        "settling_time",
        "rms_tau",
        "peak_tau",
        "saturation_fraction",
        "chattering",
        "rms_obs_error",
        "rms_obs_error_late",
        "status",
        "fail_time",
        "max_angle_step",
    }
