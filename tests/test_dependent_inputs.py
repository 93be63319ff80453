"""Dependent inputs and the beta, triangular and data marginals: the sample rank correlation meets the
requested one within its sampling error; each marginal matches its CDF (also inside the copula); a data
parameter only takes its values; sample i does not depend on the batch; inputs outside the correlation
keep their draws bit for bit; bad correlations are refused naming the key; and sensitivity refuses Sobol
indices on dependent inputs but still gives correlations and gradients."""

import math

import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import mmjax
from mmjax import RunSpec, validate
from mmjax.config import ConfigError
from mmjax.config.dependence import rank_correlation
from mmjax.config.loading import from_json
from mmjax.config.marginals import Data, marginal_of
from mmjax.core.marginals import beta_ppf, empirical_ppf, triangular_ppf, truncated_normal_ppf
from mmjax.engine.box import UncertaintyBox
from mmjax.engine.sampling import draw_samples

N = 4000
PARAMS = {
    "m0": {"dist": "normal", "rel": 0.1, "trunc": 2.0},
    "m1": {"dist": "uniform", "rel": 0.3},
    "m2": {"dist": "data", "values": [1.2, 1.4, 1.5, 1.9]},
    "J1": {"dist": "beta", "rel": 0.3, "a": 2.0, "b": 5.0},
    "J2": {"dist": "triangular", "rel": 0.2, "mode": 0.1},
    "l1": {"dist": "lognormal", "sigma": 0.1},
}
PAIRS = [["m1", "J1", 0.8], ["J1", "payload", -0.4], ["m0", "J2", 0.5], ["l1", "J2", 0.3]]


def unc(correlation=None, **extra):
    u = {"params": PARAMS, "payload": [0.0, 1.0], "q0": 0.05, "disturbance": {"multisine": {"modes": 2}}, **extra}
    if correlation is not None:
        u["correlation"] = correlation
    return {"uncertainty": u}


def draws_of(raw, indices=None) -> dict:
    spec = RunSpec.from_config(validate(raw))
    idx = jnp.arange(N, dtype=jnp.int32) if indices is None else jnp.asarray(indices, jnp.int32)
    return {k: np.asarray(v) for k, v in draw_samples(spec, idx)[1].items()}


@pytest.fixture(scope="module")
def correlated():
    return draws_of(unc({"kind": "rank", "pairs": PAIRS}))


@pytest.fixture(scope="module")
def independent():
    return draws_of(unc())


def column(draws, name):
    return draws["payload"] if name == "payload" else draws[f"param_{name}"]


def test_sample_rank_correlation_matches_the_requested_one(correlated, independent):
    """Fisher's z of Spearman's ρ has standard error √(1.06 / (N − 3)) (Fieller, Hartley & Pearson 1957)."""
    se = math.sqrt(1.06 / (N - 3))
    for a, b, rho in PAIRS:
        r = stats.spearmanr(column(correlated, a), column(correlated, b))[0]
        assert abs(math.atanh(r) - math.atanh(rho)) < 4 * se, (a, b, r, rho)
        r0 = stats.spearmanr(column(independent, a), column(independent, b))[0]
        assert abs(math.atanh(r0)) < 4 * se  # without the table: independent
    r = stats.spearmanr(correlated["param_m1"], correlated["param_J2"])[0]  # not listed: 0
    assert abs(math.atanh(r)) < 4 * se


TIES = {
    "m1": {"dist": "uniform", "rel": 0.3},
    "m2": {"dist": "data", "values": [1.2, 1.4, 1.4, 1.9]},
    "J2": {"dist": "data", "values": [0.01, 0.02, 0.02, 0.02, 0.03]},
}


