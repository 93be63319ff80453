"""Figures comparing variants of one metric (host side; `matplotlib.figure.Figure` objects, no pyplot).

Every function takes ``values``: variant label -> (N,) values of `metric` (e.g. ``{"SMC + NDO": v1, "SMC
alone": v2}``). Non-finite values (diverged, never settled) are not drawn but counted in the legend; at a
threshold they count as failures, as in `mmjax.analysis.failure`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure

from mmjax.analysis.failure import clopper_pearson
from mmjax.reports.histograms import LOG_DECADES
from mmjax.reports.style import new_figure, run_colors

FIGSIZE = (7.0, 4.2)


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
    fig = new_figure(FIGSIZE)
    ax = fig.subplots()
    for (k, v), c in zip(data.items(), run_colors(list(data)).values(), strict=True):
        shown = v[np.isfinite(v)]
        w = None if same_n else np.full(shown.size, 1.0 / v.size)
        ax.hist(shown, bins=edges, weights=w, histtype="stepfilled", color=c, alpha=0.22)
        ax.hist(shown, bins=edges, weights=w, histtype="step", color=c, lw=1.5, label=_label(k, v, "not drawn"))
    _threshold_line(ax, threshold, unit)
    if log_x:
        ax.set_xscale("log")
    ax.set_ylim(0.0, ax.get_ylim()[1] * 1.25)  # headroom for the legend
    ax.set_xlabel(_xlabel(metric, unit))
    ax.set_ylabel("samples per bin" if same_n else "fraction of samples per bin")
    ax.set_title(f"{metric}: distribution per variant", fontsize=10)
    ax.grid(alpha=0.3, lw=0.5)
    ax.legend(fontsize=8, framealpha=0.85)
    return fig


def exceedance_curves(
    values: Mapping[str, np.ndarray], metric: str, unit: str = "", threshold: float | None = None
) -> Figure:
    """The empirical exceedance P(X > x) per variant on a log y axis (log x when every value is positive
    and they span more than two decades), non-finite values counting as above every x. With `threshold`:
    the threshold dashed, and each variant's P(X > threshold) (95 % Clopper–Pearson) marked and in the legend."""
    data, _, log_x = _prepare(values)
    fig = new_figure((FIGSIZE[0], FIGSIZE[1] + 0.1 * len(data)))  # room for the legend below
    ax = fig.subplots()
    for (k, v), c in zip(data.items(), run_colors(list(data)).values(), strict=True):
        x = np.sort(v[np.isfinite(v)])
        p = (v.size - np.arange(1, x.size + 1)) / v.size  # P(X > x_i), ties aside
        keep = p > 0  # the last point (P = 0) has no place on a log axis
        label = _label(k, v, "above every x")
        if threshold is not None:
            n_fail = int(np.sum(~(v <= threshold)))  # NaN counts as a failure
            lo, hi = clopper_pearson(n_fail, v.size)
            at = f"{threshold:g} {unit}".rstrip()
            label += f": P(> {at}) = {100 * n_fail / v.size:#.3g} % (95 % CI {100 * lo:#.2g}–{100 * hi:#.2g} %)"
            if n_fail:
                ax.scatter([threshold], [n_fail / v.size], color=c, s=30, zorder=3, edgecolor="k", lw=0.6)
        if x.size:  # from P = 1 at the smallest value to the last level, drawn up to the largest value
            xs, ys = np.r_[x[0], x[keep], x[-1]], np.r_[1.0, p[keep], p[keep][-1] if keep.any() else 1.0]
        else:
            xs = ys = np.array([])
        ax.step(xs, ys, where="post", color=c, lw=1.5, label=label)
    _threshold_line(ax, threshold, unit)
    ax.set_yscale("log")
    if log_x:
        ax.set_xscale("log")
    ax.set_xlabel(_xlabel(metric, unit))
    ax.set_ylabel(f"P({metric} > x)")
    ax.set_title(f"{metric}: exceedance per variant", fontsize=10)
    ax.grid(alpha=0.3, lw=0.5, which="both")
    ax.legend(fontsize=7.5, loc="upper left", bbox_to_anchor=(0.0, -0.18), frameon=False)  # below: clear of the tail
    return fig
