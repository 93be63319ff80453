"""Rare failure probabilities: subset simulation and cross-entropy importance sampling recover a closed-form
probability in standard normal space (no rollout) and agree with brute-force Monte Carlo of the sampler on a
short closed loop; the normal-space map reproduces the sampler's marginals; a run killed after a level
resumes to the identical file; bad [rare] keys and inputs rare cannot represent are refused in one line."""

import math

import h5py
import numpy as np
import pytest
from scipy import stats

import mmjax
from mmjax import ConfigError, RunSpec, validate
from mmjax.engine.box import UncertaintyBox
from mmjax.engine.journal import ChunkJournal
from mmjax.jobs import rare as rare_job
from mmjax.jobs.rare import run_rare
from mmjax.search.rare_event import (
    LimitState,
    chain_gamma,
    cross_entropy,
    importance_estimate,
    lognormal_interval,
    normal_map,
    subset_simulation,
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
    for r in (d.subset, d.importance):
        est, cov = float(r["estimate"]), float(r["cov"])
        assert bool(r["converged"])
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
        for g in ("subset", "importance"):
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
    ],
)
def test_bad_rare_keys_are_refused_in_one_line(change, message):
    with pytest.raises(ConfigError) as e:
        validate(change)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_sensor_noise_is_refused_before_compiling(tmp_path):
    cfg = {**SHORT, "simulation": {**SHORT["simulation"], "mode": "sampled"},
           "uncertainty": {**SHORT["uncertainty"], "q_noise": 1e-4}}  # fmt: skip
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
