"""Laws as values: a user's controller through every job (CLI with --plugin), variants of several laws on
the same samples, and `compare` (McNemar counts, paired differences, two files of the same samples)."""

import dataclasses
import re
import sys
from pathlib import Path

import h5py
import jax
import numpy as np
import pytest

import mmjax
from mmjax import ConfigError, RunSpec, validate
from mmjax.cli import main
from mmjax.core.law import CONTROLLERS
from mmjax.core.rollout import rollout
from mmjax.engine.sampling import draw_samples

README = Path(__file__).resolve().parents[1] / "README.md"

# the README's user controller, as a plugin module (the test checks the README shows this very code)
PLUGIN = '''\
"""pd_ff: PD with the model's gravity and the reference acceleration fed forward (a user's law)."""
import mmjax
from mmjax.core.linalg import matvec


def control(p, x, terms, q, qd, ref, d_hat):
    """τ = M̂ (q̈_d − kp e − kd ė) + Ĝ − d̂, e = q − q_d; s = ė + (kp / kd) e for the figures; no state."""
    e, ed = q - ref.q, qd - ref.qd
    tau = matvec(terms.mass, ref.qdd - p["kp"] * e - p["kd"] * ed) + terms.gravity - d_hat
    return tau, ed + p["kp"] / p["kd"] * e, x


mmjax.register_controller(mmjax.Controller(
    name="pd_ff",
    params=(mmjax.Param("kp", 100.0, "1/s^2", doc="position gain"),
            mmjax.Param("kd", 20.0, "1/s", doc="velocity gain")),
    control=control,
    doc="PD with gravity compensation and acceleration feedforward",
))
'''

SMALL = {
    "simulation": {"horizon": 0.4, "transient": 0.2},
    "output": {"record_every": 10},
    "mc": {"samples": 12, "chunk_size": 8, "failure": "rms_total_late > 2e-3"},
    "uncertainty": {"payload": [0.0, 1.0], "params": {"m1": {"dist": "uniform", "rel": 0.2}}},
}
VARIANTS = [
    {"name": "smc_ndo", "label": "SMC + NDO"},
    {"name": "ct_none", "controller": {"law": "computed_torque", "omega_c": 5.0}, "observer": {"kind": "none"}},
]


def test_readme_shows_the_plugin_law():
    text = README.read_text()
    assert PLUGIN.split('"""', 2)[2].strip() in text  # the code below the module docstring


def test_unknown_law_and_parameter_are_refused_with_the_allowed_names():
    with pytest.raises(ConfigError, match=r"controller.law: 'pid' is not allowed; allowed: \[.*'computed_torque'"):
        validate({"controller": {"law": "pid"}})
    with pytest.raises(ConfigError, match=r"controller.c1: unknown key of law 'computed_torque'; allowed: .*'kp'"):
        validate({"controller": {"law": "computed_torque", "c1": 5.0}})
    with pytest.raises(ConfigError, match=r"observer.kind: 'kalman' is not allowed"):
        validate({"observer": {"kind": "kalman"}})
    with pytest.raises(ConfigError, match=r"mc.variants\[1\].name: 'a' is taken"):
        validate({"mc": {"variants": [{"name": "a"}, {"name": "a"}]}})
    with pytest.raises(ConfigError, match=r"mc.variants\[0\].controller.law: 'x' is not allowed"):
        validate({"mc": {"variants": [{"name": "a", "controller": {"law": "x"}}]}})
    with pytest.raises(ConfigError, match=r"mc.observers: give either mc.observers .* not both"):
        validate({"mc": {"observers": ["ndo"], "variants": [{"name": "a"}]}})
    cfg = validate({"mc": {"variants": VARIANTS}})
    assert validate(cfg) == cfg  # a resolved config validates to itself
    with pytest.raises(ConfigError, match=r"mc.variants\[0\].controller: the stability condition of law 'smc'"):
        validate({"mc": {"variants": [{"name": "a", "controller": {"h": 0.01}}]}})


