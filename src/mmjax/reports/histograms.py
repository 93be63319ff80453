"""Robustness histograms and percentile tables of Monte Carlo runs (host side; matplotlib figures, no pyplot).

Every function takes ``runs``: a dict ``label -> metrics`` (e.g.
``{"SMC + NDO": m1, "SMC alone": m2}``), each metrics dict as in `mmjax.analysis.statistics`
(name -> (N,) or (N, n_channels) array). Runs are drawn overlaid with shared
bins so that they compare directly.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from mmjax.analysis.failure import clopper_pearson
from mmjax.analysis.statistics import (
    Channels,
    Units,
    metric_order,
    result_counts,
    summarize,
    summarize_column,
    unit_of,
)
from mmjax.domain.catalog import METRIC_INFO
from mmjax.domain.specs import OPERATORS, FailureSpec
from mmjax.reports import latex
from mmjax.reports.style import add_caption, draw_table, new_figure, run_colors, save_figure, table_layout

ROW_HEIGHT = 2.7  # inches: a panel's histogram (its table below it takes what its rows need)
PANEL_MARGIN = 0.4  # inches per panel for its title, x label and the gaps
FIG_WIDTH = 10.0
TABLE_WIDTH = FIG_WIDTH - 1.0  # inches a panel's table may take (wider: smaller font, then narrower labels)
LOG_DECADES = 2.0  # log-x axis when the finite positive values span more than this
FLAT_REL = 1e-9  # values that agree to this (relative) are one value: drawn on an axis ±5 % around it
# a metric over all channels added in their units (m and rad) is drawn with its per-channel parts below it
CHANNEL_PARTS = {"rms_total_late": "rms_z1_late", "rms_total": "rms_z1"}

CSV_COLUMNS = (
    "run",
    "metric",
    "channel",
    "unit",
    "mean",
    "std",
    "p50",
    "p90",
    "p95",
    "p99",
    "max",
    "worst_index",
    "n_finite",
    "n_nonfinite",
)


def _metric_names(runs: Mapping[str, Mapping], metric_names: Sequence[str] | None) -> list[str]:
    """`metric_order` over the metrics present in any run."""
    return metric_order(set().union(*(set(m) for m in runs.values())) if runs else set(), metric_names)


def _panels(runs, name: str, channels: Channels):
    """[(channel name | None, channel index | None, {run: (N,) float array})]."""
    shapes = {lab: np.shape(m[name]) for lab, m in runs.items() if name in m}
    ndims = {len(s) for s in shapes.values()}
    if len(ndims) != 1 or ndims.pop() not in (1, 2):
        raise ValueError(f"metric {name!r}: runs have incompatible shapes {shapes}")
    first = next(iter(shapes.values()))
    if len(first) == 1:
        return [(None, None, {lab: np.asarray(runs[lab][name], float) for lab in shapes})]
    n = {s[1] for s in shapes.values()}
    if len(n) != 1:
        raise ValueError(f"metric {name!r}: runs have different channel counts {shapes}")
    n = n.pop()
    if channels is not None and len(channels) != n:
        raise ValueError(f"metric {name!r} has {n} channels but {len(channels)} channel names were given")
    names = [str(c) for c in channels] if channels is not None else [str(j) for j in range(n)]
    return [(names[j], j, {lab: np.asarray(runs[lab][name], float)[:, j] for lab in shapes}) for j in range(n)]


def _bin_edges(values: list[np.ndarray], n_bins: int) -> tuple[np.ndarray, bool]:
    """Shared bin edges over the finite values of every run, and whether to use log-x."""
    finite = np.concatenate([v[np.isfinite(v)] for v in values]) if values else np.array([])
    if finite.size == 0:
        return np.linspace(0.0, 1.0, n_bins + 1), False
    lo, hi = float(finite.min()), float(finite.max())
    if hi - lo <= FLAT_REL * max(abs(hi), abs(lo), 1e-300):  # one value: an honest axis around it
        c = 0.5 * (lo + hi)
        half = 0.05 * abs(c) if c != 0 else 1e-12
        return np.linspace(c - half, c + half, n_bins + 1), False
    pos = finite[finite > 0]
    # log x for positive values over many decades (zeros aside, counted as not shown); never for a signed
    # metric (robustness), whose negative side, the failures, a log axis could not show
    if lo >= 0 and pos.size and np.log10(pos.max() / pos.min()) > LOG_DECADES:
        return np.geomspace(pos.min(), pos.max(), n_bins + 1), True
    return np.histogram_bin_edges(finite, bins=n_bins), False


def _fmt(x: float) -> str:
    return "—" if not np.isfinite(x) else f"{x:.3g}"


Threshold = float | FailureSpec  # a bare number t means "fails when > t"


def _threshold_for(thresholds, name: str, channel: str | None) -> tuple[str, float] | None:
    """The comparison (op, threshold) of `thresholds` (metric name or ``"name[channel]"`` -> a number,
    failing above it, or the spec's `FailureSpec`) that applies to one panel; None without one."""
    if not thresholds:
        return None
    key = f"{name}[{channel}]" if channel is not None and f"{name}[{channel}]" in thresholds else name
    return as_comparison(thresholds[key]) if key in thresholds else None


def as_comparison(threshold: Threshold | tuple[str, float] | None) -> tuple[str, float] | None:
    """`threshold` as (op, threshold): a bare number t as (">", t), a `FailureSpec` by its comparison."""
    if threshold is None or isinstance(threshold, tuple):
        return threshold
    if isinstance(threshold, FailureSpec):
        return threshold.op, threshold.threshold
    return ">", float(threshold)


def failing(comparison: tuple[str, float], v: np.ndarray) -> np.ndarray:
    """(N,) bool: the values `v` (N,) that fail `comparison` (op, threshold); a non-finite value always fails
    (a diverged sample, a settling time that never came)."""
    op, t = comparison
    with np.errstate(invalid="ignore"):
        return ~np.isfinite(v) | OPERATORS[op](v, t)


def _nonfinite_bars(ax, data, colors, edges, log_x, never_word):
    """Hatched bars right of the histogram for the samples with no finite value (never settled, diverged)."""
    kinds = [(never_word, np.isposinf), ("diverged", np.isnan)]
    kinds = [(w, f) for w, f in kinds if any(np.any(f(v)) for v in data.values())]
    if not kinds:
        return
    step = (edges[-1] / edges[-2]) if log_x else (edges[-1] - edges[-2])
    at = lambda i: edges[-1] * step ** (2 + 2 * i) if log_x else edges[-1] + step * (2 + 2 * i)  # noqa: E731
    width = lambda x: (x * (1 - 1 / step), x * (step - 1)) if log_x else (0.9 * step, 0.9 * step)  # noqa: E731
    ticks = []
    for i, (word, test) in enumerate(kinds):
        x = at(i)
        n_runs = len(data)
        for r, (k, v) in enumerate(data.items()):
            n = int(np.sum(test(v)))
            if not n:
                continue
            wl, wr = width(x)
            left = x - wl + (wl + wr) * r / n_runs
            ax.bar(
                left,
                n,
                width=(wl + wr) / n_runs,
                align="edge",
                color=colors[k],
                alpha=0.35,
                hatch="//",
                edgecolor=colors[k],
                lw=1.2,
            )
        ticks.append((x, word))
    ax.axvline(0.5 * (edges[-1] + at(0)) if not log_x else np.sqrt(edges[-1] * at(0)), color="0.6", lw=0.8, ls=":")
    ax.set_xlim(right=at(len(kinds) - 1) * (step if log_x else 1) + (0 if log_x else step))
    sec = ax.secondary_xaxis("top")
    sec.set_xticks([x for x, _ in ticks], [w for _, w in ticks], fontsize=7.5)
    sec.tick_params(length=0, pad=1)


def draw_histogram(
    ax,
    data: Mapping[str, np.ndarray],
    *,
    xlabel: str = "",
    threshold: Threshold | None = None,
    n_bins: int | None = None,
    unit: str = "",
    title: str | None = None,
    ax_table=None,
):
    """Draw overlaid histograms of `data` {label: (N,) values} into the user's matplotlib `ax` (shared bins,
    log x over more than two decades, hatched bars for non-finite values, the threshold dashed: a number t
    fails above t, a `FailureSpec` by its comparison); with `ax_table` also the percentile table there.
    Returns `ax`."""
    data = {k: np.asarray(v, float).ravel() for k, v in data.items()}
    n_max = max(v.size for v in data.values())
    nb = n_bins or int(np.clip(np.sqrt(n_max), 10, 60))
    _draw_panel(
        ax,
        ax_table,
        data,
        run_colors(list(data)),
        xlabel=xlabel,
        title=title,
        threshold=as_comparison(threshold),
        n_bins=nb,
        unit=unit,
    )
    return ax


def _not_drawn(v: np.ndarray, log_x: bool, xlabel: str) -> list[str]:
    """What of one run's values (N,) its histogram does not show (["3 diverged", "1 did not settle"])."""
    extra = []
    n_nan, n_inf = int(np.sum(np.isnan(v))), int(np.sum(np.isinf(v)))
    if n_inf:  # +inf: a settling time that never came
        extra.append(f"{n_inf} did not settle" if xlabel.startswith("settling_time") else f"{n_inf} infinite")
    if n_nan:  # NaN: the metrics of a diverged or non-finite sample
        extra.append(f"{n_nan} diverged")
    n_hidden = int(np.sum(np.isfinite(v) & (v <= 0))) if log_x else 0  # no place on a log axis
    if n_hidden:
        extra.append(f"{n_hidden} ≤ 0 not shown")
    return extra


def _draw_panel(
    ax, ax_tab, data, colors, *, xlabel, title, threshold, n_bins, unit="", confidence=0.95, table_width=None
):
    labels = list(data)
    edges, log_x = _bin_edges([data[k] for k in labels], n_bins)
    sizes = {k: data[k].size for k in labels}
    same_n = len(set(sizes.values())) == 1
    for k in labels:
        v = data[k]
        shown = v[np.isfinite(v) & ((v > 0) if log_x else True)]
        weights = None if same_n else np.full(shown.size, 1.0 / max(v.size, 1))
        extra = _not_drawn(v, log_x, xlabel)
        lab = f"{k} (N={v.size}" + ("; " + ", ".join(extra) if extra else "") + ")"
        c = colors[k]
        ax.hist(shown, bins=edges, weights=weights, histtype="stepfilled", color=c, alpha=0.25)
        hist_label = lab if ax_tab is None else None  # with a table, its rows name the runs
        ax.hist(shown, bins=edges, weights=weights, histtype="step", color=c, lw=1.4, label=hist_label)
    if log_x:
        ax.set_xscale("log")
    finite = np.concatenate([data[k][np.isfinite(data[k])] for k in labels])
    if finite.size and np.ptp(finite) <= FLAT_REL * np.max(np.abs(finite)):
        ax.text(
            0.02,
            0.95,
            f"every sample of every run: {finite[0]:.6g} {unit}",
            transform=ax.transAxes,
            fontsize=8,
            va="top",
        )
    never = "did not settle" if xlabel.startswith("settling_time") else "+inf"
    _nonfinite_bars(ax, data, colors, edges, log_x, never)
    if threshold is not None and (threshold[1] > 0 or not log_x):
        op, at = threshold
        ax.axvline(at, color="k", ls="--", lw=1.2, label=f"spec threshold: fails {op} {at:g}")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("samples" if same_n else "fraction of samples")
    if title:
        ax.set_title(title, fontsize=10)
    ax.set_ylim(0.0, ax.get_ylim()[1] * 1.3)  # headroom so the legend clears the bars
    ax.grid(alpha=0.3, lw=0.5)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7.5, loc="best", framealpha=0.85)
    if ax_tab is not None:
        width = table_width or ax_tab.get_position().width * ax_tab.figure.get_figwidth()
        layout = percentile_layout(
            ax_tab.figure, data, threshold, width, xlabel=xlabel, n_bins=n_bins, confidence=confidence
        )
        draw_table(ax_tab, layout, [colors[k] for k in labels])