def test_a_rank_correlation_with_data_marginals_is_met_despite_their_ties():
    """Data marginals with 3 distinct values (ties): the sample Spearman ρ (mid-ranks, 40,000 samples) meets
    the requested 0.70 and −0.5, where 2 sin(π ρ_s / 6) alone gives a ρ_s of about 0.6 (the tie-free formula
    `rank_correlation` computes, checked here against the sample too)."""
    n = 40_000
    pairs = [["m1", "m2", 0.7], ["m2", "J2", -0.5]]
    raw = {"uncertainty": {"params": TIES, "correlation": {"kind": "rank", "pairs": pairs}}}
    spec = RunSpec.from_config(validate(raw))
    d = {k: np.asarray(v) for k, v in draw_samples(spec, jnp.arange(n, dtype=jnp.int32))[1].items()}
    se = math.sqrt(1.06 / (n - 3))
    for a, b, rho in pairs:
        r = stats.spearmanr(d[f"param_{a}"], d[f"param_{b}"])[0]  # average ranks for ties
        assert abs(math.atanh(r) - math.atanh(rho)) < 4 * se, (a, b, r, rho)
    levels = {k: marginal_of(v).ties for k, v in TIES.items()}
    naive = rank_correlation(2 * math.sin(math.pi * 0.7 / 6), levels["m2"], None)
    assert naive < 0.66  # without the correction: the rank correlation the issue saw
    rng = np.random.default_rng(3)  # the formula itself against a sample at that naive parameter
    z = rng.standard_normal((n, 2))
    rho = 2 * math.sin(math.pi * 0.7 / 6)
    u = stats.norm.cdf(np.c_[z[:, 0], rho * z[:, 0] + math.sqrt(1 - rho**2) * z[:, 1]])
    m2 = np.asarray(TIES["m2"]["values"])[np.floor(4 * u[:, 1]).astype(int)]  # each listed value 1/4 of the time
    assert stats.spearmanr(u[:, 0], m2)[0] == pytest.approx(naive, abs=4 * se)


def test_a_rank_correlation_past_what_the_ties_allow_is_refused():
    """Two values each drawn half the time: at most √3/2 = 0.866 with a continuous input (the closed form of a
    binary mid-rank against a uniform one)."""
    assert rank_correlation(1 - 1e-12, Data(values=(1.0, 2.0)).ties, None) == pytest.approx(math.sqrt(3) / 2, abs=1e-6)
    params = {"m1": {"dist": "uniform", "rel": 0.3}, "m2": {"dist": "data", "values": [1.2, 1.6]}}
    with pytest.raises(
        ConfigError,
        match=r"^uncertainty.correlation \(m1, m2\): a rank correlation of 0.9 is out "
        r"of reach .* at most 0.8660 in magnitude",
    ):
        validate({"uncertainty": {"params": params, "correlation": {"pairs": [["m1", "m2", 0.9]]}}})


def test_gaussian_kind_sets_the_normal_scores_pearson_correlation():
    d = draws_of(unc({"kind": "gaussian", "names": ["m1", "J1"], "matrix": [[1, 0.6], [0.6, 1]]}))
    r = stats.spearmanr(d["param_m1"], d["param_J1"])[0]
    expected = 6 / math.pi * math.asin(0.6 / 2)  # Spearman's ρ of a Gaussian copula of Pearson ρ
    assert abs(math.atanh(r) - math.atanh(expected)) < 4 * math.sqrt(1.06 / (N - 3))
    assert abs(expected - 0.6) > 0.015  # so the two kinds are told apart


@pytest.mark.parametrize("which", ["independent", "correlated"])
def test_every_marginal_matches_its_cdf(which, request):
    d = request.getfixturevalue(which)
    nom = RunSpec.from_config(validate({})).nominal
    rel = {k: (d[f"param_{k}"] / getattr(nom, k) - 1) / PARAMS[k].get("rel", 1) for k in PARAMS}
    laws = {
        "m0": stats.truncnorm(-2, 2),
        "m1": stats.uniform(-1, 2),
        "J1": stats.beta(2, 5, loc=-1, scale=2),
        "J2": stats.triang((0.1 / 0.2 + 1) / 2, loc=-1, scale=2),
    }
    for k, law in laws.items():
        assert stats.kstest(rel[k], law.cdf).pvalue > 1e-3, k
    assert stats.kstest(np.log(d["param_l1"] / nom.l1), stats.norm(0, 0.1).cdf).pvalue > 1e-3
    assert stats.kstest(d["payload"], stats.uniform(0, 1).cdf).pvalue > 1e-3


