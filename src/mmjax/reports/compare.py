"""Figures comparing variants of one metric (host side; `matplotlib.figure.Figure` objects, no pyplot).

Every function takes ``values``: variant label -> (N,) values of `metric` (e.g. ``{"SMC + NDO": v1, "SMC
alone": v2}``). Non-finite values (diverged, never settled) are not drawn but counted in the legend; at a
threshold they count as failures, as in `mmjax.analysis.failure`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from mmjax.analysis.compare import compare_tables
from mmjax.analysis.failure import clopper_pearson, failure_mask
from mmjax.config import Config
from mmjax.domain.catalog import ChannelInfo
from mmjax.domain.specs import Failure, FailureSpec, parse_failure
from mmjax.reports.document import Document, Section, Table, condition_rows, failure_table
from mmjax.reports.document import Figure as ReportFigure
from mmjax.reports.histograms import LOG_DECADES, as_comparison, failing
from mmjax.reports.style import add_caption, conditions_caption, new_figure, run_colors, save_figure, wrap_to
from mmjax.store.files import write_bytes
from mmjax.store.montecarlo import McData, read_mc

FIGSIZE = (7.0, 3.6)  # inches, and LEGEND_ROW more per legend entry (the legend is below the axes)
LEGEND_ROW = 0.17
LEGEND_SIZE = 7.5  # points


def percent(p: float) -> str:
    """A probability in percent with 3 significant digits, no trailing dot ("51.2 %", "100 %", "0.0312 %")."""
    if p == 0:
        return "0 %"
    x = 100 * p
    digits = max(0, 2 - int(np.floor(np.log10(abs(x)))))
    return f"{x:.{digits}f} %"


def _prepare(values: Mapping[str, np.ndarray]) -> tuple[dict[str, np.ndarray], np.ndarray, bool]:
    """({label: (N,) float}, every finite value, whether to use a log x axis: all positive, > LOG_DECADES)."""
    if not values:
        raise ValueError("values: expected at least one variant")
    data = {k: np.asarray(v, float).ravel() for k, v in values.items()}
    if any(v.size == 0 for v in data.values()):
        raise ValueError(f"values: every variant needs samples, got sizes { {k: v.size for k, v in data.items()} }")
    finite = np.concatenate([v[np.isfinite(v)] for v in data.values()])
    log_x = finite.size > 0 and finite.min() > 0 and np.log10(finite.max() / finite.min()) > LOG_DECADES
    return data, finite, bool(log_x)


def _label(k: str, v: np.ndarray, bad_note: str) -> str:
    bad = int(np.sum(~np.isfinite(v)))
    return f"{k} (N={v.size}" + (f"; {bad} not finite: {bad_note})" if bad else ")")


def _xlabel(metric: str, unit: str) -> str:
    return f"{metric} [{unit}]" if unit else metric


def _threshold_line(ax, threshold: float | None, unit: str) -> None:
    if threshold is not None:
        ax.axvline(threshold, color="k", ls="--", lw=1.2, label=f"failure threshold {threshold:g} {unit}".rstrip())


def overlaid_histograms(
    values: Mapping[str, np.ndarray], metric: str, unit: str = "", threshold: float | None = None
) -> Figure:
    """One histogram per variant on common bins (log-spaced when every value is positive and they span more
    than two decades): a translucent fill and a step outline each, the threshold dashed."""
    data, finite, log_x = _prepare(values)
    n_bins = int(np.clip(np.sqrt(max(v.size for v in data.values())), 10, 60))
    if finite.size == 0 or np.ptp(finite) == 0:
        c = finite[0] if finite.size else 0.0
        edges = np.linspace(c - 0.5, c + 0.5, n_bins + 1) if c == 0 else np.linspace(0.95 * c, 1.05 * c, n_bins + 1)
    elif log_x:
        edges = np.geomspace(finite.min(), finite.max(), n_bins + 1)
    else:
        edges = np.histogram_bin_edges(finite, bins=n_bins)
    same_n = len({v.size for v in data.values()}) == 1
    fig, ax, ax_legend = _figure_with_legend(len(data) + (threshold is not None))
    for (k, v), c in zip(data.items(), run_colors(list(data)).values(), strict=True):
        shown = v[np.isfinite(v)]
        w = None if same_n else np.full(shown.size, 1.0 / v.size)
        ax.hist(shown, bins=edges, weights=w, histtype="stepfilled", color=c, alpha=0.22)
        ax.hist(shown, bins=edges, weights=w, histtype="step", color=c, lw=1.5, label=_label(k, v, "not drawn"))
    _threshold_line(ax, threshold, unit)
    if log_x:
        ax.set_xscale("log")
    ax.set_ylim(0.0, ax.get_ylim()[1] * 1.05)
    ax.set_xlabel(_xlabel(metric, unit))
    ax.set_ylabel("samples per bin" if same_n else "fraction of samples per bin")
    ax.set_title(f"{metric}: distribution per variant", fontsize=10)
    ax.grid(alpha=0.3, lw=0.5)
    _legend_below(ax, ax_legend)
    return fig


def _figure_with_legend(entries: int):
    """(figure, plot axes, legend axes below it, `LEGEND_ROW` inches per entry): a legend inside the plot
    would cover the curves of ten variants; in its own axes the layout keeps it clear of the x label."""
    fig = new_figure((FIGSIZE[0], FIGSIZE[1] + LEGEND_ROW * entries))
    ax, ax_legend = fig.subplots(2, 1, gridspec_kw=dict(height_ratios=[FIGSIZE[1], LEGEND_ROW * entries]))
    ax_legend.axis("off")
    return fig, ax, ax_legend


def _legend_below(ax, ax_legend) -> None:
    """The plot's legend in `ax_legend`, each label wrapped to the figure's width, the figure as tall as its lines."""
    fig = ax.figure
    handles, labels = ax.get_legend_handles_labels()
    labels = [wrap_to(fig, lab, fig.get_figwidth() - 1.8, LEGEND_SIZE) for lab in labels]  # axes margin, handle
    lines = sum(lab.count("\n") + 1 for lab in labels)
    fig.set_figheight(FIGSIZE[1] + LEGEND_ROW * lines)
    ax.get_gridspec().set_height_ratios([FIGSIZE[1], LEGEND_ROW * lines])
    ax_legend.legend(handles, labels, fontsize=LEGEND_SIZE, loc="upper left", frameon=False, borderaxespad=0.0)


def exceedance_curves(
    values: Mapping[str, np.ndarray], metric: str, unit: str = "", threshold: float | FailureSpec | None = None
) -> Figure:
    """The empirical exceedance P(X > x) per variant on a log y axis (log x when every value is positive
    and they span more than two decades), non-finite values counting as above every x. With `threshold` (a
    number t: failing above t, or the comparison, a `FailureSpec`): the threshold dashed, and each variant's
    P(failure) (95 % Clopper–Pearson) marked and in the legend. For a comparison that fails below its
    threshold (``robustness < 0``) the curves are the failure side, P(X < x), non-finite values below every x."""
    cmp = as_comparison(threshold)
    below = cmp is not None and cmp[0] in ("<", "<=")
    data, _, log_x = _prepare(values)
    fig, ax, ax_legend = _figure_with_legend(len(data) + (cmp is not None))
    for (k, v), c in zip(data.items(), run_colors(list(data)).values(), strict=True):
        x = np.sort(v[np.isfinite(v)])
        n_bad = v.size - x.size
        if below:  # P(X < x_i) with the non-finite values below every x, ties aside
            x = x[::-1]
            p = (n_bad + x.size - np.arange(1, x.size + 1)) / v.size
        else:
            p = (v.size - np.arange(1, x.size + 1)) / v.size  # P(X > x_i), ties aside
        keep = p > 0  # the last point (P = 0) has no place on a log axis
        label = _label(k, v, "below every x" if below else "above every x")
        if cmp is not None:
            n_fail = int(np.sum(failing(cmp, v)))  # NaN counts as a failure
            lo, hi = clopper_pearson(n_fail, v.size)
            at = f"{cmp[1]:g} {unit}".rstrip()
            label += f": P({cmp[0]} {at}) = {percent(n_fail / v.size)} (95 % CI {percent(lo)[:-2]}–{percent(hi)})"
            if n_fail:
                ax.scatter([cmp[1]], [n_fail / v.size], color=c, s=30, zorder=3, edgecolor="k", lw=0.6)
        if x.size:  # from P = 1 at the extreme value to the last level, drawn up to the other extreme
            xs, ys = np.r_[x[0], x[keep], x[-1]], np.r_[1.0, p[keep], p[keep][-1] if keep.any() else 1.0]
        else:
            xs = ys = np.array([])
        ax.step(xs, ys, where="post", color=c, lw=1.5, label=label)
    _threshold_line(ax, None if cmp is None else cmp[1], unit)
    ax.set_yscale("log")
    if log_x:
        ax.set_xscale("log")
    ax.set_xlabel(_xlabel(metric, unit))
    ax.set_ylabel(f"P({metric} < x)" if below else f"P({metric} > x)")
    ax.set_title(f"{metric}: {'failure-side distribution' if below else 'exceedance'} per variant", fontsize=10)
    ax.grid(alpha=0.3, lw=0.5, which="both")
    _legend_below(ax, ax_legend)
    return fig


# --------------------------------------------------------------------------- the comparison report

COMPARE_METRICS = ("rms_total_late", "rms_z1_late", "peak_tau", "chattering")  # the paired-difference table
SHOWN_SAMPLES = 12  # sample indices listed per cell of the "who fails where" table (all of them in the CSV)


@dataclasses.dataclass
class Run:
    """One side of a comparison: a variant of a Monte Carlo file, on the rows both sides have."""

    label: str
    path: Path
    variant: str
    metrics: dict  # name -> (N, ...) on the common rows
    fail: np.ndarray  # (N,) bool: the failure spec holds (or the sample diverged)
    failure_values: np.ndarray  # (N,) the failure spec's metric on its channel (compound: the first comparison's)


@dataclasses.dataclass
class Comparison:
    """The runs (the first is the reference), the sample indices they share, and each run's paired
    comparison with the reference (`mmjax.analysis.compare.compare_tables`)."""

    runs: list[Run]
    samples: np.ndarray
    cfg: Config
    channels: ChannelInfo
    spec: Failure  # a FailureSpec or a compound FailureExpr
    tables: dict  # label of a non-reference run -> compare_tables(...)

    @property
    def reference(self) -> Run:
        return self.runs[0]


def compare_runs(paths, variants=None, confidence: float | None = None, n_boot: int = 1000) -> Comparison:
    """Pair variants of one ``mc.h5`` (all of them, or `variants`, the first the reference) or of two
    ``mc.h5`` files (their first variant, or `variants` = one per file) on the samples they share.

    Two files must hold the same samples: every shared row's draws equal, bit for bit (the same seed and
    uncertainty); otherwise ValueError says which draw differs.
    """
    paths = [Path(p) for p in ([paths] if isinstance(paths, (str, Path)) else paths)]
    if not 1 <= len(paths) <= 2:
        raise ValueError(f"compare: give one results file (its variants) or two, got {len(paths)}")
    datas = [read_mc(p) for p in paths]
    names = [d.cfg.variant_names for d in datas]
    if len(paths) == 1:
        chosen = list(variants) if variants else names[0]
        pairs = [(0, v) for v in chosen]
    else:
        chosen = list(variants) if variants else [names[0][0], names[1][0]]
        if len(chosen) != 2:
            raise ValueError(f"--variants: with two files give one variant of each, got {chosen}")
        pairs = [(0, chosen[0]), (1, chosen[1])]
    for i, v in pairs:
        if v not in names[i]:
            raise ValueError(f"--variants: {v!r} is not a variant of {paths[i]}; allowed: {names[i]}")
    if len(pairs) < 2:
        raise ValueError(f"compare: {paths[0]} has one variant ({names[0]}); give two variants or two files")
    rows = datas[0].rows_done.copy()
    if len(datas) == 2:
        rows = check_same_samples(datas[0], datas[1], paths)
    samples = np.flatnonzero(rows)
    cfg, ch = datas[0].cfg, datas[0].channels
    spec = parse_failure(cfg.mc.failure, channels=ch.names)
    runs = []
    for i, v in pairs:
        d = datas[i]
        labels = d.cfg.variant_labels
        m = {k: x[samples] for k, x in d.metrics[v].items()}
        values = comparison_values(spec.comparisons[0], m)
        label = labels[v] if len(paths) == 1 else f"{labels[v]} ({paths[i].parent.name})"
        runs.append(Run(label, paths[i], v, m, failure_mask(spec, m, ch.names), values))
    level = confidence or cfg.mc.confidence
    keep = lambda m: {k: x for k, x in m.items() if k in COMPARE_METRICS}  # noqa: E731
    tables = {
        r.label: compare_tables(keep(runs[0].metrics), keep(r.metrics), runs[0].fail, r.fail, level, n_boot=n_boot)
        for r in runs[1:]
    }
    return Comparison(runs, samples, cfg, ch, spec, tables)


def comparison_values(c: FailureSpec, metrics: dict) -> np.ndarray:
    """(N,) the metric of one comparison (on its channel; a per-channel metric without one: its worst channel)."""
    values = metrics[c.metric] if c.channel is None else metrics[c.metric][:, c.channel]
    return np.max(values, axis=1) if values.ndim > 1 else values


def check_same_samples(a: McData, b: McData, paths) -> np.ndarray:
    """The rows done in both files, after checking their draws are equal there (ValueError otherwise)."""
    n = min(a.n_samples, b.n_samples)
    rows = a.rows_done[:n] & b.rows_done[:n]
    if not rows.any():
        raise ValueError(f"compare: {paths[0]} and {paths[1]} share no finished sample")
    keys = set(a.draws) | set(b.draws)
    for k in sorted(keys):
        if k not in a.draws or k not in b.draws:
            raise ValueError(
                f"compare: draws/{k} is in only one of {paths[0]}, {paths[1]}: not the same "
                "uncertainty, so not the same samples"
            )
        x, y = a.draws[k][:n][rows], b.draws[k][:n][rows]
        if x.shape != y.shape or not np.array_equal(x, y, equal_nan=True):
            bad = int(np.flatnonzero(~np.all((x == y).reshape(len(x), -1), axis=1))[0]) if x.shape == y.shape else 0
            raise ValueError(
                f"compare: {paths[0]} and {paths[1]} do not hold the same samples: draws/{k} "
                f"differs (first at sample {int(np.flatnonzero(rows)[bad])}); compare runs of one "
                "seed and uncertainty"
            )
    out = np.zeros(max(a.n_samples, b.n_samples), bool)
    out[:n] = rows
    return out[: a.n_samples]


def _interval(e, fmt: str = "{:+.3g}") -> str:
    return f"{fmt.format(e.value)} [{fmt.format(e.lo)}, {fmt.format(e.hi)}]" if np.isfinite(e.value) else "—"


def failure_rows(c: Comparison) -> list[list[str]]:
    """Per non-reference run: P(failure) of both with intervals, the discordant counts, McNemar's p."""
    ref = c.reference.label
    rows = []
    for label, t in c.tables.items():
        fa, fb, mn = t["failure_a"], t["failure_b"], t["mcnemar"]
        rows.append(
            [
                label,
                f"{fb.p_hat:.4f} [{fb.lo:.4f}, {fb.hi:.4f}]",
                f"{fa.p_hat:.4f} [{fa.lo:.4f}, {fa.hi:.4f}]",
                str(mn.b_only),
                str(mn.a_only),
                f"{mn.p_value:.3g}" if mn.p_value > 0 else "< 1e-300",
            ]
        )
    return [
        ["run", "P(failure)", f"P(failure) of {ref}", f"fails, {ref} not", f"{ref} fails, it not", "McNemar p (exact)"]
    ] + rows


