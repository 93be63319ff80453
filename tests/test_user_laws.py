"""A user's law, as the guide shows it (docs/guide/laws.md: a PID whose integral is the law's state), through
every job from the CLI with --plugin; the results files then read, report, compare and analyse without the
plugin; --plugin as a module name, a module in the current folder or a file path; jnp functions on channel
vectors name the helper."""

import dataclasses
import re
import sys
from pathlib import Path

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mmjax
from mmjax import RunSpec, validate
from mmjax.cli import main
from mmjax.core.law import CONTROLLERS
from mmjax.core.rollout import rollout

LAWS_PAGE = Path(__file__).resolve().parents[1] / "docs" / "guide" / "laws.md"

# the guide's user controller, as a plugin module (the test checks the guide shows this very code)
PLUGIN = '''\
"""pid_i: PID with the model fed forward, its integral of the tracking error kept as the law's state."""
import mmjax
from mmjax.core.linalg import matvec
from mmjax.core.svec import zeros_like


def init(p, q, qd):
    """The law's state x = ∫ e dt, one per channel, 0 at t = 0 (q is a channel vector: svec's zeros_like)."""
    return zeros_like(q)


def control(p, x, terms, q, qd, ref, d_hat):
    """τ = M̂ (q̈_d − kp e − ki x − kd ė) + Ĉq̇ + Ĝ − d̂, e = q − q_d; returns (τ, s, ẋ = e), s = ė + (kp / kd) e."""
    e, ed = q - ref.q, qd - ref.qd
    tau = matvec(terms.mass, ref.qdd - p["kp"] * e - p["ki"] * x - p["kd"] * ed) + terms.coriolis + terms.gravity
    return tau - d_hat, ed + p["kp"] / p["kd"] * e, e


mmjax.register_controller(mmjax.Controller(
    name="pid_i",
    params=(mmjax.Param("kp", 300.0, "1/s^2", doc="position gain"),
            mmjax.Param("ki", 1000.0, "1/s^3", doc="integral gain"),
            mmjax.Param("kd", 30.0, "1/s", doc="velocity gain")),
    control=control,
    init=init,
    doc="PID with model feedforward, error poles at -10 rad/s (triple)",
))
'''
CONFIG = (
    '[run]\nname = "pid_i"\n[controller]\nlaw = "pid_i"\n[observer]\nkind = "ndo"\n'
    "[simulation]\nhorizon = 0.3\ntransient = 0.15\n[output]\nrecord_every = 10\n"
    '[mc]\nsamples = 8\nchunk_size = 8\nobservers = ["ndo", "none"]\n'
    "[uncertainty]\npayload = [0.0, 1.0]\n"
    '[sweep]\n[[sweep.axes]]\nname = "kp"\nvalues = [200.0, 400.0]\n'
    '[tune]\ngains = ["kp", "kd"]\nper_channel = false\nsteps = 2\nsteps_per_call = 1\ntrain_samples = 2\n'
    "val_samples = 4\nval_curve_samples = 2\n"
    '[worst]\nmetric = "rms_z1_late[theta2]"\nstarts = 2\ncorner_starts = 0\nsobol_starts = 1\nsteps = 2\n'
    "steps_per_call = 1\npolish_steps = 0\nbaseline = false\n"
)


def forget(name="utest_pid_i"):
    """The plugin's law and module gone from this process (as in a fresh one without --plugin)."""
    CONTROLLERS.pop("pid_i", None)
    sys.modules.pop(name, None)