@pytest.mark.parametrize("which", ["independent", "correlated"])
def test_a_data_parameter_takes_only_its_values_each_equally_often(which, request):
    raw = unc({"kind": "rank", "pairs": [["m2", "payload", -0.5]]}) if which == "correlated" else unc()
    m2 = draws_of(raw)["param_m2"]
    values, counts = np.unique(m2, return_counts=True)
    np.testing.assert_array_equal(values, PARAMS["m2"]["values"])  # bitwise the given values
    assert stats.chisquare(counts).pvalue > 1e-3


def test_a_sample_does_not_depend_on_the_batch_it_is_drawn_in(correlated):
    idx = [3171, 5, 12, 0, 3999, 7]
    sub = draws_of(unc({"kind": "rank", "pairs": PAIRS}), idx)
    for k, v in sub.items():
        np.testing.assert_array_equal(v, correlated[k][idx], err_msg=k)


def test_inputs_outside_the_correlation_keep_their_draws_bit_for_bit(correlated, independent):
    named = {"param_m1", "param_J1", "payload", "param_m0", "param_J2", "param_l1"}
    assert set(correlated) == set(independent)
    for k in independent:
        if k in named:
            assert not np.array_equal(correlated[k], independent[k]), k
        else:
            np.testing.assert_array_equal(correlated[k], independent[k], err_msg=k)
    assert {"param_m2", "q0", "multisine_amplitude"} <= set(independent) - named


def test_inverse_cdfs_match_scipy():
    u = np.linspace(0, 1, 401)[1:-1]
    for a, b in ((2.0, 5.0), (0.5, 0.5), (0.3, 3.0), (5.0, 1.2)):
        np.testing.assert_allclose(beta_ppf(jnp.asarray(u), a, b), stats.beta.ppf(u, a, b), atol=1e-10)
    for c in (-1.0, -0.3, 0.0, 0.7, 1.0):
        np.testing.assert_allclose(triangular_ppf(u, c), stats.triang.ppf(u, (c + 1) / 2, loc=-1, scale=2), atol=1e-12)
    np.testing.assert_allclose(truncated_normal_ppf(u, 1.5), stats.truncnorm.ppf(u, -1.5, 1.5), atol=1e-12)
    v = np.array([1.0, 2.0, 4.0])
    np.testing.assert_array_equal(empirical_ppf(jnp.array([0.0, 0.33, 0.34, 0.99, 1.0]), v), [1, 1, 2, 4, 4])


def test_the_resolved_config_validates_again_to_itself_and_the_box_covers_the_new_marginals():
    spec = RunSpec.from_config(validate(unc({"kind": "rank", "pairs": PAIRS})))
    cfg = spec.config
    assert RunSpec.from_config(validate(from_json(cfg.json))).config.json == cfg.json  # as results files do
    corr = cfg.uncertainty.correlation
    assert corr.names == ("m1", "J1", "payload", "m0", "J2", "l1") and corr.matrix[0][1] == 0.8
    assert corr.draws[2] == "payload" and corr.marginals[2] == cfg.uncertainty.payload
    box = UncertaintyBox.of(spec)
    col = {n: i for i, n in enumerate(box.names)}
    nom = spec.nominal
    assert (box.lo[col["param_m2"]], box.hi[col["param_m2"]]) == (1.2, 1.9)
    np.testing.assert_allclose([box.lo[col["param_J1"]], box.hi[col["param_J1"]]], [0.7 * nom.J1, 1.3 * nom.J1])