def difference_rows(c: Comparison, units: dict) -> list[list[str]]:
    """Per run and metric: the mean and the p50 / p95 of run − reference, with paired bootstrap intervals."""
    rows = []
    for label, t in c.tables.items():
        for key, d in t["differences"].items():
            name, _, j = key.partition("[")
            channel = c.channels.names[int(j[:-1])] if j else ""
            unit = units.get(name, "")
            unit = unit[int(j[:-1])] if j and isinstance(unit, tuple) else unit
            rows.append(
                [
                    label,
                    name,
                    channel,
                    str(unit),
                    _interval(d.mean),
                    _interval(d.percentiles[50.0]),
                    _interval(d.percentiles[95.0]),
                    str(d.n_used),
                ]
            )
    return rows


def discordant_samples(c: Comparison) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """label -> (samples where it fails and the reference does not, where the reference fails and it does not)."""
    ref = c.reference
    return {r.label: (c.samples[r.fail & ~ref.fail], c.samples[ref.fail & ~r.fail]) for r in c.runs[1:]}


def _listed(idx: np.ndarray) -> str:
    shown = ", ".join(str(int(i)) for i in idx[:SHOWN_SAMPLES])
    return (shown + (f", … ({len(idx)} in all)" if len(idx) > SHOWN_SAMPLES else "")) or "—"