def percentile_layout(
    fig,
    data: Mapping[str, np.ndarray],
    threshold,
    max_width: float,
    *,
    xlabel: str = "",
    n_bins: int = 10,
    confidence: float = 0.95,
):
    """The percentile table of a histogram panel of `data` {run: (N,)} in `fig`, one row per run, at most
    `max_width` inches wide (`mmjax.reports.style.table_layout`): N, p50, p95, p99 and max of the finite values;
    with a threshold (a number t: fails above t; a `FailureSpec` or (op, t): by its comparison) the share
    that fails, e.g. P(< 0) for ``robustness < 0`` (non-finite values count as failing), and its
    Clopper–Pearson interval; and, where any, what the histogram does not show."""
    threshold = as_comparison(threshold)
    head = ["run", "N", "p50", "p95", "p99", "max"]
    rows = []
    for k, v in data.items():
        summ = summarize_column(v)
        rows.append([k, str(v.size), *(_fmt(getattr(summ, r)) for r in ("p50", "p95", "p99", "max"))])
    if threshold is not None:
        head += [f"P({threshold[0]} {threshold[1]:.3g})", f"{100 * confidence:g} % CI"]
        for row, v in zip(rows, data.values(), strict=True):
            n_fail = int(np.sum(failing(threshold, v)))
            lo, hi = clopper_pearson(n_fail, v.size, confidence)
            row += [f"{100 * n_fail / max(v.size, 1):.3g} %", f"[{100 * lo:.3g}, {100 * hi:.3g}] %"]
    _, log_x = _bin_edges(list(data.values()), n_bins)
    notes = [", ".join(_not_drawn(v, log_x, xlabel)) for v in data.values()]
    if any(notes):
        head.append("not drawn")
        for row, n in zip(rows, notes, strict=True):
            row.append(n or "—")
    return table_layout(fig, head, rows, max_width)


