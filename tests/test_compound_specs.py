"""Compound failure specs: ``and`` / ``or`` / parentheses over comparisons (`mmjax.domain.specs.parse_failure`).

The parser (precedence, parentheses, channels by name and index, one-line errors with the position), the
masks on hand-built metrics (truth tables, NaN and diverged samples), a single comparison exactly as
before, the worst-case surrogate (max over ``or``, min over ``and``, > 1 exactly where the spec fails),
config validation of ``mc.failure``, and small end-to-end Monte Carlo and worst-case runs."""

from __future__ import annotations

import itertools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from matplotlib.figure import Figure

import mmjax
from mmjax import ConfigError, RunSpec, validate
from mmjax.analysis.failure import failure_mask, failure_probability, failure_surrogate
from mmjax.domain.catalog import ChannelInfo
from mmjax.domain.choices import Status
from mmjax.domain.specs import FailureExpr, FailureSpec, parse_failure
from mmjax.reports.montecarlo import failure_threshold
from mmjax.search.worst_case import Target

CHANNELS = ["x", "theta1", "theta2"]
A, B, C = "rms_total_late > 1", "peak_tau[theta1] > 60", "rms_tau > 5"


def spec(text):
    return FailureSpec.parse(text, channels=CHANNELS)


# --------------------------------------------------------------------------- parser


def test_and_binds_tighter_than_or_and_parentheses_group():
    a, b, c = spec(A), spec(B), spec(C)
    assert parse_failure(f"{A} or {B} and {C}", CHANNELS) == FailureExpr("or", (a, FailureExpr("and", (b, c))))
    assert parse_failure(f"{A} and {B} or {C}", CHANNELS) == FailureExpr("or", (FailureExpr("and", (a, b)), c))
    assert parse_failure(f"({A} or {B}) and {C}", CHANNELS) == FailureExpr("and", (FailureExpr("or", (a, b)), c))
    assert parse_failure(f"{A} and ({B} or {C})", CHANNELS) == FailureExpr("and", (a, FailureExpr("or", (b, c))))
    # chains and nested groups of one operator are one flat term list; keywords in any case
    assert parse_failure(f"{A} OR ({B} Or {C})", CHANNELS) == FailureExpr("or", (a, b, c))
    assert parse_failure(f"(({A})) and {B} AND {C}", CHANNELS) == FailureExpr("and", (a, b, c))
    # parentheses around one comparison give the comparison itself
    assert parse_failure(f"(({A}))", CHANNELS) == a
    # no spaces needed around parentheses; a metric with "or" inside its name is not split
    assert parse_failure(f"({A})or({B})", CHANNELS) == FailureExpr("or", (a, b))
    e = parse_failure("rms_obs_error > 1 or chattering > 2")
    assert [c.metric for c in e.comparisons] == ["rms_obs_error", "chattering"]


def test_channels_by_name_and_index_and_text_round_trips():
    e = parse_failure("rms_z1_late[theta2] > 1e-4 or peak_tau[1] > 60", CHANNELS)
    assert [(c.metric, c.channel, c.threshold) for c in e.comparisons] == [
        ("rms_z1_late", 2, 1e-4),
        ("peak_tau", 1, 60.0),
    ]
    unresolved = parse_failure("rms_z1_late[theta2] > 1e-4 or peak_tau[1] > 60")
    assert [c.channel for c in unresolved.comparisons] == ["theta2", 1]
    assert unresolved.resolve(CHANNELS) == e
    assert [c.label(CHANNELS) for c in e.comparisons] == ["rms_z1_late[theta2]", "peak_tau[theta1]"]
    for text in (f"{A} or {B} and {C}", f"({A} or {B}) and {C}", f"{A} and ({B} or {C}) and rms_z1 <= 3"):
        e = parse_failure(text, CHANNELS)
        assert parse_failure(e.text, CHANNELS) == e  # the text reads back as the same expression
    assert parse_failure(f"({A} or {B}) and {C}", CHANNELS).text == f"({A} or peak_tau[1] > 60) and {C}"


