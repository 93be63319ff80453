"""Paired comparison of two variants on the same samples (analysis.compare) and its figures (reports.compare).

NumPy, SciPy and matplotlib only: no JAX is compiled here."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from scipy import stats

from mmjax.analysis import compare
from mmjax.analysis.compare import compare_tables, mcnemar_exact, paired_difference
from mmjax.analysis.failure import clopper_pearson
from mmjax.domain.specs import FailureSpec
from mmjax.reports.compare import exceedance_curves, overlaid_histograms
from mmjax.reports.histograms import histogram_figure
from mmjax.reports.style import add_caption, save_figure

DATA = Path(__file__).parent / "data"


def _pairs(a_only: int, b_only: int, both: int = 3, neither: int = 11):
    """Failure indicators with the given counts, shuffled."""
    fa = np.repeat([True, False, True, False], [a_only, b_only, both, neither])
    fb = np.repeat([False, True, True, False], [a_only, b_only, both, neither])
    order = np.random.default_rng(a_only + 7 * b_only).permutation(fa.size)
    return fa[order], fb[order]


# --------------------------------------------------------------------------- McNemar


@pytest.mark.parametrize("a_only, b_only", [(0, 0), (1, 0), (0, 5), (3, 7), (10, 10), (20, 4), (60, 40), (0, 30)])
def test_mcnemar_p_value_is_the_exact_binomial_test_of_the_discordant_pairs(a_only, b_only):
    r = mcnemar_exact(*_pairs(a_only, b_only))
    n = a_only + b_only
    expected = 1.0 if n == 0 else stats.binomtest(a_only, n, 0.5, alternative="two-sided").pvalue
    assert r.p_value == pytest.approx(expected, rel=1e-12, abs=1e-300)
    assert (r.a_only, r.b_only, r.both, r.neither) == (a_only, b_only, 3, 11)


def test_mcnemar_counts_on_a_hand_made_example():
    fa = np.array([True, True, False, False, True, False])
    fb = np.array([True, False, True, False, False, False])
    r = mcnemar_exact(fa, fb)
    assert (r.a_only, r.b_only, r.both, r.neither) == (2, 1, 1, 2)
    assert r.p_value == pytest.approx(1.0)  # 2·P(Bin(3, ½) ≤ 1) = 2·½ = 1


def test_mcnemar_rejects_bad_inputs():
    with pytest.raises(ValueError, match="same length"):
        mcnemar_exact(np.zeros(3, bool), np.zeros(4, bool))
    with pytest.raises(ValueError, match="boolean"):
        mcnemar_exact(np.zeros(3), np.zeros(3, bool))
    with pytest.raises(ValueError, match=r"shape \(N,\)"):
        mcnemar_exact(np.zeros((3, 2), bool), np.zeros((3, 2), bool))


# --------------------------------------------------------------------------- paired differences


def _spread(n=500, seed=1):
    rng = np.random.default_rng(seed)
    a = rng.lognormal(0.0, 1.0, n)
    return a, rng


def test_point_estimates_are_the_direct_computation_and_inside_their_intervals():
    a, rng = _spread()
    b = 0.8 * a + 0.2 * rng.standard_normal(a.size)
    r = paired_difference(a, b, percentiles=(50, 90, 99))
    assert (r.n_used, r.n_dropped, r.confidence) == (a.size, 0, 0.95)
    assert r.mean.value == pytest.approx(np.mean(b - a), rel=1e-12)
    assert list(r.percentiles) == [50, 90, 99]
    for q, est in r.percentiles.items():
        assert est.value == pytest.approx(np.percentile(b, q) - np.percentile(a, q), rel=1e-12)
    for est in (r.mean, *r.percentiles.values()):
        assert est.lo <= est.value <= est.hi
    assert paired_difference(a, b, percentiles=(50, 90, 99)) == r  # seeded: reproducible


def test_a_large_known_shift_is_found():
    a, rng = _spread()
    b = a + 1.0 + 0.3 * rng.standard_normal(a.size)
    r = paired_difference(a, b)
    assert 0.0 < r.mean.lo < 1.0 < r.mean.hi
    assert r.percentiles[50].lo > 0.0


def test_pairing_narrows_the_interval():
    # a spread widely (σ = 10), b = a + 0.1 + noise of σ = 0.01 on the same samples. The paired interval of
    # mean(b − a) is about 2·1.96·0.01/√N ≈ 1.8e-3 wide; resampling a and b independently (no pairing) gives
    # about 2·1.96·√2·10/√N ≈ 2.5. A bound of 0.01 is 5× the paired width and 1/250 of the unpaired one.
    rng = np.random.default_rng(3)
    n, n_boot = 500, 2000
    a = 10.0 * rng.standard_normal(n)
    b = a + 0.1 + 0.01 * rng.standard_normal(n)
    r = paired_difference(a, b, n_boot=n_boot)
    assert r.mean.lo < 0.1 < r.mean.hi
    assert r.mean.hi - r.mean.lo < 0.01
    assert r.percentiles[50].hi - r.percentiles[50].lo < 0.05
    ia, ib = rng.integers(0, n, (2, n_boot, n))  # the unpaired bootstrap, for comparison
    unpaired = np.percentile(b[ib].mean(1) - a[ia].mean(1), [2.5, 97.5])
    assert np.ptp(unpaired) > 100 * (r.mean.hi - r.mean.lo)


def test_rows_not_finite_in_both_are_dropped_and_counted():
    a, rng = _spread(200)
    b = a + rng.standard_normal(a.size)
    a[[3, 10, 50]] = np.nan
    b[[10, 60]] = np.inf
    r = paired_difference(a, b)
    keep = np.ones(a.size, bool)
    keep[[3, 10, 50, 60]] = False
    assert (r.n_used, r.n_dropped) == (196, 4)
    assert r.mean.value == pytest.approx(np.mean(b[keep] - a[keep]))
    assert np.isfinite([r.mean.lo, r.mean.hi]).all()
    empty = paired_difference(np.full(5, np.nan), np.ones(5))
    assert (empty.n_used, empty.n_dropped) == (0, 5) and np.isnan(empty.mean.value)


def test_chunked_bootstrap_gives_the_same_kind_of_interval(monkeypatch):
    a, rng = _spread()
    b = a + 0.5 * rng.standard_normal(a.size)
    whole = paired_difference(a, b)
    monkeypatch.setattr(compare, "BOOT_ELEMENTS", 7 * a.size + 3)  # chunks of 7 replicates
    chunked = paired_difference(a, b)
    assert chunked.mean.value == whole.mean.value
    assert chunked.mean.hi - chunked.mean.lo == pytest.approx(whole.mean.hi - whole.mean.lo, rel=0.2)


def test_paired_difference_rejects_bad_inputs():
    with pytest.raises(ValueError, match="same length"):
        paired_difference(np.ones(3), np.ones(4))
    with pytest.raises(ValueError, match="confidence"):
        paired_difference(np.ones(3), np.ones(3), confidence=1.5)


def test_compare_tables_covers_shared_metrics_per_channel_and_failures():
    rng = np.random.default_rng(5)
    n = 300
    base = rng.lognormal(0.0, 0.5, (n, 2))
    ma = {"rms_z1_late": base, "rms_total_late": base.sum(1), "status": np.zeros(n, int), "only_a": np.ones(n)}
    mb = {"rms_z1_late": 0.9 * base, "rms_total_late": 0.9 * base.sum(1), "status": np.zeros(n, int)}
    fa, fb = ma["rms_total_late"] > 3.0, mb["rms_total_late"] > 3.0
    out = compare_tables(ma, mb, fa, fb, confidence=0.9, n_boot=300, percentiles=(50, 95))
    assert set(out["differences"]) == {"rms_total_late", "rms_z1_late[0]", "rms_z1_late[1]"}
    d = out["differences"]["rms_z1_late[1]"]
    assert d.confidence == 0.9 and list(d.percentiles) == [50, 95]
    assert d.mean.value == pytest.approx(np.mean(-0.1 * base[:, 1]))
    assert out["mcnemar"] == mcnemar_exact(fa, fb)
    fail = out["failure_b"]
    assert (fail.k, fail.n, fail.p_hat) == (int(fb.sum()), n, fb.sum() / n)
    assert (fail.lo, fail.hi) == clopper_pearson(int(fb.sum()), n, 0.9)
    with pytest.raises(ValueError, match="rms_total_late"):
        compare_tables({"rms_total_late": np.ones(n)}, {"rms_total_late": np.ones(n - 1)}, fa, fb)


# --------------------------------------------------------------------------- figures


def _variants(n=400):
    rng = np.random.default_rng(2)
    z = rng.lognormal(np.log(0.02), 1.2, n)  # spans well over two decades
    return {"SMC + NDO": 0.7 * z, "SMC alone": z}


def _threshold_lines(ax, x):
    return [ln for ln in ax.lines if list(ln.get_xdata()) == [x, x]]


def test_overlaid_histograms():
    vals = _variants()
    vals["SMC alone"][:3] = np.nan
    fig = overlaid_histograms(vals, "rms_total_late", "m", threshold=0.1)
    assert isinstance(fig, Figure) and fig.canvas.manager is None  # not a pyplot figure
    ax, below = fig.axes  # the plot, and its legend's own axes under it
    assert len(ax.patches) == 2 * len(vals)  # a fill and an outline per variant
    assert len(_threshold_lines(ax, 0.1)) == 1
    assert ax.get_xscale() == "log" and "[m]" in ax.get_xlabel()
    legend = [t.get_text() for t in below.get_legend().get_texts()]
    assert legend == ["SMC + NDO (N=400)", "SMC alone (N=400; 3 not finite: not drawn)", "failure threshold 0.1 m"]
    lin = overlaid_histograms({"a": np.linspace(1, 2, 50), "b": np.linspace(1.5, 2.5, 50)}, "settling_time", "s")
    assert lin.axes[0].get_xscale() == "linear" and len(lin.axes[0].lines) == 0


def test_exceedance_curves():
    vals = _variants()
    fig = exceedance_curves(vals, "rms_total_late", "m", threshold=0.1)
    assert isinstance(fig, Figure) and fig.canvas.manager is None
    ax, _ = fig.axes
    assert len(ax.lines) == len(vals) + 1 and len(_threshold_lines(ax, 0.1)) == 1
    assert ax.get_yscale() == "log" and ax.get_xscale() == "log"
    marked = [c.get_offsets()[0] for c in ax.collections]
    for (k, v), line, (x, p) in zip(vals.items(), ax.lines, marked, strict=False):
        y = line.get_ydata()
        assert y[0] == 1.0 and np.all(np.diff(y) <= 0) and y[-1] == pytest.approx(1 / v.size)
        assert (x, p) == (0.1, pytest.approx(np.mean(v > 0.1)))
        assert f"{k} (N={v.size}): P(> 0.1 m) = {100 * np.mean(v > 0.1):#.3g} %" in line.get_label()
    assert len(marked) == len(vals)


def test_exceedance_curves_of_a_spec_failing_below_its_threshold():
    v = np.r_[np.linspace(-1.0, 3.0, 199), np.nan]  # robustness < 0 fails: 50 of 199 and the NaN
    fig = exceedance_curves({"a": v}, "robustness", "", threshold=FailureSpec("robustness", "<", 0.0))
    ax, _ = fig.axes
    (x, p), line = ax.collections[0].get_offsets()[0], ax.lines[0]
    n_fail = int(np.sum(v[:-1] < 0)) + 1
    assert (x, p) == (0.0, pytest.approx(n_fail / v.size))
    assert f"P(< 0) = {100 * n_fail / v.size:#.3g} %" in line.get_label()
    y = line.get_ydata()  # P(X < x) from the largest value down, the NaN below every x
    assert y[0] == 1.0 and np.all(np.diff(y) <= 0) and y[-1] == pytest.approx(1 / v.size)
    assert ax.get_ylabel() == "P(robustness < x)"


# --------------------------------------------------------------------------- figures of 2 to 10 variants

# tests/data/compare_paper_laws_64.npz: rms_total_late and rms_z1_late of the six laws of
# sweeps/compare_paper_laws.toml, `mmjax mc sweeps/compare_paper_laws.toml --samples 64
# --set simulation.horizon=0.5 --set simulation.transient=0.25` (the stored metrics, no run here)
MORE = [
    "SMC + NDO, gains tuned by tune_paper_mass20_payload_multisine (Adam, 40 steps)",
    "PD + G without NDO",
    "computed torque + NDO, ω_o = 80 rad/s",
    "super-twisting + NDO with a 2 ms control period",
]
CAPTION = (
    "model cart2link; horizon 0.5 s (shortened; the paper: 10 s); dt 1 ms; late metrics over [0.25, 0.5] s; "
    "64 samples; failure: rms_total_late > 1e-3"
)


def six_laws(n_variants: int) -> dict:
    """label -> {rms_total_late (64,), rms_z1_late (64, 3)}: the stored six laws, the first `n_variants` of them,
    or past six more with long labels (the stored ones scaled); a few diverged and infinite values."""
    d = np.load(DATA / "compare_paper_laws_64.npz")
    runs = {
        str(lab): {m: d[f"{i}/{m}"].copy() for m in ("rms_total_late", "rms_z1_late")}
        for i, lab in enumerate(d["labels"])
    }
    for j, lab in enumerate(MORE[: max(0, n_variants - 6)]):
        base = list(runs.values())[j]
        runs[lab] = {m: v * (1.3 + 0.4 * j) for m, v in base.items()}
    runs = dict(list(runs.items())[:n_variants])
    last = list(runs.values())[-1]
    last["rms_total_late"][:3] = np.nan  # diverged
    last["rms_z1_late"][:3] = np.nan
    last["rms_total_late"][3] = np.inf
    return runs


def overlapping_texts(fig) -> list[tuple[str, str]]:
    """The pairs of visible, non-empty texts of a laid-out `fig` whose rendered extents overlap, and the texts
    that reach outside the figure (paired with "the figure's edge"). Visible: drawn when the figure is drawn
    (not the labels of ticks outside the view or of an axis switched off, which exist but are not drawn)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.text import Text

    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    texts, draw = [], Text.draw

    def recorded(self, renderer):
        if self.get_visible() and self.get_text().strip():
            texts.append(self)
        return draw(self, renderer)

    Text.draw = recorded
    try:
        canvas.draw()
    finally:
        Text.draw = draw
    renderer = canvas.get_renderer()
    boxes = [(t.get_text(), t.get_window_extent(renderer)) for t in texts]
    out = [
        (a, b)
        for (a, ba), (b, bb) in itertools.combinations(boxes, 2)
        if min(ba.x1, bb.x1) - max(ba.x0, bb.x0) > 0.5 and min(ba.y1, bb.y1) - max(ba.y0, bb.y0) > 0.5
    ]
    edge = fig.bbox
    out += [
        (a, "the figure's edge")
        for a, b in boxes
        if min(b.x0 - edge.x0, b.y0 - edge.y0, edge.x1 - b.x1, edge.y1 - b.y1) < -0.5
    ]
    return out