def histogram_figure(
    runs: Mapping[str, Mapping[str, np.ndarray]],
    name: str,
    channels: Channels = None,
    thresholds: Mapping[str, Threshold] | None = None,
    *,
    units: Units = None,
    n_bins: int | None = None,
    caption: str = "",
):
    """The `matplotlib.figure.Figure` of metric `name` over `runs` (as `robustness_histograms` draws and saves
    it): one panel row per channel, each with its percentile table."""
    colors = run_colors(list(runs))
    panels = [(None if ch is None else ch, j, d, name) for ch, j, d in _panels(runs, name, channels)]
    part = CHANNEL_PARTS.get(name)
    mixed = name in CHANNEL_PARTS and ", " in str(unit_of(units, name, None))
    if mixed and part and all(part in m for m in runs.values()):
        panels += [(ch, j, d, part) for ch, j, d in _panels(runs, part, channels)]
    n_max = max(v.size for _, _, d, _ in panels for v in d.values())
    nb = n_bins or int(np.clip(np.sqrt(n_max), 10, 60))
    # each panel: the histogram over the figure's width, its table of one row per run below it, sized from
    # the table's rendered text (rows wrap long labels), so that no two texts overlap for any number of runs
    fig = new_figure((FIG_WIDTH, 1.0))
    width = TABLE_WIDTH
    drawn = []
    for ch, j, data, metric in panels:
        label = metric if ch is None else f"{metric}[{ch}]"
        unit = unit_of(units, metric, j)
        if metric == name and mixed:
            unit = f"{unit} added: mixed units, see the per-channel panels"
        xlabel = f"{label} [{unit}]" if unit else label
        threshold = _threshold_for(thresholds, metric, ch)
        height = percentile_layout(fig, data, threshold, width, xlabel=xlabel, n_bins=nb).height()
        drawn.append((data, xlabel, unit_of(units, metric, j), None if len(panels) == 1 else label, threshold, height))
    heights = [h for d in drawn for h in (ROW_HEIGHT, d[-1])]
    fig.set_figheight(sum(heights) + PANEL_MARGIN * len(panels) + 0.6)
    axes = fig.subplots(2 * len(panels), 1, gridspec_kw=dict(height_ratios=heights), squeeze=False)[:, 0]
    desc = METRIC_INFO.get(name, ("", name))[1]
    for row, (data, xlabel, unit, title, threshold, _) in enumerate(drawn):
        _draw_panel(
            axes[2 * row],
            axes[2 * row + 1],
            data,
            colors,
            xlabel=xlabel,
            unit=unit,
            title=title,
            threshold=threshold,
            n_bins=nb,
            table_width=width,
        )
    # near the top at any height (at its default y = 0.98 it would come down onto a tall figure's first panel)
    fig.suptitle(f"{name}: {desc}", fontsize=11, y=1 - 0.08 / fig.get_figheight(), va="top")
    add_caption(fig, caption)
    return fig