def test_a_variant_starts_from_the_configured_law_or_from_its_own_defaults():
    cfg = validate({"controller": {"c1": 7.0}, "mc": {"variants": VARIANTS}})
    smc, ct = cfg["mc"]["variants"]
    assert smc["controller"]["c1"] == [7.0] * 3 and smc["observer"]["kind"] == "ndo"
    assert ct["controller"]["law"] == "computed_torque" and ct["controller"]["omega_c"] == 5.0
    assert "c1" not in ct["controller"] and ct["label"] == "computed_torque + none"
    spec = RunSpec.from_config(cfg)
    np.testing.assert_allclose(spec.variant("ct_none").params["kp"], 25.0)  # kp = ω² by default
    np.testing.assert_allclose(spec.variant("ct_none").params["kd"], 10.0)  # kd = 2 ζ ω


@pytest.fixture(scope="module")
def variants_run(tmp_path_factory):
    """A Monte Carlo run of two laws on the same samples, and its comparison."""
    out = tmp_path_factory.mktemp("laws")
    mc = mmjax.monte_carlo({**SMALL, "mc": {**SMALL["mc"], "variants": VARIANTS}}, out=out, report=False)
    res = mmjax.compare(mc.path, formats="md")
    return mc, res


def test_every_variant_runs_its_own_law_on_the_same_draws(variants_run):
    mc, _ = variants_run
    spec = RunSpec.from_config(mc.config)
    i = 5
    scenario, _ = draw_samples(spec, np.array([i], np.int32))
    one = jax.tree.map(lambda x: x[0], scenario)
    for name in ("smc_ndo", "ct_none"):
        m = rollout(spec.system(variant=name), one, spec.variant(name).params).metrics
        np.testing.assert_allclose(mc.metrics[name]["rms_z1"][i], np.asarray(m["rms_z1"]), rtol=1e-12)
    assert not np.allclose(mc.metrics["smc_ndo"]["rms_z1"], mc.metrics["ct_none"]["rms_z1"])
    with h5py.File(mc.path) as f:
        assert {"ct_none", "smc_ndo"} <= set(f) and "metrics" in f["ct_none"] and "metrics" in f["smc_ndo"]


def test_compare_counts_the_discordant_pairs(variants_run):
    mc, res = variants_run
    c = res.comparison
    ref, other = c.runs
    assert (ref.label, other.label) == ("SMC + NDO", "computed_torque + none")
    t = c.tables[other.label]
    assert t["mcnemar"].a_only == int(np.sum(ref.fail & ~other.fail))
    assert t["mcnemar"].b_only == int(np.sum(other.fail & ~ref.fail))
    d = t["differences"]["rms_total_late"]
    np.testing.assert_allclose(d.mean.value, np.mean(other.metrics["rms_total_late"] - ref.metrics["rms_total_late"]))
    names = {p.name for p in res.files}
    assert {"compare_hist.png", "compare_exceedance.png", "compare.md", "compare.csv"} <= names
    assert "McNemar" in (mc.path.parent / "compare" / "compare.md").read_text()


def test_compare_two_files_only_of_the_same_samples(variants_run, tmp_path):
    mc, _ = variants_run
    raw = {**SMALL, "controller": {"law": "pd_gravity"}, "mc": {**SMALL["mc"], "observers": ["none"]}}
    other = mmjax.monte_carlo(raw, out=tmp_path / "pd", report=False)
    res = mmjax.compare(mc.path, other.path, variants=["smc_ndo", "none"], out=tmp_path / "cmp", formats="md")
    assert len(res.comparison.samples) == 12 and res.comparison.runs[1].variant == "none"
    reseeded = mmjax.monte_carlo({**raw, "run": {"seed": 1}}, out=tmp_path / "pd1", report=False)
    with pytest.raises(ValueError, match=r"do not hold the same samples: draws/\w+ differs"):
        mmjax.compare(mc.path, reseeded.path, variants=["smc_ndo", "none"], out=tmp_path / "cmp1", formats="md")


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    (tmp_path / "utest_pd_ff.py").write_text(PLUGIN)
    CONTROLLERS.pop("pd_ff", None)  # the README's block (tests/test_readme.py) may have registered its own
    yield tmp_path
    CONTROLLERS.pop("pd_ff", None)
    sys.modules.pop("utest_pd_ff", None)


