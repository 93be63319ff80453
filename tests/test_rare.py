"""Rare failure probabilities: subset simulation and cross-entropy importance sampling recover a closed-form
probability in standard normal space (no rollout) and agree with brute-force Monte Carlo of the sampler on a
short closed loop; the cross-entropy's mixture finds both regions of a two-region failure domain; importance
sampling whose weights fail their diagnostics gives no estimate; every method keeps max_rollouts; method =
both flags disjoint intervals (summary, report, exit 5); the normal-space map reproduces the sampler's
marginals; a run killed after a level or a cross-entropy iteration resumes to the identical file; bad [rare]
keys and inputs rare cannot represent are refused in one line."""

import contextlib
import io
import math

import h5py
import numpy as np
import pytest
from scipy import stats

import mmjax
from mmjax import ConfigError, RunSpec, validate
from mmjax.cli import EXIT_DISAGREE, main
from mmjax.config.loading import to_toml
from mmjax.engine.box import UncertaintyBox
from mmjax.engine.journal import ChunkJournal
from mmjax.jobs import rare as rare_job
from mmjax.jobs.rare import run_rare
from mmjax.search.rare_event import (
    CLUSTER,
    START_LEVEL,
    LimitState,
    chain_gamma,
    compare_intervals,
    cross_entropy,
    failure_samples,
    fit_mixture,
    importance_estimate,
    level_rng,
    lognormal_interval,
    normal_map,
    subset_simulation,
    weight_diagnostics,
)
from mmjax.store.rare import read_rare

# a short closed loop whose brute force takes seconds: P(rms_total_late > threshold) ≈ 5e-3 over the payload
# and two masses (uniform) and a truncated-normal J2
SHORT = {
    "run": {"name": "rare_test", "seed": 3},
    "simulation": {"horizon": 0.2, "transient": 0.1},
    "output": {"record_every": 20},
    "mc": {"samples": 16384, "chunk_size": 2048, "observers": ["ndo"], "failure": "rms_total_late > 3.43e-2"},
    "uncertainty": {
        "payload": [0.0, 1.0],
        "params": {
            "m1": {"dist": "uniform", "rel": 0.2},
            "m2": {"dist": "uniform", "rel": 0.2},
            "J2": {"dist": "normal", "rel": 0.1, "trunc": 2.0},
        },
    },
    "rare": {"samples_per_level": 400, "p0": 0.1, "ce_samples": 400, "final_samples": 2000},
}


def closed_form(b: float):
    """P(z1 + z2 > b·√2) = Φ(−b) over z ∈ R^4: y = (z1 + z2)/(b√2), failing above 1."""

    def fn(z):
        y = (z[:, 0] + z[:, 1]) / (math.sqrt(2) * b)
        return {"y": y, "fail": y > 1}

    return LimitState(fn, 4), float(stats.norm.sf(b))


@pytest.mark.parametrize("b", [2.5, 4.75])  # P = 6.2e-3 and 1.0e-6
def test_subset_simulation_recovers_a_closed_form_probability(b):
    g, p = closed_form(b)
    r = subset_simulation(g, 1000, 0.1, 12, seed=1)
    assert r["converged"]
    assert abs(math.log(r["estimate"] / p)) <= 3 * r["cov"]
    assert r["ci_low"] <= p <= r["ci_high"] or abs(math.log(r["estimate"] / p)) <= 3 * r["cov"]
    assert r["rollouts"] == g.rollouts == 1000 + 900 * (len(r["levels"]) - 1)
    assert 0 <= len(r["levels"]) - math.ceil(-math.log10(p)) <= 1  # a level per decade, the last one partial
    for lev in r["levels"][1:]:  # adaptive conditional sampling settles near its target acceptance
        assert 0.2 < np.mean(lev["accept"]) < 0.7
    # every level's samples are above its threshold
    for lev in r["levels"][1:]:
        assert np.all(lev["y"] > lev["level_threshold"])


