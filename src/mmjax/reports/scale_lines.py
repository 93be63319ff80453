"""Sweep results along one axis: lines with their confidence bands.

- `scale_lines`: failure probability (Clopper–Pearson band) and a percentile statistic (bootstrap
  band, `bootstrap_band` with `scipy.stats.bootstrap`) against an uncertainty scale, with the
  robustness margin marked.
- `gain_lines`: a one-axis gain sweep, each statistic against the gain.
"""

from __future__ import annotations

import textwrap
import warnings
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure

from mmjax.analysis.margins import robustness_margin
from mmjax.config.sweep import Axis
from mmjax.domain.catalog import STATISTICS
from mmjax.domain.choices import variant_label
from mmjax.domain.specs import Statistic, parse_failure
from mmjax.reports.margins import margin_text
from mmjax.reports.style import add_caption, conditions_caption, new_figure, run_colors, save_figure
from mmjax.reports.sweep_common import (
    as_sweep,
    best_grid_index,
    figure_path,
    held_text,
    lines_along,
    statistic_title,
)
from mmjax.store.sweep import SweepData

DODGE = 0.008  # between the error bars of neighbouring lines, as a fraction of the axis range


def bootstrap_band(x: np.ndarray, st: Statistic, confidence: float, n_resamples: int, seed: int = 0):
    """(lo, hi) bootstrap percentile interval of statistic `st` over the finite values of `x` (N,)."""
    from scipy.stats import bootstrap

    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size < 2 or np.all(x == x[0]):
        return (x[0], x[0]) if x.size else (np.nan, np.nan)
    q = {"p50": 50, "p90": 90, "p95": 95, "p99": 99}.get(st.stat)

    def fn(s, axis):
        if q is not None:
            return np.percentile(s, q, axis=axis)
        return {"mean": np.mean, "max": np.max, "std": lambda a, axis: np.std(a, axis=axis, ddof=1)}[st.stat](
            s, axis=axis
        )

    kw = dict(n_resamples=n_resamples, confidence_level=confidence, method="percentile", vectorized=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            res = bootstrap((x,), fn, rng=np.random.default_rng(seed), **kw)
        except TypeError:  # scipy < 1.15
            res = bootstrap((x,), fn, random_state=np.random.default_rng(seed), **kw)
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def _sample_column(data: SweepData, variant: str, st: Statistic, point: int):
    """The per-sample values of `st`'s metric at one point (its channel, or the worst one)."""
    x = data.metrics[variant][st.metric][point]
    if x.ndim == 2:
        ch = st.channel
        if ch is None:  # the worst channel at this point
            ch = int(np.nanargmax(data.stats[variant][st.metric][point, STATISTICS.index(st.stat)]))
        x = x[:, ch]
    return x


def scale_lines(
    data: SweepData | str | Path, scale: str, out_dir=None, statistic: str | None = None, max_lines: int = 5, path=None
) -> Path:
    """The figure of `scale_lines_figure` saved as ``lines_<scale>.png`` in `out_dir` (or at `path`)."""
    fig = scale_lines_figure(data, scale, statistic, max_lines)
    return save_figure(fig, figure_path(out_dir, path, f"lines_{scale}.png"))


def scale_lines_figure(
    data: SweepData | str | Path, scale: str, statistic: str | None = None, max_lines: int = 5
) -> Figure:
    """P(failure) with its Clopper–Pearson band and `statistic` with a bootstrap band against scale axis `scale`;
    a `matplotlib.figure.Figure`, not saved.

    One column per variant; with other grid axes, one line per value of the
    first other axis (at most `max_lines`, evenly picked), the rest held at the
    best point. The robustness margin (level `sweep.failure_level`) is marked.
    """
    data = as_sweep(data)
    d = data.design
    if d.grid_shape is None:
        raise ValueError("scale_lines: needs a grid design (a sampled design has no lines along an axis)")
    keys = [a.key for a in d.axes]
    if scale not in keys:
        raise ValueError(f"scale_lines: no axis {scale!r}; axes: {keys}")
    j = keys.index(scale)
    a = d.axes[j]
    cfg = data.cfg
    st = Statistic.parse(
        statistic or (cfg.sweep.statistic if cfg.sweep.statistic != "failure" else "p95(rms_total_late)"), data.channels
    )
    level, conf, nboot = cfg.sweep.failure_level, cfg.mc.confidence, cfg.sweep.bootstrap
    variants = data.variants
    lines = lines_along(data, j)
    others = [i for i in range(len(d.axes)) if i != j]
    if others:
        # hold the axes after the first other one at the best point of the first variant
        best_multi = best_grid_index(data, variants[0])
        keep = [
            (h, p) for h, p in lines if all(h[d.axes[i].key] == d.axes[i].values[best_multi[i]] for i in others[1:])
        ]
        if len(keep) > max_lines:
            pick = np.unique(np.round(np.linspace(0, len(keep) - 1, max_lines)).astype(int))
            keep = [keep[i] for i in pick]
        lines = keep
    x = np.asarray(a.values) * a.display_factor
    width = max(5.4 * len(variants) + 0.4, 7.5)
    fig = new_figure((width, 7.0))
    axs = fig.subplots(2, len(variants), squeeze=False, sharex=True)
    many = len(lines) > 1  # several lines: intervals as error bars side by side, not overlaid bands
    colors = colormaps["viridis"](np.linspace(0.05, 0.85, len(lines))) if len(lines) > 1 else [None]
    comparisons = parse_failure(cfg.mc.failure, channels=data.channels).comparisons
    for col, v in enumerate(variants):
        top, bot = axs[0, col], axs[1, col]
        f = data.failure[v]
        vals = data.values(st, v)
        for li, (held, pts) in enumerate(lines):
            c = (
                colors[li]
                if colors[li] is not None
                else run_colors([variant_label(x) for x in variants])[variant_label(v)]
            )
            lab = held_text({k: val for k, val in held.items() if k == d.axes[others[0]].key}) if others else None
            band = np.array([bootstrap_band(_sample_column(data, v, st, p), st, conf, nboot) for p in pts])
            if many:
                xs = x + (li - (len(lines) - 1) / 2) * DODGE * np.ptp(x)  # side by side, in data units
                for ax_, y, lo, hi in (
                    (top, f["p"][pts], f["ci_low"][pts], f["ci_high"][pts]),
                    (bot, vals[pts], band[:, 0], band[:, 1]),
                ):
                    err = np.abs(np.stack([y - lo, hi - y]))
                    ax_.errorbar(
                        xs, y, yerr=err, fmt="o-", color=c, lw=1.3, ms=3.5, elinewidth=1.0, capsize=2, label=lab
                    )
            else:
                top.plot(x, f["p"][pts], "o-", color=c, lw=1.5, ms=4, label=lab)
                top.fill_between(x, f["ci_low"][pts], f["ci_high"][pts], color=c, alpha=0.18, lw=0)
                bot.plot(x, vals[pts], "o-", color=c, lw=1.5, ms=4, label=lab)
                bot.fill_between(x, band[:, 0], band[:, 1], color=c, alpha=0.18, lw=0)
            if data.points_done[pts].all():
                m = robustness_margin(np.asarray(a.values), f["k"][pts], f["n"][pts], level, conf)
                if np.isfinite(m.estimate) and len(lines) == 1:  # many lines: see the margin figure
                    top.axvline(m.estimate * a.display_factor, color=c, ls=":", lw=1.4, label="margin")
                if np.isfinite(m.lo) and np.isfinite(m.hi) and len(lines) == 1:
                    top.axvspan(m.lo * a.display_factor, m.hi * a.display_factor, color="0.5", alpha=0.12, lw=0)
                if len(lines) == 1:
                    shown = {k: getattr(m, k) * a.display_factor for k in ("estimate", "lo", "hi")}
                    shown["smallest"] = min(a.values) * a.display_factor
                    text = f"{variant_label(v)}: margin {margin_text({**m._asdict(), **shown})}"
                    top.set_title(textwrap.fill(text, 60), fontsize=9.5)
        if len(lines) > 1:
            top.set_title(variant_label(v), fontsize=10)
        top.axhline(level, color="k", ls="--", lw=1.0, label=f"level {level:g}")
        top.set_ylim(-0.03, 1.03)
        top.set_ylabel(f"P(failure) ({conf:.0%} Clopper–Pearson)")
        if many:
            top.set_xlabel(a.label, fontsize=8)
        top.grid(alpha=0.3, lw=0.5)
        on_it = [c.threshold for c in comparisons if c.metric == st.metric and c.channel in (st.channel, None)]
        if on_it:  # the threshold of the (first) comparison of the spec on the statistic's metric
            bot.axhline(on_it[0], color="k", ls="--", lw=1.0, label=f"failure threshold {on_it[0]:g}")
        finite = vals[np.isfinite(vals)]
        if finite.size and finite.min() > 0 and finite.max() / finite.min() > 20:
            bot.set_yscale("log")
        bot.set_ylabel(
            f"{statistic_title(data, st)}\n({conf:.0%} bootstrap {'interval' if many else 'band'})", fontsize=9
        )
        bot.set_xlabel(a.label)
        bot.grid(alpha=0.3, lw=0.5, which="both")
        outside = (
            dict(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, frameon=False)
            if many
            else dict(loc="best")
        )  # several lines: the legend beside the axes, off the data
        for ax_ in (top, bot):
            if ax_.get_legend_handles_labels()[0]:  # nothing labelled (one line, no threshold): no empty legend
                ax_.legend(fontsize=7.5, **outside)
    title = (
        f"P({cfg.mc.failure}) and {statistic_title(data, st)} against {a.label} "
        f"({int(data.attrs['n_samples'])} samples per point)"
    )
    fig.suptitle(textwrap.fill(title, int(width * 12)), fontsize=10.5)
    add_caption(fig, conditions_caption(cfg) + ("; error bars of the lines drawn side by side" if many else ""))
    return fig


def gain_lines(data: SweepData, a: Axis, out, stats) -> Path:
    """The figure of `gain_lines_figure` saved as ``lines_<axis>.png`` in `out`."""
    return save_figure(gain_lines_figure(data, a, stats), Path(out) / f"lines_{a.key}.png")


def gain_lines_figure(data: SweepData, a: Axis, stats) -> Figure:
    """A one-axis sweep: each statistic against the axis (`draw_gain_line`, one panel each); a
    `matplotlib.figure.Figure`, not saved."""
    fig = new_figure((6.4, 2.6 * len(stats)))
    axs = fig.subplots(len(stats), 1, sharex=True, squeeze=False)
    for ax, s in zip(axs[:, 0], stats, strict=True):
        draw_gain_line(ax, data, a, Statistic.parse(s, data.channels), xlabel=ax is axs[-1, 0])
    fig.suptitle(
        f"Against {a.label} ({int(data.attrs['n_samples'])} samples per point; band: Clopper–Pearson)", fontsize=10
    )
    add_caption(fig, conditions_caption(data.cfg))
    return fig


def draw_gain_line(ax, data: SweepData, a: Axis, st: Statistic, xlabel: bool = True):
    """Statistic `st` per design point against axis `a` (its values × display factor, in order), one line per
    variant, a P(failure) with its Clopper–Pearson band, into the matplotlib Axes `ax`. Returns `ax`."""
    colors = run_colors([variant_label(v) for v in data.variants])
    x = data.design.column(a.key) * a.display_factor
    order = np.argsort(x, kind="stable")
    x = x[order]
    for v in data.variants:
        ax.plot(x, data.values(st, v)[order], "o-", color=colors[variant_label(v)], label=variant_label(v))
    if st.stat == "failure":
        f = data.failure
        for v in data.variants:
            ax.fill_between(
                x, f[v]["ci_low"][order], f[v]["ci_high"][order], color=colors[variant_label(v)], alpha=0.18, lw=0
            )
    ax.set_ylabel(statistic_title(data, st), fontsize=8)
    ax.grid(alpha=0.3, lw=0.5)
    if a.scale == "log":
        ax.set_xscale("log")
    ax.legend(fontsize=7.5)
    if xlabel:
        ax.set_xlabel(a.label)
    return ax