def test_the_guide_shows_the_plugin_law():
    text = LAWS_PAGE.read_text()
    assert PLUGIN.split('"""', 2)[2].strip() in text  # the code below the module docstring


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Every job run once with --plugin (a module name on the path); then the law is forgotten."""
    folder = tmp_path_factory.mktemp("pid_i")
    (folder / "utest_pid_i.py").write_text(PLUGIN)
    (folder / "pid_i.toml").write_text(CONFIG)
    forget()  # the guide's block (tests/test_readme.py) may have registered its own
    sys.path.insert(0, str(folder))
    codes = {}
    try:
        for job in ("mc", "sweep", "tune", "worst"):
            codes[job] = main(
                ["--plugin", "utest_pid_i", job, str(folder / "pid_i.toml"), "--out", str(folder / "out" / job), "-q"]
            )
    finally:
        sys.path.remove(str(folder))
        forget()
    return folder, codes


def test_a_user_law_runs_through_every_job_from_the_cli(runs):
    """--plugin: Monte Carlo, a sweep over its kp, a tuning of kp and kd, a worst-case search."""
    folder, codes = runs
    assert codes == dict.fromkeys(("mc", "sweep", "tune", "worst"), 0)
    out = folder / "out"
    mc = mmjax.load(out / "mc" / "mc.h5")
    assert mc.config.controller.name == "pid_i" and mc.config.controller.values["ki"] == (1000.0,) * 3
    assert np.all(np.asarray(mc.metrics["ndo"]["status"]) == 0)
    assert np.all(np.asarray(mc.metrics["ndo"]["rms_z1_late"]) < 0.05)  # it tracks: |z1(0)| is 0, |ż1(0)| 1
    sw = mmjax.load(out / "sweep" / "sweep.h5")
    np.testing.assert_allclose(sw.data.gains["kp"][:, 0], [200.0, 400.0])
    with h5py.File(out / "tune" / "tune.h5") as f:
        assert list(f.attrs["tuned"]) == ["kp", "kd"] and "1/s^2" in f["gains/tuned/kp"].attrs["units"]
        assert re.fullmatch(r"pid_i", str(f.attrs["train_law"]))
    assert (out / "worst" / "worst.h5").exists()


def test_the_results_files_stand_alone(runs, capsys):
    """Without the plugin: load, report (every kind), compare and sensitivity read the law from the file."""
    folder, _ = runs
    out = folder / "out"
    assert "pid_i" not in CONTROLLERS
    for f in (out / "mc" / "mc.h5", out / "sweep" / "sweep.h5", out / "tune" / "tune.h5", out / "worst" / "worst.h5"):
        assert main(["report", str(f), "--out", str(folder / "again" / f.stem), "--format", "md", "-q"]) == 0, f
        assert "run failed" not in capsys.readouterr().err
    text = (folder / "again" / "mc" / "percentiles.md").read_text()
    assert "pid_i (PID with model feedforward, error poles at -10 rad/s (triple)): kp = 300, ki = 1000, kd = 30" in text
    assert mmjax.load(out / "mc" / "mc.h5").summary()
    assert main(["compare", str(out / "mc" / "mc.h5"), "--format", "md", "-q"]) == 0
    assert "pid_i + ndo" in (out / "mc" / "compare" / "compare.md").read_text()  # beside the file
    assert main(["sensitivity", str(out / "mc" / "mc.h5"), "--out", str(folder / "sens"), "-q"]) == 0
    with h5py.File(folder / "sens" / "sensitivity.h5") as f:  # the derived file describes the law too
        assert "PID with model feedforward" in f.attrs["laws"]
    capsys.readouterr()


def test_replay_of_an_unregistered_law_says_to_pass_the_plugin(runs, capsys):
    folder, _ = runs
    assert main(["replay", str(folder / "out" / "mc" / "mc.h5"), "--sample", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "controller 'pid_i'" in err and "--plugin" in err, err


def test_plugin_as_a_file_path_or_a_module_of_the_current_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "path", list(sys.path))  # the current folder that --plugin adds goes away after
    (tmp_path / "utest_pid_file.py").write_text(PLUGIN)
    cfg = tmp_path / "cfg.toml"
    cfg.write_text('[controller]\nlaw = "pid_i"\n')
    other = tmp_path / "elsewhere"
    other.mkdir()
    monkeypatch.chdir(other)
    try:
        assert main(["--plugin", str(tmp_path / "utest_pid_file.py"), "config", str(cfg)]) == 0
        assert 'law = "pid_i"' in capsys.readouterr().out
        forget("utest_pid_file")
        monkeypatch.chdir(tmp_path)
        assert main(["--plugin", "utest_pid_file", "config", str(cfg)]) == 0  # found in the current folder
        assert "ki = [1000.0, 1000.0, 1000.0]" in capsys.readouterr().out
    finally:
        forget("utest_pid_file")
    for arg, msg in (
        ("./no_such_law.py", r"--plugin \./no_such_law\.py: no such file"),
        (
            "no_such_law",
            r"--plugin no_such_law: cannot import it \(no module named 'no_such_law' on the "
            r"Python path or in the current folder",
        ),
    ):
        assert main(["--plugin", arg, "config", str(cfg)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and re.search(msg, err), err


@pytest.fixture(scope="module")
def pid_law():
    """The guide's law, built without registering it."""
    laws = []
    namespace = {"__name__": "utest_pid_inline"}
    register = mmjax.register_controller
    mmjax.register_controller = laws.append
    try:
        exec(compile(PLUGIN, "plugin", "exec"), namespace)  # noqa: S102
    finally:
        mmjax.register_controller = register
    return laws[0]