@pytest.mark.parametrize("b", [2.5, 4.75])
def test_importance_sampling_recovers_a_closed_form_probability(b):
    g, p = closed_form(b)
    ce = cross_entropy(g, 4, 1000, 0.1, 12, seed=1)
    assert ce["converged"] and len(ce["pi"]) == 1  # one failure region: one component
    # the design point of a linear limit state: (b/√2, b/√2, 0, 0); the CE mean is the failures' weighted mean
    mu = ce["mu"][0]
    assert np.allclose(mu[:2], b / math.sqrt(2), atol=0.6) and np.allclose(mu[2:], 0, atol=0.3)
    r = importance_estimate(g, ce, 10000, seed=1)
    assert r["status"] == "converged"
    assert abs(r["estimate"] - p) <= 3 * r["cov"] * r["estimate"]
    assert r["cov"] < 0.05  # a good importance density: 10^4 samples for 5 % at P = 1e-6


def test_chain_gamma_and_interval():
    rng = np.random.default_rng(0)
    iid = rng.uniform(size=(100, 10)) < 0.1
    assert abs(chain_gamma(iid)) < 0.5
    stuck = np.repeat(rng.uniform(size=(100, 1)) < 0.1, 10, 1)  # every chain constant: fully correlated
    assert chain_gamma(stuck) == pytest.approx(2 * sum(1 - t / 10 for t in range(1, 10)))
    lo, hi = lognormal_interval(1e-6, 0.3, 0.95)
    assert lo < 1e-6 < hi and hi / 1e-6 == pytest.approx(1e-6 / lo)


@pytest.fixture(scope="module")
def short_spec():
    mmjax.configure()
    return RunSpec.from_config(validate(SHORT))


def test_normal_map_reproduces_the_sampler_marginals(short_spec):
    box = UncertaintyBox.of(short_spec)
    zmap = normal_map(short_spec, box)
    j2 = box.names.index("param_J2")
    assert sorted(box.names) == ["param_J2", "param_m1", "param_m2", "payload"]
    assert zmap.kinds == tuple("normal" if i == j2 else "uniform" for i in range(box.d))
    x = zmap(np.random.default_rng(0).standard_normal((4000, box.d)))
    u = (x - box.lo) / (box.hi - box.lo)
    for i in set(range(box.d)) - {j2}:
        assert stats.kstest(u[:, i], "uniform").pvalue > 1e-3
    t = (x[:, j2] / box.nominal[j2] - 1) / 0.1
    assert stats.kstest(t, stats.truncnorm(-2, 2).cdf).pvalue > 1e-3


@pytest.fixture(scope="module")
def rare_run(short_spec, tmp_path_factory):
    out = tmp_path_factory.mktemp("rare")
    run = run_rare(short_spec, out)
    return out, run, read_rare(run.path)


@pytest.fixture(scope="module")
def brute_force(short_spec, tmp_path_factory):
    res = mmjax.monte_carlo(SHORT, out=tmp_path_factory.mktemp("bf"), report=False)
    return res.failure["ndo"]


def test_both_estimators_agree_with_brute_force(rare_run, brute_force):
    _, _, d = rare_run
    k, n = brute_force.k, brute_force.n
    p_mc = k / n
    assert 20 < k < 400  # the brute force resolves it: P near 5e-3
    se_mc = math.sqrt(p_mc * (1 - p_mc) / n)
    assert d.attrs["agreement"] == "overlap" and d.attrs["max_rollouts"] == 0
    for r in (d.subset, d.importance):
        est, cov = float(r["estimate"]), float(r["cov"])
        assert bool(r["converged"]) and r["status"] == "converged" and not bool(r["budget_reached"])
        assert abs(est - p_mc) <= 3 * math.hypot(cov * est, se_mc), (est, cov, p_mc)
        assert int(r["rollouts"]) < n / 4
    # the failure samples found fail, and lie where the failures are: heavy payload
    fx = d.subset["failures"]["x"]
    assert len(fx) > 10 and np.all(d.subset["failures"]["y"] > 1)
    assert np.median(fx[:, d.names.index("payload")]) > 0.7
    # subset simulation's last level: its conditional probability of failure; the levels' thresholds increase
    assert np.all(np.diff(d.subset["threshold"]) > 0) and d.subset["threshold"][-1] == 1.0