@pytest.mark.parametrize(
    "corr, match",
    [
        (
            {"names": ["m1", "J1", "m0"], "matrix": [[1, 0.9, 0.9], [0.9, 1, -0.9], [0.9, -0.9, 1]]},
            r"uncertainty.correlation: the Gaussian copula's matrix .* not positive definite \(smallest eigenvalue -",
        ),
        ({"pairs": [["m1", "m7", 0.5]]}, r"uncertainty.correlation.pairs\[0\]: 'm7' is not a drawn scalar; allowed"),
        ({"pairs": [["m1", "l2", 0.5]]}, r"uncertainty.correlation.pairs\[0\]: 'l2' is not a drawn scalar"),  # fixed
        ({"pairs": [["m1", "J1", 1.0]]}, r"correlation.pairs\[0\]\[2\]: a correlation must lie in \(-1, 1\)"),
        ({"pairs": [["m1", "J1", 0.5], ["J1", "m1", 0.2]]}, r"pairs\[1\]: the pair \(J1, m1\) is given twice"),
        ({"names": ["m1", "J1"], "matrix": [[1, 0.5], [0.4, 1]]}, r"correlation.matrix\[1\]\[0\]: .* symmetric"),
        ({"kind": "kendall", "pairs": [["m1", "J1", 0.5]]}, r"uncertainty.correlation.kind: 'kendall' is not allowed"),
        ({"pairs": [["m1", "J1", 0.5]], "names": ["m1"]}, r"uncertainty.correlation: give either pairs"),
        ({"pairs": [["m1", "J1", 0.5]], "rho": 1}, r"uncertainty.correlation.rho: unknown key"),
    ],
)
def test_bad_correlations_are_refused_naming_the_key(corr, match):
    with pytest.raises(ConfigError, match=match):
        validate(unc(corr))


@pytest.mark.parametrize(
    "spec, match",
    [
        ({"dist": "beta", "rel": 0.2, "a": 2.0}, r"uncertainty.params.m1.b: required for dist = 'beta'"),
        ({"dist": "beta", "rel": 1.0, "a": 2.0, "b": 2.0}, r"uncertainty.params.m1.rel: must be < 1"),
        ({"dist": "triangular", "rel": 0.2, "mode": 0.3}, r"uncertainty.params.m1.mode: .* \[-rel, rel\]"),
        ({"dist": "data", "values": [1.0, -2.0]}, r"uncertainty.params.m1.values\[1\]"),
        ({"dist": "data", "values": [2.0]}, r"uncertainty.params.m1.values: required .* at least 2"),
        ({"dist": "uniform", "rel": 0.2, "a": 2.0}, r"uncertainty.params.m1.a: only for dist = 'beta'"),
    ],
)
def test_bad_marginals_are_refused_naming_the_key(spec, match):
    with pytest.raises(ConfigError, match=match):
        validate({"uncertainty": {"params": {"m1": spec}}})


def test_sensitivity_refuses_sobol_on_dependent_inputs_but_gives_correlations_and_gradients(tmp_path, caplog):
    raw = {
        "run": {"name": "sens_dependent"},
        "simulation": {"horizon": 0.3, "transient": 0.15},
        "output": {"record_every": 10},
        "mc": {"chunk_size": 16, "observers": ["ndo"]},
        "uncertainty": {
            "payload": [0.0, 1.0],
            "params": {"m2": {"dist": "uniform", "rel": 0.2}, "J2": {"dist": "beta", "rel": 0.2, "a": 2, "b": 2}},
            "correlation": {"pairs": [["m2", "J2", 0.9]]},
        },
        "sensitivity": {
            "base_samples": 8,
            "resamples": 20,
            "gradient_samples": 2,
            "metrics": ["rms_tau[theta1]"],
            "gradient_metrics": ["rms_tau[theta1]"],
        },
    }
    with caplog.at_level("WARNING", logger="mmjax"):
        r = mmjax.sensitivity(raw, out=tmp_path, report=False)
    assert "no Sobol indices: uncertainty.correlation makes m2, J2 dependent" in caplog.text
    assert "Sobol indices assume independent inputs" in r.data.attrs["sobol_refused"]
    assert r.data.sobol is None
    with pytest.raises(ValueError, match="no Sobol indices"):
        r.sobol()
    # the rows are the Monte Carlo sampler's samples 0..15 of the dependent distribution
    d = draws_of(raw, range(16))
    np.testing.assert_array_equal(r.data.X[:, r.data.inputs.index("param_m2")], d["param_m2"])
    assert r.correlation("rms_tau[theta1]", "spearman")["payload"][0] > 0.5
    g = r.data.gradients
    assert g["jacobian"].shape == (2, 1, len(g["parameters"])) and np.all(np.isfinite(g["jacobian"]))
    np.testing.assert_array_equal(g["at"][:, g["parameters"].index("param_J2")], d["param_J2"][:2])
