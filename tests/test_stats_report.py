"""Batch statistics (`mmjax.analysis`) and report figures/tables (`mmjax.reports`)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from mmjax.analysis.failure import failure_mask, failure_probability, worst_sample
from mmjax.analysis.statistics import batch_statistics, result_counts, summarize
from mmjax.domain.catalog import METRIC_INFO, PER_CHANNEL_METRICS, STATISTICS, metric_units
from mmjax.domain.specs import FailureSpec
from mmjax.reports.histograms import (
    CSV_COLUMNS,
    ROW_HEIGHT,
    _bin_edges,
    percentile_layout,
    percentile_table_markdown,
    robustness_histograms,
    write_percentile_tables,
)

CH = ("x", "theta1", "theta2")


def _by_label(rows):
    return {r.label: r for r in rows}


def test_per_channel_set_matches_metric_info():
    assert PER_CHANNEL_METRICS <= set(METRIC_INFO)
    for name in PER_CHANNEL_METRICS:
        assert "per channel" in METRIC_INFO[name][1]


def test_summarize_against_numpy():
    x = np.arange(101.0)  # percentiles of arange(101) are the percentages themselves
    rng = np.random.default_rng(1)
    y = rng.lognormal(size=(500, 3))
    rows = _by_label(summarize({"rms_total": x, "rms_z1": y}, channels=CH))
    r = rows["rms_total"]
    assert (r.p50, r.p90, r.p95, r.p99, r.max) == (50.0, 90.0, 95.0, 99.0, 100.0)
    assert r.mean == pytest.approx(50.0)
    assert r.std == pytest.approx(np.std(x, ddof=1))
    assert r.worst_index == 100 and r.n_finite == 101 and r.n_nonfinite == 0
    assert set(rows) == {"rms_total", "rms_z1[x]", "rms_z1[theta1]", "rms_z1[theta2]"}
    for j, c in enumerate(CH):
        r = rows[f"rms_z1[{c}]"]
        assert r.channel == c and r.channel_index == j
        np.testing.assert_allclose([r.p50, r.p90, r.p95, r.p99], np.percentile(y[:, j], [50, 90, 95, 99]))
        assert r.mean == pytest.approx(y[:, j].mean())
        assert r.max == y[:, j].max() and r.worst_index == int(np.argmax(y[:, j]))


def test_summarize_skips_status_and_default_channel_names():
    m = {"rms_z1": np.ones((4, 2)), "status": np.zeros(4, int), "fail_time": np.full(4, np.nan)}
    labels = [r.label for r in summarize(m)]
    assert labels == ["rms_z1[0]", "rms_z1[1]"]
    with pytest.raises(ValueError, match="3 channel names"):
        summarize(m, channels=CH)


def test_non_finite_values_excluded_and_counted():
    x = np.array([1.0, np.nan, 3.0, np.inf, 2.0, -np.inf])
    (r,) = summarize({"rms_total": x})
    assert r.n_finite == 3 and r.n_nonfinite == 3
    assert r.max == 3.0 and r.worst_index == 2 and r.mean == pytest.approx(2.0)
    assert r.p50 == 2.0
    (r,) = summarize({"rms_total": np.full(3, np.nan)})
    assert r.n_finite == 0 and np.isnan(r.mean) and r.worst_index == -1


def test_result_counts():
    c = result_counts(np.array([0, 0, 1, 3, 2, 0, 1]))
    assert c == {"ok": 3, "diverged": 2, "non_finite": 1, "saturated": 1}
    assert result_counts(np.array([0, 7]))["code_7"] == 1


def test_clopper_pearson_known_values():
    m = {"rms_total": np.zeros(10)}
    k, n, p, lo, hi = failure_probability(m, "rms_total > 1")
    assert (k, n, p, lo) == (0, 10, 0.0, 0.0)
    assert hi == pytest.approx(1 - 0.025**0.1, abs=1e-9)  # 0.3085
    assert hi == pytest.approx(0.3085, abs=1e-4)
    m = {"rms_total": np.r_[np.zeros(5), np.ones(5)]}
    est = failure_probability(m, "rms_total >= 1")
    assert est.k == 5 and est.p_hat == 0.5
    assert est.lo == pytest.approx(0.187086, abs=1e-5)
    assert est.hi == pytest.approx(0.812914, abs=1e-5)
    wider = failure_probability(m, "rms_total >= 1", confidence=0.99)
    assert wider.lo < est.lo and wider.hi > est.hi


def test_spec_parsing():
    s = FailureSpec.parse("rms_total > 1e-3")
    assert (s.metric, s.channel, s.op, s.threshold) == ("rms_total", None, ">", 1e-3)
    s = FailureSpec.parse("  rms_z1_late[theta2]>=1e-4 ")
    assert (s.metric, s.channel, s.op, s.threshold) == ("rms_z1_late", "theta2", ">=", 1e-4)
    assert FailureSpec.parse("peak_tau[0] < 300").channel == 0
    assert FailureSpec.parse("rms_z1_late[theta2] > 1e-4", channels=CH).channel == 2
    assert FailureSpec.parse(str(s)) == s


@pytest.mark.parametrize(
    "text, match",
    [
        ("rms_totl > 1", r"unknown metric 'rms_totl'.*allowed: rms_z1, "),
        ("status > 0", "unknown metric 'status'"),
        ("rms_total => 1", r"bad operator '=>'.*allowed: > >= < <="),
        ("rms_total == 1", "bad operator '=='"),
        ("rms_total > abc", "threshold 'abc' is not a number"),
        ("rms_total 1e-3", "cannot parse"),
        ("rms_total[x] > 1", "takes no \\[channel\\]"),
        ("rms_z1[] > 1", "empty \\[channel\\]"),
        ("rms_z1[-1] > 1", "bad channel '-1'"),
        ("rms_z1[theta9] > 1", "unknown channel 'theta9'; allowed: x, theta1, theta2"),
        ("rms_z1[3] > 1", "channel index 3 out of range"),
    ],
)
def test_spec_errors(text, match):
    with pytest.raises(ValueError, match=match) as e:
        FailureSpec.parse(text, channels=CH)
    assert repr(text) in str(e.value) or text in str(e.value)


def test_channel_name_without_names_and_index_range_at_evaluation():
    m = {"rms_z1": np.zeros((5, 3))}
    with pytest.raises(ValueError, match="needs the channel names"):
        failure_probability(m, "rms_z1[theta2] > 1")
    with pytest.raises(ValueError, match="index 0..2"):
        failure_probability(m, "rms_z1[5] > 1")


def test_failure_mask_channels_status_and_non_finite():
    z = np.zeros((6, 3))
    z[0, 2] = 1.0  # sample 0 fails on theta2
    z[1, 0] = 1.0  # sample 1 fails on x only
    z[2, 1] = np.nan  # sample 2: non-finite metric value is a failure
    status = np.array([0, 0, 0, 1, 2, 3])  # 3 diverged, 4 non-finite: always failures
    m = {"rms_z1_late": z, "status": status}
    spec = FailureSpec.parse("rms_z1_late[theta2] > 0.5")
    np.testing.assert_array_equal(failure_mask(spec, m, CH), [1, 0, 0, 1, 1, 0])
    np.testing.assert_array_equal(failure_mask(FailureSpec.parse("rms_z1_late > 0.5"), m), [1, 1, 1, 1, 1, 0])
    k, n, p, lo, hi = failure_probability(m, "rms_z1_late[2] > 0.5")
    assert (k, n, p) == (3, 6, 0.5) and lo < 0.5 < hi
    # a diverged sample fails even when its metric looks fine
    m2 = {"rms_total": np.zeros(4), "status": np.array([0, 1, 0, 0])}
    assert failure_probability(m2, "rms_total > 1").k == 1


def test_worst_sample():
    z = np.array([[0.0, 1.0, 0.0], [5.0, 0.0, np.inf], [0.0, 2.0, 0.0]])
    m = {"peak_tau": z, "rms_total": np.array([1.0, np.nan, 0.5])}
    assert worst_sample(m, "peak_tau", "theta1", channels=CH) == 2
    assert worst_sample(m, "peak_tau", 0) == 1
    assert worst_sample(m, "peak_tau") == 1  # over all channels, finite values only
    assert worst_sample(m, "peak_tau", 2) == 0  # inf is skipped; ties: first
    assert worst_sample(m, "rms_total") == 0
    with pytest.raises(ValueError, match="unknown channel"):
        worst_sample(m, "peak_tau", "nope", channels=CH)


def test_metric_units():
    u = metric_units(("m", "rad", "rad"), ("N", "N·m", "N·m"))
    assert u["rms_z1"] == ("m", "rad", "rad") and u["peak_tau"][1] == "N·m"
    assert u["rms_total"] == "m, rad" and u["settling_time"] == "s"
    assert u["saturation_fraction"] == ""


def _runs(n=400, seed=0):
    rng = np.random.default_rng(seed)

    def one(scale):
        return {
            "rms_z1_late": rng.lognormal(np.log(scale), 1.0, (n, 3)),  # spans > 2 decades
            "peak_tau": rng.normal(200.0, 20.0, (n, 3)),  # linear
            "rms_total": rng.lognormal(np.log(scale), 0.3, n),
            "settling_time": rng.uniform(0.5, 3.0, n),  # linear
            "status": np.zeros(n, int),
        }

    return {"SMC + NDO": one(1e-5), "SMC alone": one(3e-3)}


def test_histograms_write_pngs(tmp_path):
    import matplotlib.image as mpimg

    runs = _runs()
    units = metric_units(("m", "rad", "rad"), ("N", "N·m", "N·m"))
    paths = robustness_histograms(
        runs,
        tmp_path,
        metric_names=["rms_z1_late", "settling_time"],
        channels=CH,
        thresholds={"settling_time": 2.0, "rms_z1_late[theta2]": 1e-4},
        units=units,
    )
    assert [p.name for p in paths] == ["hist_rms_z1_late.png", "hist_settling_time.png"]
    for p in paths:
        assert p.exists() and p.stat().st_size > 20_000
    h, w = mpimg.imread(paths[0]).shape[:2]  # three panels at dpi 130: a histogram and its two-row table each
    assert w == 1300 and 130 * 3 * ROW_HEIGHT < h < 130 * 3 * (ROW_HEIGHT + 1.5)


def test_histogram_log_and_linear_axes(tmp_path, monkeypatch):
    import matplotlib.figure

    scales = {}
    orig = matplotlib.figure.Figure.savefig

    def spy(self, fname, *a, **k):
        scales[str(fname)] = [ax.get_xscale() for ax in self.axes if ax.axison]
        return orig(self, fname, *a, **k)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    runs = _runs(n=200)
    # unequal batch sizes, non-positive and non-finite values must not break the figure
    runs["SMC alone"]["rms_total"] = np.r_[runs["SMC alone"]["rms_total"][:150], 0.0, np.nan]
    paths = robustness_histograms(runs, tmp_path, ["rms_total", "settling_time"])
    assert scales[str(paths[0])] == ["log"]
    assert scales[str(paths[1])] == ["linear"]
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_percentile_table_shows_p_failure_for_either_comparison():
    from matplotlib.figure import Figure

    v = np.r_[np.linspace(-0.004, 0.0006, 98), np.nan, 0.0]  # robustness: 98 + 1 NaN fail "< 0", 0 passes
    fig = Figure()
    for spec, n_fail, head in (
        (FailureSpec("robustness", "<", 0.0), int(np.sum(v[:98] < 0)) + 1, "P(< 0)"),
        (FailureSpec("robustness", ">", 0.0), int(np.sum(v[:98] > 0)) + 1, "P(> 0)"),
        (0.0, int(np.sum(v[:98] > 0)) + 1, "P(> 0)"),  # a bare number fails above it
    ):
        layout = percentile_layout(fig, {"a": v}, spec, 20.0)
        col = layout.header.index(head)
        assert layout.rows[0][col] == f"{n_fail:.3g} %"  # 100 values: the count is the percentage
    assert _bin_edges([v], 10)[1] is False  # a signed metric never gets a log axis (its failures are < 0)


def test_markdown_and_csv_tables_parse_back(tmp_path):
    runs = _runs(n=300)
    runs["SMC alone"]["rms_total"][7] = np.nan
    units = metric_units(("m", "rad", "rad"), ("N", "N·m", "N·m"))
    md_path, csv_path = write_percentile_tables(runs, tmp_path, channels=CH, units=units)
    assert md_path.name == "percentiles.md" and csv_path.name == "percentiles.csv"

    with csv_path.open(encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == CSV_COLUMNS
    assert len(rows) == 2 * 8  # two runs x (3 + 3 + 1 + 1) rows
    by_key = {(r["run"], r["metric"], r["channel"]): r for r in rows}
    r = by_key[("SMC alone", "rms_z1_late", "theta2")]
    x = runs["SMC alone"]["rms_z1_late"][:, 2]
    assert r["unit"] == "rad"
    assert float(r["p95"]) == np.percentile(x, 95)  # full precision
    assert float(r["max"]) == x.max() and int(r["worst_index"]) == int(np.argmax(x))
    r = by_key[("SMC alone", "rms_total", "")]
    assert int(r["n_finite"]) == 299 and int(r["n_nonfinite"]) == 1
    assert float(r["mean"]) == pytest.approx(np.nanmean(runs["SMC alone"]["rms_total"]))

    md = percentile_table_markdown(runs, channels=CH, units=units)
    assert md in md_path.read_text(encoding="utf-8")
    assert "## Result codes" in md_path.read_text(encoding="utf-8")
    lines = [ln for ln in md.strip().splitlines()]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert tuple(header) == CSV_COLUMNS
    body = [dict(zip(header, [c.strip() for c in ln.strip("|").split("|")], strict=True)) for ln in lines[2:]]
    assert len(body) == len(rows)
    for b in body:
        ref = by_key[(b["run"], b["metric"], b["channel"])]
        for col in ("mean", "std", "p50", "p90", "p95", "p99", "max"):
            assert float(b[col]) == pytest.approx(float(ref[col]), rel=1e-3)
        assert b["worst_index"] == ref["worst_index"] and b["unit"] == ref["unit"]


def test_batch_statistics_is_what_summaries_report():
    """One statistic for files, tables and summaries: batch_statistics row = SummaryRow field."""
    rng = np.random.default_rng(3)
    x = rng.lognormal(size=(101, 3))
    x[7, 1] = np.nan
    st = batch_statistics(x)
    assert st.shape == (len(STATISTICS), 3)
    rows = _by_label(summarize({"peak_tau": x}, CH))
    for j, ch in enumerate(CH):
        for i, name in enumerate(STATISTICS):
            # (one computation; NumPy's reduction order over a column vs a matrix differs by an ulp)
            np.testing.assert_allclose(getattr(rows[f"peak_tau[{ch}]"], name), st[i, j], rtol=1e-14)
    finite = x[:, 1][np.isfinite(x[:, 1])]
    np.testing.assert_allclose(
        st[:, 1], [finite.mean(), finite.std(ddof=1), *np.percentile(finite, [50, 90, 95, 99]), finite.max()]
    )


def test_samples_past_the_angle_step_bound_are_counted_in_the_report_section():
    """The result codes table gets a column of the samples whose max_angle_step passes ANGLE_STEP_BOUND, and
    the section a sentence with how many of them failed; runs without the metric (no angles) get neither."""
    from mmjax.domain.catalog import ANGLE_STEP_BOUND
    from mmjax.reports.montecarlo import UNRESOLVED_COLUMN, percentile_section

    b = ANGLE_STEP_BOUND
    runs = {
        "SMC + NDO": {
            "rms_total_late": np.array([1e-4, np.nan, 2e-4, np.nan]),
            "status": np.array([0, 1, 3, 2]),
            "max_angle_step": np.array([1e-3, 5.0, 1.01 * b, b]),  # at the bound exactly: resolved
        },
        "SMC alone": {"rms_total_late": np.full(4, 1e-4), "status": np.zeros(4, int), "max_angle_step": np.zeros(4)},
    }
    section = percentile_section(runs, ["rms_total_late"], None, None)
    codes = section.tables[1]
    col = codes.headers.index(UNRESOLVED_COLUMN)
    assert [row[col] for row in codes.rows] == ["2", "0"]
    assert section.text and "SMC + NDO: 2 (1 of them diverged or non-finite)" in section.text[0]
    assert f"more than {b:g} rad in a step" in section.text[0]
    bare = {k: {m: x for m, x in v.items() if m != "max_angle_step"} for k, v in runs.items()}
    section = percentile_section(bare, ["rms_total_late"], None, None)
    assert UNRESOLVED_COLUMN not in section.tables[1].headers and not section.text