def test_result_summary_and_report(rare_run, tmp_path):
    out, run, d = rare_run
    res = mmjax.load(run.path)
    assert res.estimate == float(d.subset["estimate"])
    assert set(res.estimates) == {"subset", "importance"}
    assert "subset simulation" in repr(res) and "rollouts" in res.summary()
    files = mmjax.report(run.path, out=tmp_path, formats="md")
    assert {p.name for p in files} >= {"rare_levels.png", "rare_failures.png", "rare.md"}
    assert "| level |" in (tmp_path / "rare.md").read_text()


def _datasets(path) -> dict:
    out = {}
    with h5py.File(path) as f:
        f.visititems(lambda k, v: out.__setitem__(k, v[()]) if isinstance(v, h5py.Dataset) else None)
        for g in set(f) & {"subset", "importance"}:
            out.update({f"{g}@{k}": v for k, v in f[g].attrs.items()})
    return out


def test_a_run_killed_after_a_level_resumes_to_the_same_file(short_spec, rare_run, tmp_path, monkeypatch):
    _, run, _ = rare_run
    writes = []
    original = ChunkJournal.write

    def write_then_die(self, c, arrays):
        original(self, c, arrays)
        writes.append(c)
        if len(writes) == 2:  # after subset level 1
            raise KeyboardInterrupt

    monkeypatch.setattr(ChunkJournal, "write", write_then_die)
    with pytest.raises(KeyboardInterrupt):
        run_rare(short_spec, tmp_path)
    assert not (tmp_path / "rare.h5").exists() and writes == [0, 1]
    monkeypatch.setattr(ChunkJournal, "write", original)
    again = run_rare(short_spec, tmp_path)
    a, b = _datasets(run.path), _datasets(again.path)
    assert a.keys() == b.keys()
    for k in a:
        nan = np.asarray(a[k]).dtype.kind == "f"
        assert np.array_equal(a[k], b[k], equal_nan=nan), k
    assert (
        rare_job.CE_PHASE in ChunkJournal(tmp_path / "rare.chunks", short_spec.config.json, {"phases": "rare"}).done()
    )


@pytest.mark.parametrize(
    "change, message",
    [
        ({"rare": {"p0": 0.13}}, "rare.samples_per_level: 1000 x rare.p0 = 130"),
        ({"rare": {"method": "mcmc"}}, "rare.method"),
        ({"rare": {"method": "subset", "start": "subset"}}, "rare.start: 'subset'"),
        ({"rare": {"ce_rho": 0.9}}, "rare.ce_rho"),
        ({"rare": {"levels": 3}}, "rare.levels: unknown key"),
        ({"rare": {"max_rollouts": 1500}}, "rare.max_rollouts: 1500 is below the 2000 rollouts"),
        ({"rare": {"method": "subset", "max_rollouts": 999}}, "rare.max_rollouts: 999 is below the 1000"),
        ({"rare": {"max_cov_ratio": 1.0}}, "rare.max_cov_ratio: must be above 1"),
        ({"rare": {"min_ess_fraction": 2.0}}, "rare.min_ess_fraction: must be in (0, 1]"),
    ],
)
def test_bad_rare_keys_are_refused_in_one_line(change, message):
    with pytest.raises(ConfigError) as e:
        validate(change)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_sensor_noise_is_refused_before_compiling(tmp_path):
    cfg = {
        **SHORT,
        "simulation": {**SHORT["simulation"], "mode": "sampled"},
        "uncertainty": {**SHORT["uncertainty"], "q_noise": 1e-4},
    }
    spec = RunSpec.from_config(validate(cfg))
    with pytest.raises(ConfigError, match=r"^uncertainty.q_noise: rare estimates") as e:
        run_rare(spec, tmp_path)
    assert "\n" not in str(e.value)


