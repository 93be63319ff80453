"""The failure surrogate as a signed, scaled margin (`mmjax.analysis.failure.margin`, `failure_surrogate`).

For ``>`` and ``<``, strict and not, with negative, zero and positive thresholds, single and compound specs:
the surrogate is > 1 exactly where `failure_mask` says the sample fails (on a grid through every threshold),
finite for finite metrics, +inf for a non-finite metric (which fails under either comparison, in the mask
too), and its gradient is finite everywhere — non-finite metrics included (0 there)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mmjax.analysis.failure import ZERO_THRESHOLD_SCALE, failure_mask, failure_surrogate, margin
from mmjax.domain.specs import parse_failure
from mmjax.search.rare_event import surrogate_levels

CHANNELS = ["x", "theta1", "theta2"]
THRESHOLDS = (-1.0, -1e-3, 0.0, 1e-3, 0.5, 60.0)
GRID = np.unique(
    np.concatenate(
        [
            np.array(THRESHOLDS),
            np.linspace(-3, 3, 25),
            [-70.0, 59.0, 61.0, 100.0],
            np.array(THRESHOLDS) * (1 + 1e-12),
            np.array(THRESHOLDS) - 1e-9,
        ]
    )
)


def mask_of(text, values):
    return failure_mask(parse_failure(text, CHANNELS), values, CHANNELS)


@pytest.mark.parametrize("op", [">", ">=", "<", "<="])
@pytest.mark.parametrize("t", THRESHOLDS)
def test_the_margin_is_above_one_exactly_where_a_comparison_holds(op, t):
    text = f"settling_time {op} {t!r}"
    m = {"settling_time": GRID}
    s = failure_surrogate(parse_failure(text), m)
    fails = mask_of(text, m)
    assert 0 < fails.sum() < fails.size and np.isfinite(s).all()
    on = GRID == t
    if op in (">", "<"):
        np.testing.assert_array_equal(s > 1, fails)
    else:  # on the threshold: the margin is exactly 1, and the sample fails
        np.testing.assert_array_equal((s > 1) | on, fails)
        np.testing.assert_array_equal(s[on], 1.0)
    # the margin is the distance to the threshold in units of |t| (of the unit scale at t = 0)
    scale = abs(t) if t else ZERO_THRESHOLD_SCALE
    want = 1 + (GRID - t) / scale if op[0] == ">" else 1 + (t - GRID) / scale
    np.testing.assert_allclose(s, want, rtol=1e-13, atol=1e-13)


def test_the_cases_of_the_issue():
    x = np.array([0.0, 0.5, 2.0])
    s = failure_surrogate(parse_failure("rms_total_late > 0"), {"rms_total_late": x})
    np.testing.assert_array_equal(s, [1.0, 1.5, 3.0])  # was NaN, inf, inf; fails at 0.5 and 2
    s = failure_surrogate(parse_failure("rms_total_late > -1"), {"rms_total_late": x})
    np.testing.assert_array_equal(s, [2.0, 2.5, 4.0])  # fails everywhere (was −0, −0.5, −2)
    s = failure_surrogate(parse_failure("settling_time < 0.5"), {"settling_time": np.array([np.inf, 0.25, 1.0])})
    np.testing.assert_array_equal(s, [np.inf, 1.5, 0.0])  # an infinite settling time fails (was 0)
    # a positive threshold under ">": metric / threshold, bit for bit what earlier versions stored
    x = np.array([1.2345e-4, 6.7e-3, 0.0, 3.3])
    assert np.array_equal(
        failure_surrogate(parse_failure("rms_total_late > 2.734e-3"), {"rms_total_late": x}), x / 2.734e-3
    )


@pytest.mark.parametrize("op", [">", ">=", "<", "<="])
@pytest.mark.parametrize("t", [-1.0, 0.0, 0.5])
def test_a_metric_that_is_not_finite_fails_under_either_comparison(op, t):
    text = f"rms_total_late {op} {t!r}"
    x = np.array([np.inf, -np.inf, np.nan, t])
    m = {"rms_total_late": x}
    s = failure_surrogate(parse_failure(text), m)
    np.testing.assert_array_equal(s[:3], np.inf)
    assert mask_of(text, m)[:3].all()
    # per channel, no channel named: one channel not finite fails the sample
    pc = {"rms_tau": np.array([[t, np.nan, t], [t, t, t]])}
    text = f"rms_tau {op} {t!r}"
    s = failure_surrogate(parse_failure(text), pc)
    assert s[0] == np.inf and np.isfinite(s[1])
    np.testing.assert_array_equal(mask_of(text, pc), [True, op in (">=", "<=")])


COMPOUND = [
    "rms_total_late > 0 or settling_time < -0.5",
    "rms_total_late > -1 and settling_time <= 0",
    "(rms_total_late >= 0.5 or peak_tau[theta1] < 0) and rms_tau > -0.001",
    "rms_tau < 0 or (settling_time > 0 and rms_total_late < 0.5)",
]


@pytest.mark.parametrize("text", COMPOUND)
def test_compound_specs_of_any_threshold_sign(text):
    g = np.array([-2.0, -1.0, -0.5, -1e-3, -1e-4, 0.0, 1e-4, 0.5, 0.7, 2.0, np.inf, np.nan])
    a, b, c = (v.ravel() for v in np.meshgrid(g, g, g, indexing="ij"))
    m = {
        "rms_total_late": a,
        "settling_time": b,
        "peak_tau": np.stack([c, b, c], -1),
        "rms_tau": np.stack([c, 0.5 * c, c], -1),
        "status": np.zeros(a.size, np.int8),
    }
    parsed = parse_failure(text, CHANNELS)
    fails = failure_mask(parsed, m, CHANNELS)
    assert 0 < fails.sum() < fails.size
    with np.errstate(invalid="ignore"):
        s = failure_surrogate(parsed, m)
    finite = np.isfinite(a) & np.isfinite(b) & np.isfinite(c)
    assert np.isfinite(s[finite]).all() and not np.isnan(s).any()
    # exact wherever no comparison sits on its threshold (a non-strict one is exactly 1 there and fails)
    off = ~np.logical_or.reduce([failure_surrogate(k, m) == 1 for k in parsed.comparisons])
    assert off.sum() > fails.size // 2
    np.testing.assert_array_equal((s > 1)[off], fails[off])
    # what the rare-event levels are made of: every failure at or above 1, every other sample at or below
    y = surrogate_levels(s, fails)
    assert (y[fails] >= 1).all() and (y[~fails] <= 1).all() and np.array_equal(y[off] > 1, fails[off])
    jm = {k: jnp.asarray(v) for k, v in m.items()}  # the search's jnp path: the same values
    np.testing.assert_allclose(np.asarray(failure_surrogate(parsed, jm, jnp)), s, rtol=1e-14)


@pytest.mark.parametrize(
    "text",
    [
        "rms_total_late > 0",
        "rms_total_late < -1",
        "rms_total_late >= 2e-3",
        "rms_total_late < 0 or settling_time > -0.5",
        "rms_total_late > 0 and settling_time < 0.5",
    ],
)
def test_gradients_are_finite_and_match_finite_differences(text):
    parsed = parse_failure(text, CHANNELS)

    def f(v):
        return failure_surrogate(parsed, {"rms_total_late": v[0], "settling_time": v[1]}, jnp)

    for v in ([0.0, 0.0], [0.3, 0.7], [-2.0, 0.1], [1e-4, -3.0]):
        v = jnp.asarray(v, jnp.float64)
        g = np.asarray(jax.grad(f)(v))
        assert np.isfinite(g).all()
        h = 1e-6
        fd = [(f(v.at[i].add(h)) - f(v.at[i].add(-h))) / (2 * h) for i in range(2)]
        np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)
    for bad in ([jnp.inf, 0.3], [jnp.nan, 0.3]):  # a non-finite metric: +inf, and no NaN in the gradient
        v = jnp.asarray(bad, jnp.float64)
        assert np.isfinite(np.asarray(jax.grad(lambda v: jnp.minimum(f(v), 10.0))(v))).all()
    x = jnp.array([jnp.inf, jnp.nan, 1.0])  # one comparison's margin: gradient 0 where x is not finite
    g = np.asarray(jax.grad(lambda x: jnp.minimum(margin(parsed.comparisons[0], x, jnp), 1e9).sum())(x))
    assert np.isfinite(g).all() and np.array_equal(g[:2], [0.0, 0.0]) and g[2] != 0


def test_the_margin_of_one_comparison_is_the_documented_formula():
    c = parse_failure("rms_total_late < -0.25")
    x = np.array([-1.0, -0.25, 0.0])
    np.testing.assert_array_equal(margin(c, x), [1 + 0.75 / 0.25, 1.0, 1 - 0.25 / 0.25])
