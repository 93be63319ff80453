"""``dist = "normal"`` means the normal the config writes: untruncated unless ``trunc = k`` truncates it to ±k σ.

The untruncated draw (independent and inside the copula) against scipy's normal (KS), its tails beyond 2σ
present; a truncated one within its bounds and against scipy's truncnorm; a normal that makes a positive
parameter ≤ 0 with probability > 1e-9 refused in one line naming the key (also at a sweep's scale); the
truncation recorded in the results file's header and in the report's uncertainty text; the box of an
untruncated normal ±3σ."""

import math

import h5py
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from mmjax import RunSpec, validate
from mmjax.config import ConfigError
from mmjax.config.marginals import NEGATIVE_PROBABILITY, marginal_of, normal_negative_probability
from mmjax.config.uncertainty import normal_positive_limit
from mmjax.domain.catalog import ChannelInfo
from mmjax.engine.box import UncertaintyBox
from mmjax.engine.dependence import param_of_score
from mmjax.engine.sampling import draw_samples
from mmjax.reports.document import uncertainty_text
from mmjax.store.files import write_header

N = 4000


def config(params, **unc):
    return validate({"uncertainty": {"params": params, **unc}})


def draws_of(cfg) -> dict:
    spec = RunSpec.from_config(cfg)
    return {k: np.asarray(v) for k, v in draw_samples(spec, jnp.arange(N, dtype=jnp.int32))[1].items()}


@pytest.fixture(scope="module")
def drawn():
    cfg = config(
        {
            "m0": {"dist": "normal", "rel": 0.1},
            "m1": {"dist": "normal", "rel": 0.1, "trunc": 1.5},
            "J1": {"dist": "uniform", "rel": 0.2},
            "J2": {"dist": "normal", "rel": 0.05},
        },
        correlation={"kind": "gaussian", "names": ["J1", "J2"], "matrix": [[1, 0.5], [0.5, 1]]},
    )
    return cfg, draws_of(cfg)


def test_an_untruncated_normal_is_the_normal_of_scipy(drawn):
    _, d = drawn
    z = (d["param_m0"] / 10.0 - 1) / 0.1
    assert stats.kstest(z, stats.norm.cdf).pvalue > 1e-3
    # the tails a 2σ truncation removed: P(|Z| > 2) = 0.0455, 182 expected of 4000 (binomial sd 13)
    assert abs(np.sum(np.abs(z) > 2) - N * 2 * stats.norm.sf(2)) < 5 * math.sqrt(N * 0.0455)
    zj = (d["param_J2"] / (1.5 * 0.4**2 / 12.0) - 1) / 0.05  # inside the copula: the normal score itself
    assert stats.kstest(zj, stats.norm.cdf).pvalue > 1e-3 and np.abs(zj).max() > 2.5
    # the copula's (and the rare-event map's) quantile of an untruncated normal: nominal·(1 + rel·z), z itself
    spec = marginal_of({"dist": "normal", "rel": 0.1})
    for zz in (-4.0, -1.0, 0.3, 5.0):
        assert float(param_of_score(spec, 2.0, jnp.float64(zz), 1.0)) == 2.0 * (1 + 0.1 * zz)


def test_a_truncated_normal_stays_within_its_bounds(drawn):
    _, d = drawn
    z = (d["param_m1"] / 2.0 - 1) / 0.1
    assert np.abs(z).max() <= 1.5 + 1e-12 and np.abs(z).max() > 1.4
    assert stats.kstest(z, stats.truncnorm(-1.5, 1.5).cdf).pvalue > 1e-3
    u = np.linspace(0.001, 0.999, 7)
    spec = marginal_of({"dist": "normal", "rel": 0.1, "trunc": 1.5})
    got = [float(param_of_score(spec, 2.0, jnp.float64(stats.norm.ppf(x)), 1.0)) for x in u]
    np.testing.assert_allclose(got, 2.0 * (1 + 0.1 * stats.truncnorm.ppf(u, -1.5, 1.5)), rtol=1e-12)


def test_the_box_of_an_untruncated_normal_is_three_sigmas(drawn):
    box = UncertaintyBox.of(RunSpec.from_config(drawn[0]))
    i, j = box.names.index("param_m0"), box.names.index("param_m1")
    np.testing.assert_allclose([box.lo[i], box.hi[i]], [10.0 * 0.7, 10.0 * 1.3])
    np.testing.assert_allclose([box.lo[j], box.hi[j]], [2.0 * 0.85, 2.0 * 1.15])


def test_a_normal_that_can_go_negative_is_refused_in_one_line():
    assert normal_negative_probability(0.2) == pytest.approx(stats.norm.cdf(-5), rel=1e-12)
    limit = normal_positive_limit({"rel": 1.0})  # the largest rel: Φ(−1/rel) = 1e-9
    assert stats.norm.cdf(-1 / limit) == pytest.approx(NEGATIVE_PROBABILITY, rel=1e-6)
    with pytest.raises(ConfigError) as e:
        config({"m2": {"dist": "normal", "rel": 0.2}})
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("uncertainty.params.m2:")
    assert "2.9e-07" in msg and "lognormal" in msg and "trunc" in msg
    config({"m2": {"dist": "normal", "rel": 0.99 * limit}})  # below the limit: accepted
    config({"m2": {"dist": "normal", "rel": 0.2, "trunc": 3.0}})  # truncated, rel·trunc < 1: accepted
    with pytest.raises(ConfigError, match=r"uncertainty.params.m2: rel·trunc must be < 1"):
        config({"m2": {"dist": "normal", "rel": 0.2, "trunc": 5.0}})
    with pytest.raises(ConfigError, match=r"uncertainty.params.m2.trunc: only a normal is truncated"):
        config({"m2": {"dist": "uniform", "rel": 0.2, "trunc": 2.0}})
    # a sweep's uncertainty scale multiplies rel: refused where the scaled normal can go negative
    sweep = {"axes": [{"name": "params", "values": [0.5, 1.0, 2.0]}]}
    with pytest.raises(ConfigError, match=r"sweep.*untruncated normal.*≤ 0 with probability"):
        validate({"uncertainty": {"params": {"m2": {"dist": "normal", "rel": 0.1}}}, "sweep": sweep})
    validate({"uncertainty": {"params": {"m2": {"dist": "normal", "rel": 0.05}}}, "sweep": sweep})


def test_the_truncation_is_recorded_in_the_file_and_the_report(drawn, tmp_path):
    cfg = drawn[0]
    channels = ChannelInfo.of(RunSpec.from_config(cfg).model)
    with h5py.File(tmp_path / "a.h5", "w") as f:
        write_header(f, "mmjax.mc", cfg, {}, channels)
    with h5py.File(tmp_path / "a.h5") as f:
        assert f.attrs["normal_truncation"] == "m1 ±1.5σ"
    text = uncertainty_text(cfg["uncertainty"])
    assert "m0 normal σ 10 % (untruncated)" in text and "m1 normal σ 10 % truncated at ±1.5σ" in text
    plain = config({"m0": {"dist": "normal", "rel": 0.1}})
    with h5py.File(tmp_path / "b.h5", "w") as f:
        write_header(f, "mmjax.mc", plain, {}, channels)
        assert "normal_truncation" not in f.attrs