def document(paths, out_dir=None, variants=None, n_boot: int = 1000, comparison: Comparison | None = None) -> Document:
    """The comparison report: P(failure) of each run with McNemar's test against the reference, paired
    differences of the metrics, who fails where the other does not, overlaid histograms and exceedance
    curves of the failure metric (drawn into `out_dir`, default ``compare/`` beside the first file).
    comparison: `compare_runs` of the same arguments, if already made."""
    c = comparison or compare_runs(paths, variants, n_boot=n_boot)
    out = Path(out_dir) if out_dir is not None else c.reference.path.parent / "compare"
    out.mkdir(parents=True, exist_ok=True)
    units = c.channels.metric_units()
    comparisons = c.spec.comparisons
    caption = conditions_caption(c.cfg, len(c.samples))
    figs, shown = [], []
    for j, cmp in enumerate(comparisons):  # one pair of figures per comparison of the spec, on its own metric
        unit = units.get(cmp.metric, "")
        unit = unit[cmp.channel] if isinstance(unit, tuple) and cmp.channel is not None else unit
        unit = ", ".join(dict.fromkeys(unit)) if isinstance(unit, tuple) else unit
        metric = cmp.label(c.channels.names)
        shown.append(f"{metric} (threshold {cmp.threshold:g})")
        values = {r.label: comparison_values(cmp, r.metrics) for r in c.runs}
        suffix = "" if len(comparisons) == 1 else f"_{j + 1}"
        for name, draw, at in (
            ("compare_hist", overlaid_histograms, cmp.threshold),
            ("compare_exceedance", exceedance_curves, cmp),
        ):
            fig = draw(values, metric, unit, at)
            add_caption(fig, caption)
            figs.append(save_figure(fig, out / f"{name}{suffix}.png"))
    if len(comparisons) == 1:
        figures_text = f"The failure metric {metric} of every run; dashed: the threshold {cmp.threshold:g}."
    else:
        figures_text = (
            f"The metric of each comparison of the failure spec {c.spec.text}: {'; '.join(shown)}; "
            "dashed: that comparison's threshold (the spec combines them)."
        )
    head = failure_rows(c)
    ftable = Table(
        head[0],
        head[1:],
        f"Against {c.reference.label} on the same {len(c.samples)} samples: "
        "P(failure) with Clopper–Pearson intervals, the discordant pairs and the exact McNemar test "
        "(two-sided binomial on the discordant pairs)",
    )
    dtable = Table(
        ["run", "metric", "channel", "unit", "mean(run − ref)", "p50(run) − p50(ref)", "p95(run) − p95(ref)", "N"],
        difference_rows(c, units),
        f"Paired differences against {c.reference.label} (negative: lower than the reference), "
        "95 % paired bootstrap intervals (the same samples resampled for both runs)",
        align="llll" + "r" * 4,
    )
    disc = discordant_samples(c)
    wtable = Table(
        ["run", f"fails, {c.reference.label} not", f"{c.reference.label} fails, it not"],
        [[k, _listed(a), _listed(b)] for k, (a, b) in disc.items()],
        f"Who fails where the other does not (sample indices; all of them in {out / 'compare.csv'})",
        align="lll",
    )
    first = c.tables[c.runs[1].label]["failure_a"]  # the reference's estimate (the same in every table)
    est = {c.reference.label: first, **{r.label: c.tables[r.label]["failure_b"] for r in c.runs[1:]}}
    sources = ", ".join(str(p) for p in dict.fromkeys(r.path for r in c.runs))
    doc = Document(
        f"Comparison: {', '.join(r.label for r in c.runs)}",
        "Comparison",
        c.reference.path,
        condition_rows(c.cfg, f"{len(c.samples)} (the same samples for every run)"),
        failure_table(est, c.cfg.mc.failure),
        [
            Section("Failure against the reference", [f"From {sources}."], [ftable, wtable]),
            Section("Paired differences", tables=[dtable]),
            Section("Figures", [f"{figures_text} {caption}."], figures=[ReportFigure(p, "") for p in figs]),
        ],
        {},
    )
    md = out / "compare.md"
    parts = [doc.header_markdown(), ftable.markdown(), wtable.markdown(), dtable.markdown()]
    write_bytes(md, "\n".join(parts).encode())
    csv = out / "compare.csv"
    lines = ["run,fails_reference_not,reference_fails_not"] + [
        f"{k},{' '.join(map(str, a))},{' '.join(map(str, b))}" for k, (a, b) in disc.items()
    ]
    write_bytes(csv, ("\n".join(lines) + "\n").encode())
    tex = out / "compare.tex"  # the tables of compare.md, for a paper
    write_bytes(tex, "\n".join(t.latex() for t in (ftable, wtable, dtable)).encode())
    doc.files = [*figs, md, csv, tex]
    return doc
