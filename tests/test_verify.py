"""Sequential tests of "P(failure) < bound" (`mmjax.analysis.sequential`), `mmjax verify` and the early stop of mc.

The tests' error rates are measured over thousands of seeded runs on a known Bernoulli (pure NumPy); the
boundaries are checked against Wald's formula by hand and against `clopper_pearson`; `mmjax verify` runs end to
end on a tiny config, on the rows an mc run of it computes bit for bit, and mc with ``mc.half_width`` stops early.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import binom

import mmjax
from mmjax.analysis.failure import clopper_pearson, failure_mask
from mmjax.analysis.sequential import (
    Monitor,
    SequentialClopperPearson,
    Sprt,
    cov,
    decide,
    fixed_size_n,
    lower_bound,
    make_test,
    precise_enough,
    upper_bound,
)
from mmjax.cli import main
from mmjax.config import ConfigError
from mmjax.domain.specs import parse_failure
from mmjax.store.montecarlo import read_mc
from mmjax.store.verify import read_verify

RUNS = 4000


def simulate(test, p, batch, looks, seed):
    """Decisions and stopping n of RUNS runs of `test` on Bernoulli(p) samples looked at every `batch`."""
    n = batch * np.arange(1, looks + 1)
    k = np.cumsum(np.random.default_rng(seed).binomial(batch, p, (RUNS, looks)), axis=1)
    d, stop = decide(test, n, k)
    return d, n[stop]


def at_most(count: int, rate: float) -> bool:
    """`count` errors of RUNS are not significantly above `rate` (at most its binomial 99.9 % quantile)."""
    return count <= binom.ppf(0.999, RUNS, rate)


@pytest.mark.parametrize("batch", [1, 25])
def test_sprt_error_rates_are_within_alpha_and_beta_at_p0_and_p1(batch):
    t = Sprt(0.02, 0.05, 0.1, 0.5)
    looks = 6000 // batch
    d0, _ = simulate(t, t.p0, batch, looks, 1)
    d1, _ = simulate(t, t.p1, batch, looks, 2)
    assert (d0 != 0).mean() > 0.99 and (d1 != 0).mean() > 0.99  # (nearly) every run decides
    alpha_hat, beta_hat = (d0 == 1).mean(), (d1 == -1).mean()
    assert at_most((d0 == 1).sum(), t.alpha) and at_most((d1 == -1).sum(), t.beta), (alpha_hat, beta_hat)
    assert alpha_hat > 0.2 * t.alpha and beta_hat > 0.2 * t.beta  # the test spends its errors: not a trivial one


def test_sequential_clopper_pearson_errors_hold_at_the_bound_itself():
    t = SequentialClopperPearson(0.02, 0.05, 0.05, 100)
    d, _ = simulate(t, 0.02, 40, 100, 3)  # p = bound: "P < bound" is the error
    assert at_most((d == -1).sum(), t.beta)
    d, _ = simulate(t, 0.02 * 0.999, 40, 100, 4)  # just below: "P ≥ bound" is the error
    assert at_most((d == 1).sum(), t.alpha)
    d, n = simulate(t, 0.002, 40, 100, 5)
    assert (d == -1).all()


def test_the_tests_stop_far_earlier_than_fixed_size_far_from_the_bound():
    """A fixed-size test fixes n beforehand: at least n0 = fixed_size_n(bound, c) to be able to say "P < bound"."""
    bound, c = 0.01, 0.95
    n0 = fixed_size_n(bound, c)
    sprt = make_test("sprt", bound, c)
    cp = make_test("clopper-pearson", bound, c, looks=400)
    for test in (sprt, cp):
        d, n = simulate(test, 0.1, 10, 400, 6)  # ten times the bound: about 40 (SPRT) and 60 samples, not 299
        assert (d == 1).all() and n.mean() < 0.25 * n0
    d, n = simulate(sprt, 0.003, 10, 400, 7)  # below it: fewer than a fixed-size test that knew the rate
    assert (d == -1).mean() > 0.99 and n.mean() < fixed_size_n(bound, c, 0.003)
    d, n = simulate(sprt, 0.0, 10, 400, 8)  # no failure at all: about n0 (the SPRT's guarantee is at p1 > bound)
    assert (d == -1).all() and n.max() <= 1.1 * n0


def test_sprt_boundaries_by_hand():
    t = Sprt(0.1, 0.05, 0.05, 0.5)  # p0 = 0.05, p1 = 0.15
    assert (t.p0, t.p1) == pytest.approx((0.05, 0.15))
    # no failure: LLR = n ln(0.85/0.95) reaches ln(0.05/0.95) at n = 26.4...: the 27th sample decides
    accept, reject = t.boundaries(np.arange(1, 40))
    assert np.flatnonzero(accept >= 0)[0] + 1 == 27 == math.ceil(math.log(0.05 / 0.95) / math.log(0.85 / 0.95))
    # 3 failures in 3 samples: LLR = 3 ln 3 ≥ ln 19
    assert reject[2] == 3 and 3 * math.log(3) >= math.log(19) > 2 * math.log(3) + math.log(0.85 / 0.95)
    assert t.statistic(3, 3) == pytest.approx(3 * math.log(3))
    assert decide(t, [3], [[3]])[0].tolist() == [1] and decide(t, [27], [[0]])[0].tolist() == [-1]
    assert decide(t, [26], [[0]])[0].tolist() == [0]


def test_clopper_pearson_boundaries_and_fixed_size_n_agree_with_clopper_pearson():
    t = SequentialClopperPearson(0.01, 0.05, 0.02, 8)
    n = np.array([50, 400, 1000, 3000])
    accept, reject = t.boundaries(n)
    for m, a, r in zip(n, accept, reject, strict=True):
        if a >= 0:
            assert upper_bound(a, m, 0.02 / 8) < 0.01
        assert upper_bound(a + 1, m, 0.02 / 8) >= 0.01
        assert lower_bound(r, m, 0.05 / 8) >= 0.01 > lower_bound(r - 1, m, 0.05 / 8)
    # one-sided at level γ: the two-sided interval at 1 − 2γ
    assert upper_bound(3, 100, 0.01) == clopper_pearson(3, 100, 0.98)[1]
    n0 = fixed_size_n(1e-3, 0.99)
    assert n0 == 4603 == math.floor(math.log(0.01) / math.log(0.999)) + 1
    assert upper_bound(0, n0, 0.01) < 1e-3 <= upper_bound(0, n0 - 1, 0.01)
    n1 = fixed_size_n(1e-3, 0.99, 3e-4)
    assert upper_bound(math.floor(3e-4 * n1), n1, 0.01) < 1e-3 <= upper_bound(math.floor(3e-4 * (n1 - 1)), n1 - 1, 0.01)
    assert fixed_size_n(1e-3, 0.99, 1e-3) is None


def test_monitor_and_the_precision_rule_by_hand():
    m = Monitor(Sprt(0.1, 0.05, 0.05, 0.5))
    assert not m.add(20, 0) and m.add(7, 0)  # 27 samples, no failure
    p = m.path()
    assert (p.text, p.n_used, p.k_used, p.n.tolist()) == ("P < bound", 27, 0, [20, 27])
    with pytest.raises(ValueError, match="decided already"):
        m.add(1, 0)
    assert cov(100, 10000) == pytest.approx(math.sqrt(0.99 / 100)) and cov(0, 10) == math.inf
    assert precise_enough(100, 10000, 0.95, target_cov=0.1) and not precise_enough(100, 10000, 0.95, target_cov=0.09)
    lo, hi = clopper_pearson(100, 10000, 0.95)  # about [0.0081, 0.0122]
    assert precise_enough(100, 10000, 0.95, half_width=0.0021) and not precise_enough(
        100, 10000, 0.95, half_width=0.002
    )
    assert 0.002 < (hi - lo) / 2 < 0.0021
    assert not precise_enough(0, 10**6, 0.95, target_cov=10.0) and not precise_enough(5, 10, 0.95)


@pytest.mark.parametrize(
    "raw, key",
    [
        ({"verify": {"bound": 1.5}}, "verify.bound"),
        ({"verify": {"confidence": 0.5}}, "verify.confidence"),
        ({"verify": {"confidence": 1.0}}, "verify.confidence"),
        ({"verify": {"indifference": 1.0}}, "verify.indifference"),
        ({"verify": {"method": "wald"}}, "verify.method"),
        ({"verify": {"alpha": 0.6}}, "verify.alpha"),
        ({"verify": {"max_rollouts": -1}}, "verify.max_rollouts"),
        ({"verify": {"failure": "rms_nope > 1"}}, "verify.failure"),
        ({"verify": {"variant": "zz"}}, "verify.variant"),
        ({"mc": {"half_width": 0.5}}, "mc.half_width"),
        ({"mc": {"target_cov": 0}}, "mc.target_cov"),
    ],
)
def test_bad_input_is_refused_naming_the_key(raw, key):
    with pytest.raises(ConfigError, match=f"^{key}"):
        mmjax.validate(raw)


def test_bad_arguments_of_the_statistics_name_them():
    for kwargs, name in (({"bound": 0}, "bound"), ({"confidence": 0.3}, "confidence"), ({"method": "x"}, "method")):
        args = {"method": "sprt", "bound": 0.01, "confidence": 0.95, **kwargs}
        with pytest.raises(ValueError, match=f"^{name}"):
            make_test(**args)


TINY = {
    "run": {"name": "verify-test", "seed": 3},
    "simulation": {"horizon": 0.2, "transient": 0.1},
    "mc": {"samples": 128, "chunk_size": 32, "observers": ["ndo"], "failure": "rms_total_late > 1e-3"},
    "uncertainty": {"payload": [0.0, 1.0], "params": {"m1": {"dist": "uniform", "rel": 0.2}}},
}
NEVER = "rms_total_late > 1e3"  # no sample of TINY fails it


@pytest.fixture(scope="module")
def mc_run(tmp_path_factory):
    return mmjax.monte_carlo(TINY, samples=64, out=tmp_path_factory.mktemp("mc"), report=False, progress=False)


def test_verify_end_to_end_on_the_mc_samples_and_resumes(mc_run, tmp_path, capsys):
    res = mmjax.verify(TINY, spec=NEVER, bound=0.05, confidence=0.95, out=tmp_path / "a", report=False)
    # p = 0: LLR = n ln(0.925/0.975) reaches ln(0.05/0.95) at n = 56: the second chunk (64) decides
    assert (res.decision, res.n, res.k, res.complete) == ("P < bound", 64, 0, True)
    assert res.fixed_n == fixed_size_n(0.05, 0.95) == 59
    data = read_verify(res.path)
    assert data.path["n"].tolist() == [32, 64] and data.attrs["failure_spec"] == NEVER
    # the same samples as mc: bit for bit
    mc = read_mc(mc_run.path)
    assert np.array_equal(data.status, mc.metrics["ndo"]["status"][:64])
    res = mmjax.verify(TINY, bound=0.05, confidence=0.95, out=tmp_path / "b", report=False)
    data = read_verify(res.path)
    spec = parse_failure(TINY["mc"]["failure"], channels=mc.channels.names)
    expected = failure_mask(spec, {k: v[: res.n] for k, v in mc.metrics["ndo"].items()}, mc.channels.names)
    assert res.decision == "P ≥ bound" and res.n == 32 and np.array_equal(data.failed, expected)
    # CLI: again in the same folder: nothing runs, the same decision; the report of the file
    assert (
        main(["verify", _toml(tmp_path), "--bound", "0.05", "--confidence", "0.95", "--out", str(tmp_path / "b")]) == 0
    )
    out = capsys.readouterr().out
    assert "P ≥ bound after 32 rollouts" in out and "ln(1 − c)/ln(1 − bound)" in out
    names = {p.name for p in mmjax.report(res.path, tmp_path / "rep", formats="md")}
    assert "verify_path.png" in names


def test_verify_bad_bound_on_the_cli_is_one_line(tmp_path, capsys):
    assert main(["verify", _toml(tmp_path), "--bound", "2", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "verify.bound: must be in (0, 1), got 2.0" in err[0]


def test_mc_with_half_width_stops_early_on_the_same_rows(mc_run, tmp_path):
    res = mmjax.monte_carlo(TINY, overrides={"mc.half_width": 0.2}, out=tmp_path, report=False, progress=False)
    a = read_mc(res.path).attrs
    # 32 failures of 32: the 95 % interval [0.89, 1] is ±0.055, under 0.2 after the first chunk
    assert (a["stopped_early"], int(a["stopped_at"]), int(a["max_samples"]), int(a["n_samples"])) == (True, 32, 128, 32)
    assert res.complete and res.failure["ndo"].n == 32 and "half_width < 0.2" in a["stop_rule"]
    for k, v in res.metrics["ndo"].items():
        assert np.array_equal(v, mc_run.metrics["ndo"][k][:32], equal_nan=True), k
    assert "stop_rule" not in read_mc(mc_run.path).attrs  # without the keys: no trace of them
    again = mmjax.monte_carlo(TINY, overrides={"mc.half_width": 0.2}, out=tmp_path, report=False, progress=False)
    assert again.times.chunks_run == 0 and again.failure["ndo"].n == 32
    with pytest.raises(ConfigError, match="^mc.half_width: .* not with --shard"):
        mmjax.monte_carlo(TINY, overrides={"mc.half_width": 0.2}, out=tmp_path / "s", shard=(0, 2))


def _toml(folder) -> str:
    path = folder / "tiny.toml"
    path.write_text(_TOML)
    return str(path)


_TOML = """
[run]
name = "verify-test"
seed = 3
[simulation]
horizon = 0.2
transient = 0.1
[mc]
samples = 128
chunk_size = 32
observers = ["ndo"]
failure = "rms_total_late > 1e-3"
[uncertainty]
payload = [0.0, 1.0]
[uncertainty.params]
m1 = { dist = "uniform", rel = 0.2 }
"""