def test_normal_map_takes_the_copula_of_correlated_inputs():
    cfg = {
        **SHORT,
        "uncertainty": {**SHORT["uncertainty"], "correlation": {"kind": "rank", "pairs": [["m1", "payload", 0.8]]}},
    }
    spec = RunSpec.from_config(validate(cfg))
    box = UncertaintyBox.of(spec)
    x = normal_map(spec, box)(np.random.default_rng(1).standard_normal((4000, box.d)))
    i, j, k = (box.names.index(n) for n in ("param_m1", "payload", "param_m2"))
    assert stats.spearmanr(x[:, i], x[:, j]).statistic == pytest.approx(0.8, abs=0.03)
    assert abs(stats.spearmanr(x[:, i], x[:, k]).statistic) < 0.05
    u = (x - box.lo) / (box.hi - box.lo)
    assert stats.kstest(u[:, i], "uniform").pvalue > 1e-3 and stats.kstest(u[:, j], "uniform").pvalue > 1e-3


# ----------------------------------------------------------------------------- the mixture, the diagnostics, the budget

A = np.ones(10) / math.sqrt(10)  # ‖a‖ = 1: P(|a·z| > 3.5) = 2 Φ(−3.5) = 4.65e-4 over z ∈ R^10
TWO_REGIONS = 2 * stats.norm.sf(3.5)


def two_regions():
    """|a·z| > 3.5 in 10 dimensions: two failure regions, on either side of the origin."""

    def fn(z):
        y = np.abs(z @ A) / 3.5
        return {"y": y, "fail": y > 1}

    return LimitState(fn, 10)


def test_the_two_region_closed_form():
    # a·z ~ N(0, 1) for ‖a‖ = 1, so (a·z)² ~ χ²_1: P = χ²_1.sf(3.5²), and plain Monte Carlo within 3 sigma
    assert TWO_REGIONS == pytest.approx(stats.chi2(1).sf(3.5**2), rel=1e-9) == pytest.approx(4.6525e-4, rel=1e-4)
    n = 400_000
    z = np.random.default_rng(0).standard_normal((n, 10))
    assert np.mean(two_regions()(z)["fail"]) == pytest.approx(TWO_REGIONS, rel=3 / math.sqrt(n * TWO_REGIONS))


def test_the_mixture_finds_both_failure_regions():
    g = two_regions()
    ce = cross_entropy(g, 10, 1000, 0.1, 12, seed=0)  # from the origin
    assert ce["converged"] and len(ce["pi"]) == 2
    proj = np.sort(ce["mu"] @ A)  # one component on each side, at the regions' conditional means ±3.76
    assert proj[0] == pytest.approx(-3.76, abs=0.3) and proj[1] == pytest.approx(3.76, abs=0.3)
    r = importance_estimate(g, ce, 10000, seed=0)
    assert r["status"] == "converged" and r["ci_low"] <= TWO_REGIONS <= r["ci_high"]
    assert np.all(r["component_share"] > 0.3)  # both components carry the estimate
    # from subset simulation's failure samples: they lie in both regions, and so does the fitted mixture
    levels = subset_simulation(two_regions(), 1000, 0.1, 12, seed=0)["levels"]
    zf = failure_samples(levels)
    q = fit_mixture(zf, np.ones(len(zf)), 4, False, level_rng(0, CLUSTER, START_LEVEL))
    side = np.sign(q["mu"] @ A)
    assert {-1.0, 1.0} <= set(side) and 0.3 < q["pi"][side > 0].sum() < 0.7


def test_weight_diagnostics_by_hand():
    v = np.array([0.0, 1.0, 1.0, 2.0, 0.0, 4.0])
    d = weight_diagnostics(v)
    assert d["ess"] == pytest.approx(8**2 / 22) and d["ess_fraction"] == pytest.approx(8**2 / 22 / 6)
    assert d["max_weight_share"] == pytest.approx(0.5)
    cov = v.std() / (math.sqrt(6) * v.mean())
    assert d["ess_fraction"] == pytest.approx(1 / (1 + 6 * cov**2))  # ESS / M = 1 / (1 + M CoV²)
    half = v[:3]
    assert d["cov_half"] == pytest.approx(half.std() / (math.sqrt(3) * half.mean()))
    assert d["cov_ratio"] == pytest.approx(d["cov_half"] / (cov * math.sqrt(2)))