@pytest.mark.parametrize(
    "text",
    [
        "rms_total_late > 1e-3",
        "rms_z1_late[theta2] > 1e-4",
        "rms_z1_late[2] >= 1e-4",
        "  chattering<0.5 ",
        "peak_tau > 60",
        "settling_time <= 1.5",
    ],
)
def test_a_single_comparison_is_the_failure_spec_of_before(text):
    assert type(parse_failure(text)) is FailureSpec
    assert parse_failure(text) == FailureSpec.parse(text)
    assert parse_failure(text, CHANNELS) == FailureSpec.parse(text, channels=CHANNELS)


@pytest.mark.parametrize(
    "text",
    [
        "",
        "nope > 1",
        "rms_tau >> 1",
        "rms_tau[] > 1",
        "rms_tau > x",
        "rms_total[0] > 1",
        "rms_tau[theta9] > 1",
        "rms_tau > 1 2",
    ],
)
def test_a_single_comparison_is_refused_word_for_word_as_before(text):
    with pytest.raises(ValueError) as old:
        FailureSpec.parse(text, channels=CHANNELS)
    with pytest.raises(ValueError) as new:
        parse_failure(text, CHANNELS)
    assert str(new.value) == str(old.value)


@pytest.mark.parametrize(
    ("text", "says"),
    [
        (f"{A} or", "expected a comparison or '(', got the end at position 21, after 'rms_total_late > 1 or'"),
        (f"or {A}", "expected a comparison or '(', got 'or' at position 0"),
        (f"{A} and and {B}", "expected a comparison or '(', got 'and' at position 23"),
        (f"{A} or ({B}", "expected ')' to close the '(' at position 22, got the end at position 44"),
        (f"{A}) or {B}", "expected 'and', 'or' or the end, got ')' at position 18"),
        (f"({A}) {B}", "expected 'and', 'or' or the end, got 'peak_tau[theta1] > 60' at position 21"),
        ("()", "expected a comparison or '(', got ')' at position 1"),
        (f"{A} or rms_tau >> 2", "comparison 'rms_tau >> 2' at position 22: bad operator '>>'"),
        (f"{A} or nope > 2", "comparison 'nope > 2' at position 22: unknown metric 'nope'"),
        (f"{A} or peak_tau[theta9] > 2", "comparison 'peak_tau[theta9] > 2' at position 22: unknown channel 'theta9'"),
        (f"{A} or peak_tau[7] > 2", "comparison 'peak_tau[7] > 2' at position 22: channel index 7 out of range"),
        (f"{A} and rms_total[x] > 2", "comparison 'rms_total[x] > 2' at position 23: 'rms_total' is one value"),
        (f"{A} or peak_tau > x", "comparison 'peak_tau > x' at position 22: threshold 'x' is not a number"),
    ],
)
def test_errors_are_one_line_naming_the_spec_and_the_position(text, says):
    with pytest.raises(ValueError) as e:
        parse_failure(text, CHANNELS)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(f"failure spec {text!r}: ")
    assert says in msg


def test_an_expression_needs_two_terms_and_a_known_operator():
    with pytest.raises(ValueError, match="needs two or more terms"):
        FailureExpr("or", (spec(A),))
    with pytest.raises(ValueError, match="op must be one of and, or"):
        FailureExpr("xor", (spec(A), spec(B)))


# --------------------------------------------------------------------------- masks


def truth_table_metrics():
    """8 samples, one per (A, B, C) in {False, True}^3; C is 'rms_tau > 5' on any channel (here theta2)."""
    rows = np.array(list(itertools.product((False, True), repeat=3)))
    n = len(rows)
    peak = np.full((n, 3), 10.0)
    peak[:, 1] = np.where(rows[:, 1], 70.0, 50.0)
    peak[:, 0] = 100.0  # another channel above 60: not the channel the spec names
    rms_tau = np.full((n, 3), 1.0)
    rms_tau[:, 2] = np.where(rows[:, 2], 6.0, 4.0)
    m = {
        "rms_total_late": np.where(rows[:, 0], 2.0, 0.5),
        "peak_tau": peak,
        "rms_tau": rms_tau,
        "status": np.zeros(n, np.int8),
    }
    return rows, m