def test_a_user_law_runs_through_every_job_from_the_cli(plugin, capsys):
    """--plugin: Monte Carlo, a sweep over its kp, a tuning of kp and kd, a worst-case search."""
    cfg = plugin / "pd_ff.toml"
    cfg.write_text(
        '[run]\nname = "pd_ff"\n[controller]\nlaw = "pd_ff"\n[observer]\nkind = "ndo"\n'
        "[simulation]\nhorizon = 0.3\ntransient = 0.15\n[output]\nrecord_every = 10\n"
        '[mc]\nsamples = 8\nchunk_size = 8\nobservers = ["ndo"]\n'
        "[uncertainty]\npayload = [0.0, 1.0]\n"
        '[sweep]\n[[sweep.axes]]\nname = "kp"\nvalues = [50.0, 200.0]\n'
        '[tune]\ngains = ["kp", "kd"]\nper_channel = false\nsteps = 2\nsteps_per_call = 1\ntrain_samples = 2\n'
        "val_samples = 4\nval_curve_samples = 2\n"
        '[worst]\nmetric = "rms_z1_late[theta2]"\nstarts = 2\ncorner_starts = 0\nsobol_starts = 1\nsteps = 2\n'
        "steps_per_call = 1\npolish_steps = 0\nbaseline = false\n"
    )
    out = plugin / "out"
    for job in ("mc", "sweep", "tune", "worst"):
        rc = main(["--plugin", "utest_pd_ff", job, str(cfg), "--out", str(out / job), "-q"])
        captured = capsys.readouterr()
        assert rc == 0, f"{job}: {captured.err}"
    mc = mmjax.load(out / "mc" / "mc.h5")
    assert mc.config["controller"]["law"] == "pd_ff" and mc.config["controller"]["kp"] == [100.0] * 3
    assert np.all(np.asarray(mc.metrics["ndo"]["status"]) == 0)
    assert np.all(np.asarray(mc.metrics["ndo"]["rms_z1_late"]) < 0.05)  # it tracks: |z1(0)| is 0, |ż1(0)| 1
    sw = mmjax.load(out / "sweep" / "sweep.h5")
    np.testing.assert_allclose(sw.data.gains["kp"][:, 0], [50.0, 200.0])
    with h5py.File(out / "tune" / "tune.h5") as f:
        assert list(f.attrs["tuned"]) == ["kp", "kd"] and "1/s^2" in f["gains/tuned/kp"].attrs["units"]
        assert re.fullmatch(r"pd_ff", str(f.attrs["train_law"]))
    assert (out / "worst" / "worst.h5").exists()


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_a_controller_state_is_integrated_with_the_plant(mode):
    """A law whose state counts time (ẋ = 1 per channel, τ = Ĝ: it only holds gravity) ends at x = horizon in
    both timing modes: RK4 and forward Euler over the control period are exact for a constant rate."""
    from mmjax.core.law import Controller
    from mmjax.core.svec import cmap

    def control(p, x, terms, q, qd, ref, d_hat):
        return terms.gravity - d_hat, q - ref.q, cmap(lambda v: v * 0 + 1.0, x)

    clock = Controller("utest_clock", (), control, init=lambda p, q, qd: cmap(lambda v: v * 0, q))
    raw = {"simulation": {"horizon": 0.2, "transient": 0.1, "mode": mode, "control_period": 4}}
    spec = RunSpec.from_config(validate(raw))
    system = dataclasses.replace(spec.system(), controller=clock)
    final = jax.jit(lambda s, g: rollout(system, s, g).final)(spec.scenario(), spec.params)
    np.testing.assert_allclose(np.asarray(final.xc), 0.2, rtol=1e-12)