@pytest.mark.parametrize("n_variants", [2, 6, 10])
def test_no_two_texts_of_a_comparison_figure_overlap(n_variants, tmp_path):
    """The six-law comparison (and 2 and 10 variants): the histogram with its percentile tables, the overlaid
    histograms and the exceedance curves, laid out and saved as the reports do; no two texts overlap and none
    leaves the figure. Every run is in each table, one row each."""
    runs = six_laws(n_variants)
    # six: the report's figure, a panel of the mixed-unit total and one per channel; 2 and 10: the first panel
    units = {"rms_total_late": "m, rad" if n_variants == 6 else "m", "rms_z1_late": ("m", "rad", "rad")}
    hist = histogram_figure(
        runs, "rms_total_late", ("x", "theta1", "theta2"), {"rms_total_late": 1e-3}, units=units, caption=CAPTION
    )
    panels = 4 if n_variants == 6 else 1
    values = {k: m["rms_total_late"] for k, m in runs.items()}
    figures = {
        "hist": hist,
        "compare_hist": overlaid_histograms(values, "rms_total_late", "m, rad", 1e-3),
        "compare_exceedance": exceedance_curves(values, "rms_total_late", "m, rad", 1e-3),
    }
    for name, fig in figures.items():
        if name != "hist":
            add_caption(fig, CAPTION)
        save_figure(fig, tmp_path / f"{name}_{n_variants}.png")
        assert overlapping_texts(fig) == [], name
    shown = [t.get_text().replace("\n", " ") for t in hist.findobj(lambda a: hasattr(a, "get_text"))]
    for label in runs:
        assert shown.count(label) == panels  # a row in the table of each panel
    assert shown.count("1 infinite, 3 diverged") == 1 and shown.count("3 diverged") == panels - 1


def test_the_overlap_check_finds_overlapping_texts():
    """The check itself: two texts drawn on top of each other, and one past the figure's right edge."""
    fig = Figure(figsize=(3, 2))
    fig.text(0.1, 0.5, "SMC without feedforward + NDO")
    fig.text(0.3, 0.5, "PD + G + NDO")
    fig.text(0.9, 0.1, "outside")
    fig.text(0.1, 0.2, "")  # empty, and invisible: not texts on the figure
    fig.text(0.1, 0.2, "hidden", visible=False)
    assert overlapping_texts(fig) == [
        ("SMC without feedforward + NDO", "PD + G + NDO"),
        ("outside", "the figure's edge"),
    ]
