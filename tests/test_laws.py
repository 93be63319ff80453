"""Laws as values: validation of laws and variants, variants of several laws on the same samples, `compare`
(McNemar counts, paired differences, two files of the same samples), a controller's own state."""

import dataclasses

import h5py
import jax
import numpy as np
import pytest

import mmjax
from mmjax import ConfigError, RunSpec, validate
from mmjax.core.rollout import rollout
from mmjax.engine.sampling import draw_samples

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