def robustness_histograms(
    runs: Mapping[str, Mapping[str, np.ndarray]],
    out_dir: str | Path,
    metric_names: Sequence[str] | None = None,
    channels: Channels = None,
    thresholds: Mapping[str, Threshold] | None = None,
    *,
    units: Units = None,
    n_bins: int | None = None,
    prefix: str = "hist_",
    caption: str = "",
) -> list[Path]:
    """One PNG per metric (`histogram_figure`): overlaid histograms of every run, with a percentile table.

    runs: label -> metrics dict. metric_names: which metrics (default all
    present but `status` and `fail_time`). channels: channel names of the
    per-channel metrics (one panel row per channel). thresholds: metric name
    (or ``"name[channel]"``) -> spec threshold, drawn as a dashed line: a number t (fails above t) or the
    spec's `FailureSpec` (fails by its comparison, e.g. ``robustness < 0``), whose P(failure) the table shows.
    units: name -> unit string or one per channel (see `mmjax.domain.catalog.metric_units`).
    n_bins: number of shared bins (default from the batch size, 10..60).
    The x axis is logarithmic (log-spaced bins) when the finite positive
    values span more than two decades; samples with no finite value get hatched
    bars on the right ("did not settle", "diverged"). A metric that adds channels
    of different units (`CHANNEL_PARTS`) gets its per-channel parts as panels
    below it. caption: the conditions, at the foot. Returns the paths written.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in _metric_names(runs, metric_names):
        fig = histogram_figure(runs, name, channels, thresholds, units=units, n_bins=n_bins, caption=caption)
        paths.append(save_figure(fig, out_dir / f"{prefix}{name}.png"))
    return paths


# --------------------------------------------------------------------------- tables


def percentile_rows(
    runs: Mapping[str, Mapping[str, np.ndarray]],
    metric_names: Sequence[str] | None = None,
    channels: Channels = None,
    *,
    units: Units = None,
) -> list[dict]:
    """One dict per (run, metric, channel) with the keys of `CSV_COLUMNS`."""
    names = _metric_names(runs, metric_names)
    out = []
    for run, metrics in runs.items():
        present = [m for m in names if m in metrics]
        for r in summarize(metrics, channels, units=units, metric_names=present):
            out.append(
                dict(
                    run=run,
                    metric=r.metric,
                    channel="" if r.channel is None else r.channel,
                    unit=r.unit,
                    mean=r.mean,
                    std=r.std,
                    p50=r.p50,
                    p90=r.p90,
                    p95=r.p95,
                    p99=r.p99,
                    max=r.max,
                    worst_index=r.worst_index,
                    n_finite=r.n_finite,
                    n_nonfinite=r.n_nonfinite,
                )
            )
    return out


def _md_cell(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"  # nan / inf print as such
    return str(v).replace("|", "\\|")


def percentile_table_markdown(
    runs: Mapping[str, Mapping[str, np.ndarray]],
    metric_names: Sequence[str] | None = None,
    channels: Channels = None,
    *,
    units: Units = None,
) -> str:
    """Markdown table (columns `CSV_COLUMNS`, numbers to 4 significant digits)."""
    rows = percentile_rows(runs, metric_names, channels, units=units)
    lines = [
        "| " + " | ".join(CSV_COLUMNS) + " |",
        "|" + "|".join("---" if c in ("run", "metric", "channel", "unit") else "---:" for c in CSV_COLUMNS) + "|",
    ]
    for r in rows:
        lines.append("| " + " | ".join(_md_cell(r[c]) for c in CSV_COLUMNS) + " |")
    return "\n".join(lines) + "\n"


def percentile_table_latex(rows: Sequence[dict], caption: str = "") -> str:
    """The rows of `percentile_rows` as a booktabs table (`mmjax.reports.latex`; numbers as in the Markdown)."""
    align = "".join("l" if c in ("run", "metric", "channel", "unit") else "r" for c in CSV_COLUMNS)
    headers, cells, align = latex.units_in_headers(CSV_COLUMNS, [[r[c] for c in CSV_COLUMNS] for r in rows], align)
    return latex.booktabs(headers, cells, align, caption)


def result_counts_markdown(runs: Mapping[str, Mapping[str, np.ndarray]]) -> str:
    """Markdown table of the result codes per run (runs without `status` are left out)."""
    counts = {run: result_counts(m["status"]) for run, m in runs.items() if "status" in m}
    if not counts:
        return ""
    codes = list(dict.fromkeys(c for cs in counts.values() for c in cs))
    lines = [
        "| run | N | " + " | ".join(codes) + " |",
        "|---|---:|" + "---:|" * len(codes),
    ]
    for run, cs in counts.items():
        n = sum(cs.values())
        lines.append(f"| {_md_cell(run)} | {n} | " + " | ".join(str(cs.get(c, 0)) for c in codes) + " |")
    return "\n".join(lines) + "\n"


def write_percentile_tables(
    runs: Mapping[str, Mapping[str, np.ndarray]],
    out_dir: str | Path,
    metric_names: Sequence[str] | None = None,
    channels: Channels = None,
    *,
    units: Units = None,
    header: str = "",
) -> tuple[Path, Path]:
    """Write ``percentiles.md`` (`header`, e.g. the conditions and P(failure), the percentile table, then
    result codes), ``percentiles.csv`` and ``percentiles.tex`` (the table for a paper, booktabs).

    The CSV has the columns `CSV_COLUMNS` at full precision (``repr`` of the
    floats, ``nan`` when no value was finite); returns (md_path, csv_path) (the .tex beside them).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = percentile_rows(runs, metric_names, channels, units=units)
    md = (header + "\n" if header else "") + "## Percentiles\n\n"
    md += percentile_table_markdown(runs, metric_names, channels, units=units)
    codes = result_counts_markdown(runs)
    if codes:
        md += "\n## Result codes\n\n" + codes
    md_path = out_dir / "percentiles.md"
    md_path.write_text(md, encoding="utf-8")
    csv_path = out_dir / "percentiles.csv"
    with csv_path.open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: repr(v) if isinstance(v, float) else v for k, v in r.items()})
    (out_dir / "percentiles.tex").write_text(
        percentile_table_latex(rows, "Percentiles over the samples"), encoding="utf-8"
    )
    return md_path, csv_path