@pytest.mark.parametrize(
    ("text", "truth"),
    [
        (f"{A} or {B}", lambda a, b, c: a | b),
        (f"{A} and {B}", lambda a, b, c: a & b),
        (f"{A} or {B} and {C}", lambda a, b, c: a | (b & c)),
        (f"({A} or {B}) and {C}", lambda a, b, c: (a | b) & c),
        (f"{A} and ({B} or {C})", lambda a, b, c: a & (b | c)),
        (f"{A} and {B} and {C}", lambda a, b, c: a & b & c),
        (f"{A} or {B} or {C}", lambda a, b, c: a | b | c),
    ],
)
def test_masks_follow_the_truth_tables(text, truth):
    rows, m = truth_table_metrics()
    expected = truth(rows[:, 0], rows[:, 1], rows[:, 2])
    for parsed in (parse_failure(text, CHANNELS), parse_failure(text)):  # resolved now, or when evaluated
        got = failure_mask(parsed, m, CHANNELS)
        assert got.dtype == bool and got.shape == (8,)
        np.testing.assert_array_equal(got, expected)
    est = failure_probability(m, text, channels=CHANNELS)
    assert est.k == int(expected.sum()) and est.n == 8


def test_a_non_finite_metric_fails_its_comparison_and_a_diverged_sample_fails_whatever_the_spec():
    rows, m = truth_table_metrics()
    m["rms_total_late"] = m["rms_total_late"].copy()
    m["rms_total_late"][[0, 1]] = [np.nan, np.inf]  # A counts as failing there (rows 0, 1 have b = False)
    and_ = failure_mask(parse_failure(f"{A} and {B}", CHANNELS), m, CHANNELS)
    assert not and_[0] and not and_[1]  # A fails but B does not
    m["peak_tau"] = m["peak_tau"].copy()
    m["peak_tau"][0, 1] = np.nan  # and now B too: the sample fails "A and B"
    and_ = failure_mask(parse_failure(f"{A} and {B}", CHANNELS), m, CHANNELS)
    assert and_[0] and not and_[1]
    or_ = failure_mask(parse_failure(f"{A} or {B}", CHANNELS), m, CHANNELS)
    assert or_[0] and or_[1]
    # a diverged / non-finite sample fails whatever its metrics say
    _, m = truth_table_metrics()
    m["status"] = m["status"].copy()
    m["status"][[0, 2, 4]] = [Status.DIVERGED, Status.NON_FINITE, Status.SATURATED]
    all3 = failure_mask(parse_failure(f"{A} and {B} and {C}", CHANNELS), m, CHANNELS)
    np.testing.assert_array_equal(np.flatnonzero(all3), [0, 2, 7])  # 4 only saturated: not a failure


def failure_mask_before(spec: FailureSpec, metrics, channels=None):
    """`failure_mask` as it was before compound specs (a copy, the reference of the bitwise check)."""
    v = np.asarray(metrics[spec.metric], dtype=float)
    if v.ndim == 2:
        resolved = spec.resolve(channels, v.shape[1])
        if resolved.channel is not None:
            v = v[:, resolved.channel]
    cond = spec.holds(v) | ~np.isfinite(v)
    if cond.ndim == 2:
        cond = cond.any(axis=1)
    if "status" in metrics:
        s = np.asarray(metrics["status"]).reshape(-1)
        cond = cond | (s == Status.DIVERGED) | (s == Status.NON_FINITE)
    return cond


@pytest.mark.parametrize(
    "text",
    [
        "rms_total_late > 0.5",
        "rms_z1_late[theta2] > 0.5",
        "rms_z1_late[1] <= 0.3",
        "rms_z1_late > 0.9",
        "rms_z1_late < 0.1",
        "settling_time >= 0.7",
        "(rms_total_late > 0.5)",
    ],
)
def test_a_single_comparison_gives_bitwise_the_mask_and_probability_of_before(text):
    rng = np.random.default_rng(0)
    n = 500
    status = rng.choice([0, 0, 0, 1, 2, 3], size=n).astype(np.int8)
    m = {
        "rms_total_late": rng.uniform(size=n),
        "rms_z1_late": rng.uniform(size=(n, 3)),
        "settling_time": rng.uniform(size=n),
        "status": status,
    }
    for k in ("rms_total_late", "settling_time"):
        m[k][rng.choice(n, 20)] = np.nan
    m["rms_z1_late"][rng.choice(n, 20), rng.choice(3, 20)] = np.inf
    old_spec = FailureSpec.parse(text.strip("()"))
    new = failure_mask(parse_failure(text, CHANNELS), m, CHANNELS)
    old = failure_mask_before(old_spec, m, CHANNELS)
    assert new.dtype == old.dtype and np.array_equal(new, old)
    assert failure_probability(m, text, channels=CHANNELS) == failure_probability(m, old_spec, channels=CHANNELS)