def test_importance_sampling_that_fails_its_diagnostics_gives_no_estimate():
    # |z|² > χ²_10(1 − 1e-5): the failure domain is a whole shell, which a few Gaussians cannot cover; the
    # weights of the samples of q degenerate (ESS of a few), and the raw estimate is far below 1e-5
    c = stats.chi2(10).isf(1e-5)
    g = LimitState(lambda z: {"y": np.sum(z**2, 1) / c, "fail": np.sum(z**2, 1) > c}, 10)
    ce = cross_entropy(g, 10, 1000, 0.1, 12, seed=0)
    assert ce["converged"]  # the cross-entropy alone would say it is fine
    r = importance_estimate(g, ce, 10000, seed=0, converged=ce["converged"])
    assert r["status"].startswith("not converged: ESS / M = ") and "rare.max_weight_share" in r["status"]
    assert all(math.isnan(r[k]) for k in ("estimate", "cov", "ci_low", "ci_high"))
    assert r["raw_estimate"] < 0.5e-5 and r["ess_fraction"] < 0.01 and r["max_weight_share"] > 0.05
    # a cross-entropy that never reaches the failure domain: no estimate either, whatever the weights
    ce = cross_entropy(two_regions(), 10, 1000, 0.1, 1, seed=0)
    r = importance_estimate(two_regions(), ce, 2000, seed=0, converged=ce["converged"], reason=ce["reason"])
    assert not ce["converged"] and math.isnan(r["estimate"])
    assert r["status"].startswith("not converged: the cross-entropy did not reach the failure domain in rare.ce_")


def test_every_method_keeps_max_rollouts():
    g, p = closed_form(4.75)  # 7 levels unbounded: 1000 + 6 x 900 rollouts
    r = subset_simulation(g, 1000, 0.1, 12, seed=1, max_rollouts=4000)
    assert r["rollouts"] == g.rollouts == 1000 + 3 * 900 and len(r["levels"]) == 4
    assert r["budget_reached"] and not r["converged"]
    assert r["status"].startswith("not converged: rare.max_rollouts = 4000 reached: level 4 would pass it")
    # importance sampling: iterations while they leave min(final_samples, budget / 2) for the final sample, which
    # takes the rest: the budget exactly
    g, p = closed_form(2.5)
    ce = cross_entropy(g, 4, 1000, 0.1, 12, seed=1, max_rollouts=5000, reserve=2500)
    assert ce["converged"] and ce["rollouts"] == g.rollouts
    m = 5000 - ce["rollouts"]
    r = importance_estimate(g, ce, m, seed=1)
    assert g.rollouts == 5000 and r["status"] == "converged"
    g, _ = closed_form(4.75)
    ce = cross_entropy(g, 4, 1000, 0.1, 12, seed=1, max_rollouts=3000, reserve=1500)
    assert g.rollouts == 1000 and ce["budget_reached"] and not ce["converged"]
    assert "rare.max_rollouts = 3000 left no more" in ce["reason"]


def _job_on(monkeypatch, g_of):
    """The rare job with its limit state replaced by `g_of(box)` (a LimitState of numpy, no rollout)."""
    real = rare_job.rollout_limit_state

    def limit_state(spec, box, chunk_size, variant=None):
        _, zmap = real(spec, box, chunk_size, variant)
        return g_of(box), zmap

    monkeypatch.setattr(rare_job, "rollout_limit_state", limit_state)