def test_the_law_state_is_the_integral_of_the_tracking_error(pid_law):
    """Through the engine (channel vectors), without observer: x(T) = ∫ (q − q_d) dt of the recorded run, and
    the integral reduces the error that the paper's constant disturbance leaves to the PD terms alone (most on
    the base, whose inertia, and so M̂⁻¹ d, is constant)."""
    spec = RunSpec.from_config(
        validate({"observer": {"kind": "none"}, "simulation": {"horizon": 2.0, "transient": 1.0}})
    )
    system = dataclasses.replace(spec.system(), controller=pid_law)
    gains = {k: jnp.full(3, v) for k, v in (("kp", 300.0), ("ki", 1000.0), ("kd", 30.0))}
    run = jax.jit(lambda g: rollout(system, spec.scenario(), g, record_every=1))
    r = run(gains)
    t = np.append(np.asarray(r.trajectory["t"]), 2.0)
    e = np.vstack([np.asarray(r.trajectory["q"] - r.trajectory["q_d"]), np.asarray(r.final.q) - np.sin(2.0)])
    integral = np.sum(0.5 * (e[1:] + e[:-1]) * np.diff(t)[:, None], axis=0)
    np.testing.assert_allclose(np.asarray(r.final.xc), integral, rtol=1e-4, atol=1e-9)
    without = run({**gains, "ki": jnp.full(3, 1e-9)})
    late, late_without = np.asarray(r.metrics["rms_z1_late"]), np.asarray(without.metrics["rms_z1_late"])
    assert np.all(late < late_without) and late[0] < 0.1 * late_without[0]  # measured: 30x on the base


def test_jnp_on_a_channel_vector_names_the_helper(pid_law):
    def init(p, q, qd):
        return jnp.zeros_like(q)  # q is an SVec inside the engine

    law = dataclasses.replace(pid_law, init=init)
    spec = RunSpec.from_config(validate({"simulation": {"horizon": 0.01, "transient": 0.005}}))
    gains = {**spec.params, **{k: jnp.full(3, 1.0) for k in ("kp", "ki", "kd")}}
    with pytest.raises(TypeError, match=r"controller 'pid_i': init: .*use mmjax\.core\.svec\.zeros_like\(q\)"):
        rollout(dataclasses.replace(spec.system(), controller=law), spec.scenario(), gains)


def test_a_law_passed_as_a_value_runs_and_its_file_describes_it(pid_law, tmp_path):
    """``controller=`` a `Controller` value (never registered): the job runs it under its own name, the
    results file describes it, and the registry is as before (nothing to clean up)."""
    assert "pid_i" not in CONTROLLERS
    raw = {
        "simulation": {"horizon": 0.3, "transient": 0.15},
        "output": {"record_every": 10},
        "mc": {"samples": 8, "chunk_size": 8, "observers": ["ndo"]},
        "uncertainty": {"payload": [0.0, 1.0]},
    }
    mc = mmjax.monte_carlo(raw, controller=pid_law, out=tmp_path / "mc", progress=False, report=False)
    assert "pid_i" not in CONTROLLERS  # lent while the job ran, gone after
    assert mc.config.controller.name == "pid_i" and mc.config.controller.values["ki"] == (1000.0,) * 3
    assert np.all(np.asarray(mc.metrics["ndo"]["status"]) == 0)
    assert np.all(np.asarray(mc.metrics["ndo"]["rms_z1_late"]) < 0.05)  # it tracks, as from the plugin
    with h5py.File(mc.path) as f:
        assert "PID with model feedforward" in f.attrs["laws"]
    files = mmjax.report(mc.path, tmp_path / "rep", formats="md")  # read back without the law's code
    assert any(p.name == "percentiles.md" for p in files)
    assert "pid_i (PID with model feedforward" in (tmp_path / "rep" / "percentiles.md").read_text()


def test_a_value_of_a_registered_name_or_the_wrong_type_is_refused(pid_law):
    smc = dataclasses.replace(pid_law, name="smc")  # another law under the SMC's name
    with pytest.raises(mmjax.ConfigError, match=r"controller: another controller named 'smc' is registered"):
        mmjax.simulate(controller=smc, write=False, figures=False)
    with pytest.raises(mmjax.ConfigError, match=r"observer: expected a mmjax\.Observer, got Controller"):
        mmjax.simulate(observer=pid_law, write=False, figures=False)
    assert CONTROLLERS["smc"] is not smc