# --------------------------------------------------------------------------- the surrogate


def test_surrogate_is_the_max_over_or_and_the_min_over_and():
    m = {
        "rms_total_late": np.array(3.0),
        "peak_tau": np.array([0.0, 30.0, 0.0]),
        "rms_tau": np.array([1.0, 2.0, 10.0]),
        "settling_time": np.array(0.25),
    }
    ra, rb, rc = 3.0 / 1.0, 30.0 / 60.0, 10.0 / 5.0  # a per-channel metric without a channel: its worst channel
    rd = 1 + (0.5 - 0.25) / 0.5  # "<": the margin 1 + (t − x)/|t|
    cases = {
        f"{A} or {B}": max(ra, rb),
        f"{A} and {B}": min(ra, rb),
        f"{A} or {B} and {C}": max(ra, min(rb, rc)),
        f"({A} or {B}) and {C}": min(max(ra, rb), rc),
        f"{B} and settling_time < 0.5": min(rb, rd),
        A: ra,
        B: rb,
        C: rc,
        "settling_time < 0.5": rd,
    }
    for text, want in cases.items():
        parsed = parse_failure(text, CHANNELS)
        assert float(failure_surrogate(parsed, m)) == pytest.approx(want, rel=1e-15)
        target = Target.of("failure", CHANNELS, text)
        assert float(target.value({k: jnp.asarray(v) for k, v in m.items()})) == pytest.approx(want, rel=1e-15)
    with pytest.raises(ValueError, match="resolve the channel name"):
        failure_surrogate(parse_failure(f"{A} or {B}"), m)


def test_single_comparison_targets_keep_their_metric_and_value():
    t = Target.of("failure", CHANNELS, "rms_z1_late[theta2] > 1e-4")
    assert (t.metric, t.channel) == ("rms_z1_late", 2) and type(t.failure) is FailureSpec
    x = np.array([[1e-5, 2e-5, 3e-4], [1.0, 2.0, 3.0]])
    assert np.array_equal(np.asarray(t.value({"rms_z1_late": x})), x[:, 2] / 1e-4)  # bitwise as before
    t = Target.of("failure", CHANNELS, "rms_z1_late > 1e-4")  # any channel: the largest
    assert np.array_equal(np.asarray(t.value({"rms_z1_late": x})), np.max(x, axis=-1) / 1e-4)
    t = Target.of("failure", CHANNELS, "rms_z1_late < 1e-4")  # "<" on any channel: the smallest decides
    np.testing.assert_allclose(np.asarray(t.value({"rms_z1_late": x})), 2 - np.min(x, axis=-1) / 1e-4, rtol=1e-15)
    c = Target.of("failure", CHANNELS, f"{A} or {B}")
    assert (c.metric, c.channel) == ("failure", None) and isinstance(c.failure, FailureExpr)
    m = Target.of("peak_tau[theta1]", CHANNELS, f"{A} or {B}")
    assert (m.metric, m.channel, m.failure) == ("peak_tau", 1, None)


@pytest.mark.parametrize(
    "text",
    [
        f"{A} or {B}",
        f"{A} and {B}",
        f"{A} or {B} and settling_time < 0.5",
        f"({A} or {B}) and settling_time <= 0.5",
        f"rms_tau >= 5 and ({A} or settling_time < 0.5)",
        "rms_tau >= 5 or settling_time <= 0.5",
        A,
        "settling_time < 0.5",
        "rms_tau > 5",
        "rms_tau < 5",
    ],
)
def test_surrogate_is_above_one_exactly_where_the_spec_fails(text):
    # a grid through every threshold (exactly on it included), finite and positive metric values
    g = np.array([0.1, 0.25, 0.4, 0.5, 0.7, 1.0, 1.3, 4.0, 5.0, 6.0, 59.0, 60.0, 61.0])
    a, b, c, d = (x.ravel() for x in np.meshgrid(g, g, g, g, indexing="ij"))
    rms_tau = np.stack([0.5 * c, c, 0.8 * c], -1)  # any channel: the largest (c) for ">", the smallest for "<"
    m = {
        "rms_total_late": a,
        "peak_tau": np.stack([d, b, d], -1),
        "rms_tau": rms_tau,
        "settling_time": d,
        "status": np.zeros(a.size, np.int8),
    }
    parsed = parse_failure(text, CHANNELS)
    fails = failure_mask(parsed, m, CHANNELS)
    assert 0 < fails.sum() < fails.size
    s = failure_surrogate(parsed, m)
    strict = {c.op in (">", "<") for c in parsed.comparisons}
    if strict == {True}:
        np.testing.assert_array_equal(s > 1, fails)
    elif strict == {False}:  # a non-strict comparison fails on its threshold, where its ratio is exactly 1
        np.testing.assert_array_equal(s >= 1, fails)
    # mixed: exact wherever no comparison sits on its threshold
    off = ~np.logical_or.reduce([failure_surrogate(c, m) == 1 for c in parsed.comparisons])
    assert off.sum() > fails.size // 2
    np.testing.assert_array_equal((s > 1)[off], fails[off])
    jm = {k: jnp.asarray(v) for k, v in m.items()}  # the search's jnp path: the same values, to rounding
    np.testing.assert_allclose(np.asarray(Target.of("failure", CHANNELS, text).value(jm)), s, rtol=1e-14)