def test_the_job_keeps_max_rollouts(short_spec, tmp_path, monkeypatch):
    _job_on(monkeypatch, lambda box: closed_form(6.0)[0])  # P = 1e-9
    cfg = {**SHORT, "rare": {**SHORT["rare"], "max_rollouts": 2000, "ce_samples": 400, "final_samples": 4000}}
    d = read_rare(run_rare(RunSpec.from_config(validate(cfg)), tmp_path).path)
    assert d.attrs["max_rollouts"] == 2000
    assert int(d.subset["rollouts"]) == 400 + 4 * 360 and bool(d.subset["budget_reached"])
    assert int(d.importance["rollouts"]) == 2000 and bool(d.importance["budget_reached"])
    # 1e-9 is out of reach of 2000 rollouts: importance sampling says so, and gives no estimate
    assert d.importance["status"].startswith("not converged: the cross-entropy had not reached the failure domain")
    assert math.isnan(float(d.importance["estimate"])) and math.isnan(float(d.importance["ci_high"]))
    res = mmjax.load(tmp_path / "rare.h5")
    assert "importance sampling (cross-entropy): no estimate, not converged: the cross-entropy" in res.summary()
    assert "(rare.max_rollouts reached)" in res.summary() and res.agreement.startswith("not compared")
    mmjax.report(tmp_path / "rare.h5", out=tmp_path / "report", formats="md")
    md = (tmp_path / "report" / "rare.md").read_text()
    assert "| ESS / final samples |" in md and "not converged: the cross-entropy had not reached" in md


def test_both_with_disjoint_intervals_is_flagged(tmp_path, monkeypatch, capsys):
    # built to disagree: the limit state fails above b = 2.5 for subset simulation's batches (P = 6.2e-3: 1000 and
    # 100 rows) and above b = 3 for importance sampling's (P = 1.3e-3: 500 and 10000 rows)
    assert compare_intervals({"ci_low": 1, "ci_high": 2}, {"ci_low": 2.5, "ci_high": 3}) == "disjoint"
    assert compare_intervals({"ci_low": 1, "ci_high": 2}, {"ci_low": 2, "ci_high": 3}) == "overlap"
    assert compare_intervals({"ci_low": 1, "ci_high": 2}, {"ci_low": np.nan, "ci_high": np.nan}).startswith("not ")

    def fn(z):
        y = (z[:, 0] + z[:, 1]) / (math.sqrt(2) * (3.0 if len(z) in (500, 10000) else 2.5))
        return {"y": y, "fail": y > 1}

    _job_on(monkeypatch, lambda box: LimitState(fn, box.d))
    cfg = tmp_path / "rare.toml"
    cfg.write_text(to_toml({**SHORT, "rare": {"samples_per_level": 1000, "ce_samples": 500, "final_samples": 10000}}))
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(["-q", "rare", str(cfg), "--out", str(tmp_path / "run")])
    assert code == EXIT_DISAGREE == 5
    assert "intervals do not overlap" in capsys.readouterr().err
    assert "WARNING: subset simulation's and importance sampling's intervals do not overlap" in out.getvalue()
    d = read_rare(tmp_path / "run" / "rare.h5")
    assert d.attrs["agreement"] == "disjoint"
    assert float(d.subset["ci_low"]) > float(d.importance["ci_high"])
    files = mmjax.report(tmp_path / "run" / "rare.h5", out=tmp_path / "report", formats="html")
    html = next(p for p in files if p.suffix == ".html").read_text()
    assert "intervals do not overlap" in html


def test_a_run_killed_in_the_cross_entropy_resumes_to_the_same_file(tmp_path, monkeypatch):
    _job_on(monkeypatch, lambda box: closed_form(3.5)[0])  # from the origin: 3 cross-entropy iterations
    spec = RunSpec.from_config(validate({**SHORT, "rare": {**SHORT["rare"], "method": "importance"}}))
    whole = run_rare(spec, tmp_path / "whole")
    writes = []
    original = ChunkJournal.write

    def write_then_die(self, c, arrays):
        original(self, c, arrays)
        writes.append(c)
        if len(writes) == 2:  # after cross-entropy iteration 1
            raise KeyboardInterrupt

    monkeypatch.setattr(ChunkJournal, "write", write_then_die)
    with pytest.raises(KeyboardInterrupt):
        run_rare(spec, tmp_path / "killed")
    assert writes == [rare_job.CE_PHASE, rare_job.CE_PHASE + 1]
    monkeypatch.setattr(ChunkJournal, "write", original)
    again = run_rare(spec, tmp_path / "killed")
    a, b = _datasets(whole.path), _datasets(again.path)
    assert a.keys() == b.keys() and len(a["importance/level"]) == 3
    for k in a:
        nan = np.asarray(a[k]).dtype.kind == "f"
        assert np.array_equal(a[k], b[k], equal_nan=nan), k
