"""Sensitivity analysis: Ishigami Sobol indices through the analysis path match the analytic ones; the
correlation measures recover a known structure; on the closed loop a heavier payload gives a larger
shoulder torque (correlations and exact gradients agree), the gradients match finite differences, and
both sources (config, mc.h5) write a file that `mmjax report` draws."""

import jax.numpy as jnp
import numpy as np
import pytest

import mmjax
from mmjax import RunSpec, validate
from mmjax.analysis.sensitivity import correlations, ishigami, ishigami_indices, sobol_design, sobol_indices
from mmjax.engine.box import UncertaintyBox
from mmjax.jobs.sensitivity import expand_targets
from mmjax.search.local_gradients import gradient_function

SMALL = {
    "run": {"name": "sens_test"},
    "simulation": {"horizon": 0.3, "transient": 0.15},
    "output": {"record_every": 10},
    "mc": {"samples": 48, "chunk_size": 16, "observers": ["ndo"]},
    "uncertainty": {
        "payload": [0.0, 1.0],
        "params": {"m1": {"dist": "uniform", "rel": 0.2}, "m2": {"dist": "uniform", "rel": 0.2}},
    },
    "sensitivity": {
        "base_samples": 8,
        "resamples": 50,
        "gradient_samples": 3,
        "metrics": ["rms_tau[theta1]"],
        "gradient_metrics": ["rms_tau[theta1]"],
    },
}


def test_ishigami_sobol_indices_match_the_analytic_values():
    names, lo, hi = ["x1", "x2", "x3"], [-np.pi] * 3, [np.pi] * 3
    X = sobol_design(names, lo, hi, 2048, seed=1)
    assert X.shape == (2048 * 5, 3)
    s = sobol_indices(names, lo, hi, ishigami(X), resamples=100, seed=1)
    S1, ST = ishigami_indices()
    np.testing.assert_allclose(s.S1, S1, atol=0.03)
    np.testing.assert_allclose(s.ST, ST, atol=0.03)
    assert np.all(s.ST_conf > 0) and np.all(s.ST_conf < 0.1)


def test_sobol_intervals_repeat_for_every_seed_zero_included():
    """SALib seeds its bootstrap only for a truthy seed; run.seed = 0 must repeat too."""
    names, lo, hi = ["x1", "x2", "x3"], [-np.pi] * 3, [np.pi] * 3
    y = ishigami(sobol_design(names, lo, hi, 256, seed=0))
    runs = [sobol_indices(names, lo, hi, y, resamples=50, seed=s) for s in (0, 0, 1)]
    np.testing.assert_array_equal(runs[0].S1_conf, runs[1].S1_conf)
    np.testing.assert_array_equal(runs[0].ST_conf, runs[1].ST_conf)
    assert not np.array_equal(runs[0].ST_conf, runs[2].ST_conf)  # the seed does reach the bootstrap


def test_correlation_measures_recover_a_known_structure():
    rng = np.random.default_rng(0)
    X = rng.uniform(size=(1000, 3))
    Y = np.stack([np.exp(3 * X[:, 0]) - 2 * X[:, 1] + 0.01 * rng.normal(size=1000), X[:, 2] ** 3], 1)
    c = correlations(X, Y, ["a", "b", "c"], ["y", "z"], resamples=50)
    assert c.value["spearman"][1, 2] == pytest.approx(1.0) and c.value["prcc"][1, 2] == pytest.approx(1.0, abs=1e-6)
    assert c.value["src"][0, 0] > 0.8 and c.value["src"][0, 1] < -0.05 and c.value["prcc"][0, 1] < -0.7
    for m in ("pearson", "spearman", "prcc", "src"):
        assert c.lo[m][0, 2] < 0 < c.hi[m][0, 2]  # y does not depend on c: its interval holds 0
        assert c.lo[m][0, 0] <= c.value[m][0, 0] <= c.hi[m][0, 0] and c.lo[m][0, 0] > 0


@pytest.fixture(scope="module")
def from_config(tmp_path_factory):
    out = tmp_path_factory.mktemp("sens")
    return mmjax.sensitivity(SMALL, out=out)


def test_heavier_payload_gives_larger_shoulder_torque(from_config):
    r = from_config
    rho, lo, hi = r.correlation("rms_tau[theta1]", "spearman")["payload"]
    assert rho > 0.5 and lo > 0
    g = r.data.gradients
    j = g["parameters"].index("payload")
    assert g["targets"] == ["rms_tau[theta1]"]
    assert np.all(g["jacobian"][:, 0, j] > 0)
    sob = r.sobol("rms_tau[theta1]")
    assert max(sob, key=lambda k: sob[k][2]) == "payload"  # the largest total index
    assert r.data.sobol["ST"].shape == (1, 3)
    names = {p.name for p in r.figures}
    assert {"sensitivity_tornado.png", "sensitivity_scatter_matrix.png", "sensitivity_sobol.png"} <= names
    assert "payload" in r.summary()


def test_gradients_match_finite_differences(from_config):
    spec = RunSpec.from_config(validate(SMALL))
    box = UncertaintyBox.of(spec)
    targets = expand_targets(["rms_tau[theta1]"], spec.model.channels, spec.config.mc.failure)
    section = spec.config.sensitivity
    _, f = gradient_function(spec, box, targets, section)
    g = from_config.data.gradients
    design = sobol_design(box.names, box.lo, box.hi, section.base_samples, spec.seed)  # the job's design
    x = jnp.asarray(design[0])
    p = jnp.asarray(g["at"][0])
    assert float(f(x, p)[0]) == pytest.approx(float(g["values"][0, 0]), rel=1e-12)
    for j in (g["parameters"].index("param_m2"), g["parameters"].index("payload"), g["parameters"].index("param_l1")):
        h = 1e-5 * max(1.0, abs(float(p[j])))
        e = jnp.zeros_like(p).at[j].set(h)
        fd = (float(f(x, p + e)[0]) - float(f(x, p - e)[0])) / (2 * h)
        assert g["jacobian"][0, 0, j] == pytest.approx(fd, rel=1e-5, abs=1e-8)


def test_sensitivity_of_a_monte_carlo_file(tmp_path):
    mc = mmjax.monte_carlo(SMALL, out=tmp_path, report=False)
    r = mmjax.sensitivity(mc.path)
    assert r.path == tmp_path / "sensitivity.h5"
    assert set(r.data.inputs) == {"param_m1", "param_m2", "payload"}
    rho, lo, _ = r.correlation("rms_tau[theta1]", "spearman")["payload"]
    assert rho > 0.5 and lo > 0
    assert r.data.sobol is None and r.data.gradients is None
    assert (tmp_path / "sensitivity_tornado.png").exists()
    with pytest.raises(ValueError, match="no Sobol indices"):
        r.sobol()
    with pytest.raises(ValueError, match=r"measure: 'kendall'; allowed: \[.*'spearman'"):
        r.correlation("rms_tau[theta1]", "kendall")
    assert [p.name for p in mmjax.report(r.path)][0] == "sensitivity_tornado.png"


def test_sensitivity_file_opens_in_xarray_and_has_an_html_report(from_config, tmp_path):
    from test_xarray import open_checked

    tree = open_checked(from_config.path)
    assert tree["sobol/ST"].dims == ("target", "input")
    assert tree["input"].values.tolist() == from_config.data.inputs
    assert tree["gradient/jacobian"].dims == ("gradient_sample", "gradient_target", "parameter")
    files = mmjax.report(from_config.path, tmp_path, formats="html")
    page = (tmp_path / "report.html").read_text()
    assert tmp_path / "report.html" in files and "Total Sobol indices" in page and "payload" in page