def test_the_gradient_of_the_surrogate_follows_the_deciding_branch():
    t = Target.of("failure", CHANNELS, f"{A} or {B}")

    def f(x):
        return t.value({"rms_total_late": x[0], "peak_tau": jnp.stack([0.0, x[1], 0.0])})

    np.testing.assert_allclose(jax.grad(f)(jnp.array([3.0, 30.0])), [1.0, 0.0])  # A decides: d(x/1)/dx
    np.testing.assert_allclose(jax.grad(f)(jnp.array([0.5, 120.0])), [0.0, 1 / 60])  # B decides
    t = Target.of("failure", CHANNELS, f"{A} and {B}")
    np.testing.assert_allclose(jax.grad(f)(jnp.array([3.0, 30.0])), [0.0, 1 / 60])  # the and's min: B


# --------------------------------------------------------------------------- config and reports


def test_config_validation_of_a_compound_mc_failure():
    text = "rms_z1_late[theta2] > 1e-4 or peak_tau[theta1] > 60"
    assert validate({"mc": {"failure": text}})["mc"]["failure"] == text
    validate({"mc": {"failure": f"({A} or {B}) AND {C}"}})
    for bad, says in [
        (f"{A} or", "position 21"),
        (f"{A} or peak_tau[theta9] > 60", "unknown channel 'theta9'"),
        (f"{A} or (rms_z1 > 1 and rms_base_error_late > 0.01)", "'rms_base_error_late' needs a model with a pose"),
    ]:
        with pytest.raises(ConfigError, match=r"^mc\.failure: ") as e:
            validate({"mc": {"failure": bad}})
        assert says in str(e.value) and "\n" not in str(e.value)


def test_reports_draw_one_threshold_per_comparison_on_its_metric():
    text = "rms_z1_late[theta2] > 1e-4 or peak_tau[theta1] > 60 and rms_z1_late[2] > 1"
    spec = RunSpec.from_config(validate({"mc": {"failure": text}}))
    info = ChannelInfo.of(spec.model)
    assert list(info.names) == CHANNELS
    # of two comparisons on one metric the first one's threshold is drawn
    drawn = failure_threshold(spec.config, info)
    assert {k: c.threshold for k, c in drawn.items()} == {"rms_z1_late[theta2]": 1e-4, "peak_tau[theta1]": 60.0}
    assert {c.op for c in drawn.values()} == {">"}
    single = RunSpec.from_config(validate({"mc": {"failure": "rms_z1_late[theta2] > 1e-4"}}))
    assert {k: c.threshold for k, c in failure_threshold(single.config, info).items()} == {"rms_z1_late[theta2]": 1e-4}


# --------------------------------------------------------------------------- end to end

Z, P = "rms_z1_late[theta2] > 1e-2", "peak_tau[theta1] > 51.5"
RAW = {
    "run": {"name": "compound", "seed": 3},
    "simulation": {"horizon": 0.2, "transient": 0.1},
    "mc": {"samples": 24, "chunk_size": 24, "observers": ["ndo", "none"], "failure": f"{Z} or {P}"},
    "uncertainty": {"params": {"m2": {"dist": "uniform", "rel": 0.3}}, "payload": [0.0, 1.0]},
}


@pytest.fixture(scope="module")
def mc(tmp_path_factory):
    return mmjax.monte_carlo(RAW, out=tmp_path_factory.mktemp("compound"), progress=False, report=True)


def test_monte_carlo_p_failure_of_or_is_the_union_of_the_stored_metrics(mc):
    assert mc.complete and mc.config.mc.failure == f"{Z} or {P}"
    for v in ("ndo", "none"):
        m = mc.metrics[v]
        z, p, s = m["rms_z1_late"][:, 2], m["peak_tau"][:, 1], m["status"]
        by_hand = (~(z <= 1e-2)) | (~(p <= 51.5)) | (s == Status.DIVERGED) | (s == Status.NON_FINITE)
        est = mc.failure[v]
        assert (est.k, est.n) == (int(by_hand.sum()), 24) and est.p_hat == by_hand.mean()
        if v == "ndo":  # neither comparison alone holds the union (thresholds inside both distributions)
            assert int((z > 1e-2).sum()) < est.k and int((p > 51.5).sum()) < est.k < 24
    # the report drew the histograms, one threshold per comparison on its own metric
    assert {"hist_rms_z1_late.png", "hist_peak_tau.png"} <= {Path(f).name for f in mc.figures}
    assert f"P({Z} or {P})" in mc.summary()


def test_compare_and_the_histogram_take_a_compound_spec(mc, tmp_path):
    res = mmjax.compare(mc.path, out=tmp_path / "cmp")
    assert all(p.parent == tmp_path / "cmp" for p in res.files)  # out is where a results file's comparison goes
    for given, message in ((dict(samples=8), "samples"), (dict(overrides={"mc.samples": 8}), "overrides")):
        with pytest.raises(
            mmjax.ConfigError, match=rf"compare: {message} \(--\w+\) applies when compare runs a config"
        ):
            mmjax.compare(mc.path, **given)
    names = {p.name for p in res.files}
    assert {"compare_hist_1.png", "compare_hist_2.png", "compare_exceedance_1.png", "compare_exceedance_2.png"} <= names
    ref = res.comparison.reference
    np.testing.assert_array_equal(ref.fail, failure_mask(parse_failure(RAW["mc"]["failure"]), ref.metrics, CHANNELS))
    ax = Figure().subplots()
    assert mc.histogram("peak_tau", ax=ax, channel="theta1") is ax
    assert [line.get_xdata()[0] for line in ax.get_lines()] == [51.5]  # its comparison's threshold, dashed
    ax = mc.histogram("rms_z1_late", ax=Figure().subplots(), channel="theta2")
    assert [line.get_xdata()[0] for line in ax.get_lines()] == [1e-2]
    ax = mc.histogram("rms_z1_late", ax=Figure().subplots(), channel="theta1")
    assert ax.get_lines() == []  # no comparison on that channel: no threshold
    fig = mc.histogram("peak_tau")  # the report's figure: panels per channel
    xs = [line.get_xdata()[0] for a in fig.axes for line in a.get_lines()]
    assert 51.5 in xs


def test_worst_case_maximizes_the_surrogate_of_a_compound_spec(tmp_path):
    failure = "rms_tau[theta1] > 40 and peak_tau[theta1] > 50 or rms_z1_late[theta2] > 1e-2"
    raw = {
        "run": {"name": "worst_compound"},
        "simulation": {"horizon": 0.5, "transient": 0.25},
        "output": {"record_every": 10},
        "mc": {"samples": 16, "chunk_size": 8, "observers": ["ndo"], "failure": failure},
        "uncertainty": {"payload": [0.0, 1.0]},
        "worst": {
            "metric": "failure",
            "starts": 2,
            "corner_starts": 0,
            "sobol_starts": 1,
            "steps": 4,
            "steps_per_call": 2,
            "learning_rate": 0.2,
            "polish_steps": 2,
            "baseline": False,
        },
    }
    res = mmjax.worst_case(raw, out=tmp_path, progress=False, report=False)
    m = res.data.worst["metrics"]  # the worst point re-evaluated with the configured law
    want = max(min(m["rms_tau"][1] / 40, m["peak_tau"][1] / 50), m["rms_z1_late"][2] / 1e-2)
    assert res.value == pytest.approx(want, rel=1e-12)
    assert np.all(np.isfinite(res.data.history["value"]))
