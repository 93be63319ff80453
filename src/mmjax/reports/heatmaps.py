"""Heatmaps of sweep results: a statistic over two axes, one panel per observer variant.

Other grid axes are held at the best point; the stability boundary h (c1 + k) = 1/4 is drawn
where it falls on the axes (`stability_boundary_mesh`), points that break it hatched, the best
point starred and the config's own point circled. A grid is drawn as evenly spaced cells
(`_GridCoord`), a sampled design point by point at its values (`_ValueCoord`).
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.transforms import offset_copy

from mmjax.analysis.sweep import best_over_gains, design_best
from mmjax.config.sweep import Axis
from mmjax.domain import stability
from mmjax.domain.choices import variant_label
from mmjax.domain.specs import Statistic, parse_failure
from mmjax.reports.style import conditions_caption, new_figure, save_figure
from mmjax.reports.sweep_common import (
    as_sweep,
    best_grid_index,
    config_value,
    figure_path,
    format_value,
    held_text,
    statistic_title,
)
from mmjax.store.laws import read_laws
from mmjax.store.sweep import SweepData

CMAP = "YlOrRd"  # light = good, dark red = bad (every statistic: bigger is worse)
SPEC_COLOR = "#1a9850"  # the failure-spec contour (green: it reads apart from the colour map)


def _slice(data: SweepData, keep: list[int], fixed: dict | None, variant: str, st: Statistic):
    """Points of a grid with the axes not in `keep` held fixed: (flat indices in C order of `keep`, fixed values)."""
    d = data.design
    shape = d.grid_shape
    idx = np.arange(d.n_points).reshape(shape)
    sel = []
    held = {}
    best_multi = best_grid_index(data, variant)
    for j, a in enumerate(d.axes):
        if j in keep:
            sel.append(slice(None))
            continue
        if fixed and a.key in fixed:
            i = int(np.argmin(np.abs(np.asarray(a.values) - fixed[a.key])))
        else:
            i = int(best_multi[j])
        sel.append(i)
        held[a.key] = a.values[i]
    sub = idx[tuple(sel)]
    if keep[0] > keep[1]:
        sub = sub.T
    return sub, held


def stability_boundary_mesh(data: SweepData, ax_x: Axis, ax_y: Axis, gx: np.ndarray, gy: np.ndarray, held: dict):
    """min over channels of the law's stability margin (SMC: h (c1 + k) − 1/4) on the mesh gx × gy of
    axis values, shape (len(gy), len(gx)).

    The other swept axes are at their `held` values, unswept parameters as configured. None when the
    law states no condition, when neither axis enters it (SMC: c1, k or h), or when another swept axis
    that enters it is not held (the boundary would then depend on it).
    """
    law = read_laws(data.attrs).of(data.cfg)[0]
    enters = set(law.boundary_params)
    if law.margin is None or not any(a.name in enters for a in (ax_x, ax_y)):
        return None
    others = [a for a in data.design.axes if a.key not in (ax_x.key, ax_y.key)]
    if any(a.name in enters and a.key not in held for a in others):
        return None
    mx, my = np.meshgrid(gx, gy)
    axes = [ax_x, ax_y] + [a for a in others if a.key in held and a.is_gain]
    cols = [mx.ravel(), my.ravel()] + [np.full(mx.size, held[a.key]) for a in axes[2:]]
    values = {g: np.repeat(np.asarray(v[:1], float), mx.size, axis=0) for g, v in data.gains.items()}
    for a, col in zip(axes, cols, strict=True):
        if not a.is_gain:  # an uncertainty scale does not enter the condition
            continue
        if a.channel is None:
            values[a.name] = np.broadcast_to(
                col.reshape(-1, *([1] * (values[a.name].ndim - 1))), values[a.name].shape
            ).copy()
        else:
            values[a.name][:, a.channel] = col
    return np.min(law.margin(values), axis=-1).reshape(mx.shape)


class _GridCoord:
    """A grid axis drawn as evenly spaced cells (index coordinates), labelled with its values.

    Values between (and half a cell beyond) the grid values map piecewise
    linearly, in log space for a log axis, so lines such as the stability
    boundary fall where they belong between the cells.
    """

    def __init__(self, a: Axis):
        self.axis = a
        self.values = np.asarray(a.values, float)
        self.log = a.scale == "log"
        self.t = np.log(self.values) if self.log else self.values
        self.lim = (-0.5, len(self.values) - 0.5)

    def to_plot(self, v):
        t = np.log(v) if self.log else np.asarray(v, float)
        if len(self.t) == 1:
            return np.zeros_like(t)
        i = np.interp(t, self.t, np.arange(len(self.t)))
        lo = (t - self.t[0]) / (self.t[1] - self.t[0])
        hi = len(self.t) - 1 + (t - self.t[-1]) / (self.t[-1] - self.t[-2])
        return np.where(t < self.t[0], lo, np.where(t > self.t[-1], hi, i))

    def from_plot(self, i):
        n = len(self.t)
        if n == 1:
            return np.full_like(i, self.values[0])
        t = np.interp(i, np.arange(n), self.t)
        t = np.where(i < 0, self.t[0] + i * (self.t[1] - self.t[0]), t)
        t = np.where(i > n - 1, self.t[-1] + (i - n + 1) * (self.t[-1] - self.t[-2]), t)
        return np.exp(t) if self.log else np.maximum(t, 0.0)  # gains and scales are never negative

    def setup(self, ax, which: str):
        f = self.axis.display_factor
        ticks, labels = np.arange(len(self.values)), [format_value(v * f) for v in self.values]
        getattr(ax, f"set_{which}ticks")(ticks, labels)
        getattr(ax, f"set_{which}lim")(*self.lim)


class _ValueCoord:
    """An axis of a sampled design: the values themselves (× display factor), log or linear."""

    def __init__(self, a: Axis):
        self.axis = a
        lo, hi = a.range
        self.log = a.scale == "log"
        pad = 0.05 * ((hi - lo) or 1.0)
        lim = (lo / 1.15, hi * 1.15) if self.log else (lo - pad, hi + pad)
        self.lim = (lim[0] * a.display_factor, lim[1] * a.display_factor)

    def to_plot(self, v):
        return np.asarray(v, float) * self.axis.display_factor

    def from_plot(self, p):
        v = np.asarray(p, float) / self.axis.display_factor
        return v if self.log else np.maximum(v, 0.0)

    def setup(self, ax, which: str):
        if self.log:
            getattr(ax, f"set_{which}scale")("log")
        getattr(ax, f"set_{which}lim")(*self.lim)


def _mesh(coord, n=240):
    lo, hi = coord.lim
    g = np.geomspace(lo, hi, n) if isinstance(coord, _ValueCoord) and coord.log else np.linspace(lo, hi, n)
    return g, coord.from_plot(g)


def _resolve(data: SweepData, statistic: str, x: str, y: str):
    """(statistic, x axis, y axis) of a heatmap, checked (ValueError naming the argument and what is allowed)."""
    keys = [a.key for a in data.design.axes]
    for which, k in (("x", x), ("y", y)):
        if k not in keys:
            raise ValueError(f"{which}: no axis {k!r} in this sweep; allowed: {keys}")
    if x == y:
        raise ValueError(f"y: x and y must be different axes; allowed: {[k for k in keys if k != x]}")
    try:
        st = Statistic.parse(statistic, data.channels)
    except ValueError as e:
        raise ValueError(f"statistic: {e}") from None
    return st, data.design.axes[keys.index(x)], data.design.axes[keys.index(y)]


def heatmap(
    data: SweepData | str | Path,
    statistic: str,
    x: str,
    y: str,
    out_dir=None,
    variants=None,
    fixed: dict | None = None,
    path=None,
) -> Path:
    """The figure of `heatmap_figure` saved as ``heatmap_<statistic>_<x>_<y>.png`` in `out_dir` (or at
    `path`). Returns the PNG path."""
    data = as_sweep(data, per_sample=False)
    fig = heatmap_figure(data, statistic, x, y, variants, fixed)
    st = Statistic.parse(statistic, data.channels)
    return save_figure(fig, figure_path(out_dir, path, f"heatmap_{st.slug}_{x}_{y}.png"), tight=False)


def heatmap_figure(
    data: SweepData | str | Path, statistic: str, x: str, y: str, variants=None, fixed: dict | None = None
) -> Figure:
    """A heatmap of `statistic` over axes `x` and `y` (axis keys), one panel per variant (`draw_heatmap`),
    with the title and the conditions at its foot; a `matplotlib.figure.Figure`, not saved.

    A grid is drawn as evenly spaced cells labelled with the axis values, each
    holding its value; the other grid axes are held at each variant's best point
    (or at the values in `fixed`, axis key -> value). A sampled design is drawn
    point by point at its values. The stability boundary h (c1 + k) = 1/4 is
    drawn where it falls on the axes (else a note says how far it is), points
    that break it are hatched (grid) or crossed, the best point (configured
    ``sweep.statistic``, stable points only) is starred and the config's own
    point circled.
    """
    data = as_sweep(data, per_sample=False)
    st, ax_x, ax_y = _resolve(data, statistic, x, y)
    variants = list(variants or data.variants)
    grid = data.design.grid_shape is not None
    n_col = len(variants)
    width = max(5.8 * n_col + 0.6, 7.0)
    fig = new_figure((width, 5.4))
    axs = fig.subplots(1, n_col, squeeze=False)[0]
    notes = []
    for col, v in enumerate(variants):
        _draw_panel(axs[col], data, st, ax_x, ax_y, v, fixed, notes if col == 0 else None)
    n = int(data.attrs["n_samples"])
    interval = (
        f"; {100 * data.cfg.mc.confidence:g} % Clopper–Pearson intervals in the cells"
        if st.stat == "failure" and grid and len(ax_x.values) * len(ax_y.values) <= 64
        else ""
    )
    title = f"{statistic_title(data, st)} over {ax_x.label} × {ax_y.label} ({n} samples per point{interval})"
    fig.suptitle(textwrap.fill(title, int(width * 11)), fontsize=11)
    foot = notes[:1] + [conditions_caption(data.cfg)]
    text = "\n".join(textwrap.fill(x, int(width * 14)) for x in foot)
    fig.text(0.5, 0.008, text, ha="center", va="bottom", fontsize=7.5, color="0.3")
    fig.tight_layout(rect=(0, (0.02 + 0.028 * (text.count("\n") + 1)) * 5.4 / fig.get_figheight(), 1, 1))
    return fig


def draw_heatmap(
    ax, data: SweepData | str | Path, statistic: str, x: str, y: str, variant: str, fixed: dict | None = None
):
    """One panel of `heatmap_figure` (variant `variant`) drawn into the matplotlib Axes `ax`, its colour bar
    beside it (taken from `ax`'s room) and the legend below it. Returns `ax`."""
    data = as_sweep(data, per_sample=False)
    st, ax_x, ax_y = _resolve(data, statistic, x, y)
    _draw_panel(ax, data, st, ax_x, ax_y, variant, fixed, None)
    return ax


def _draw_panel(
    ax, data: SweepData, st: Statistic, ax_x: Axis, ax_y: Axis, v: str, fixed: dict | None, notes: list | None
) -> None:
    """Draw variant `v`'s heatmap panel into `ax` (colour bar beside it, legend below it); append the note on
    the stability boundary to `notes` unless None."""
    d = data.design
    keys = [a.key for a in d.axes]
    x, y = ax_x.key, ax_y.key
    jx, jy = keys.index(x), keys.index(y)
    grid = d.grid_shape is not None
    cx_, cy_ = (_GridCoord(ax_x), _GridCoord(ax_y)) if grid else (_ValueCoord(ax_x), _ValueCoord(ax_y))
    # the star marks the best point of the statistic shown (ties of a failure probability broken by the
    # configured statistic, or p95(rms_total_late))
    primary = st
    conf_primary = Statistic.parse(data.cfg.sweep.statistic, data.channels)
    tiebreak = (
        (conf_primary.text if conf_primary.stat != "failure" else "p95(rms_total_late)")
        if st.stat == "failure"
        else None
    )
    comparisons = parse_failure(data.cfg.mc.failure, channels=data.channels).comparisons
    level = float(data.cfg.sweep.failure_level)
    # the failure spec as a contour: P(failure) = sweep.failure_level, or the threshold of the (first)
    # comparison of the spec on the statistic's metric and channel
    on_it = [c.threshold for c in comparisons if c.metric == st.metric and c.channel == st.channel]
    spec_level = level if st.stat == "failure" else (on_it[0] if on_it else None)
    # one colour scale for all panels of a failure probability; own scales otherwise (values differ by decades)
    above = lambda ax: offset_copy(ax.transData, fig=ax.figure, x=0, y=7 if grid else 0, units="points")  # noqa: E731
    spec_drawn = False
    vals = data.values(st, v)
    norm = _norm(st, vals[data.points_done])
    prim = data.values(primary, v)
    tb = data.values(tiebreak, v) if tiebreak else None
    if grid:
        sub, held = _slice(data, [jx, jy], fixed, v, st)  # (nx, ny) flat point indices
        z = vals[sub].T  # (ny, nx)
        nx, ny = sub.shape
        xe, ye = np.arange(nx + 1) - 0.5, np.arange(ny + 1) - 0.5
        mesh = ax.pcolormesh(xe, ye, np.ma.masked_invalid(z), cmap=CMAP, norm=norm, shading="flat")
        unstable = ~data.stable[sub].T
        if unstable.any():
            ax.pcolor(xe, ye, np.ma.masked_where(~unstable, np.ones_like(z)), hatch="///", alpha=0.0, shading="flat")
        if z.size <= 196:
            f = data.failure[v]
            lo, hi = f["ci_low"][sub].T, f["ci_high"][sub].T
            for (iy, ix), val in np.ndenumerate(z):
                dark = np.isfinite(val) and norm(val) > 0.6
                text = format_value(val)
                if st.stat == "failure" and z.size <= 64:  # the Clopper–Pearson interval below the estimate
                    text += f"\n{lo[iy, ix]:.2f}–{hi[iy, ix]:.2f}"
                # below the cell centre, which is kept for the best / config markers
                ax.annotate(
                    text,
                    (ix, iy),
                    xytext=(0, -4),
                    textcoords="offset points",
                    ha="center",
                    va="top",
                    fontsize=6 if "\n" in text else 7,
                    color="white" if dark else "black",
                    linespacing=1.0,
                )
        if spec_level is not None and min(nx, ny) >= 2 and np.nanmin(z) < spec_level < np.nanmax(z):
            ax.contour(
                np.arange(nx),
                np.arange(ny),
                np.ma.masked_invalid(z),
                levels=[spec_level],
                colors=SPEC_COLOR,
                linewidths=2.0,
            )
            spec_drawn = True
        ib = best_over_gains(
            prim[sub].ravel(),
            (data.points_done & data.stable)[sub].ravel(),
            sub.shape,
            [ax_x.is_scale, ax_y.is_scale],
            None if tb is None else tb[sub].ravel(),
        )
        best_xy, best_val = (None, None) if ib < 0 else (np.unravel_index(ib, sub.shape), prim[sub].ravel()[ib])
        held_txt = held_text(held)
    else:
        held = {}
        xv, yv = d.column(x), d.column(y)
        good = data.points_done
        mesh = ax.scatter(
            cx_.to_plot(xv[good]),
            cy_.to_plot(yv[good]),
            c=vals[good],
            cmap=CMAP,
            norm=norm,
            s=46,
            edgecolors="0.3",
            linewidths=0.5,
        )
        bad = good & ~data.stable
        if bad.any():
            ax.scatter(cx_.to_plot(xv[bad]), cy_.to_plot(yv[bad]), marker="x", color="k", s=30, lw=1.0)
        ib = design_best(d.grid_shape, [a.is_scale for a in d.axes], prim, data.points_done & data.stable, tb)
        best_xy = None if ib < 0 else (cx_.to_plot(xv[ib]), cy_.to_plot(yv[ib]))
        best_val = None if ib < 0 else prim[ib]
        held_txt = "the other axes vary from point to point" if len(d.axes) > 2 else ""
    cx_.setup(ax, "x")
    cy_.setup(ax, "y")
    handles = []
    px, vx = _mesh(cx_)
    py, vy = _mesh(cy_)
    m = stability_boundary_mesh(data, ax_x, ax_y, vx, vy, held)
    if m is not None:
        if np.sum(m < 0) >= 2 and np.sum(m > 0) >= 2:  # a boundary that shows, not one mesh corner
            ax.contour(px, py, m, levels=[0.0], colors="k", linewidths=1.8, linestyles="--")
            handles.append(Line2D([], [], color="k", ls="--", lw=1.8, label="h (c1 + k) = 1/4"))
        elif notes is not None:
            inside = m[m > 0]
            notes.append(
                "The stability boundary h (c1 + k) = 1/4 does not fall on these axes: "
                f"h (c1 + k) ≥ {inside.min() + stability.BOUND:.3g} over the area shown."
                if inside.size
                else "Every point shown breaks h (c1 + k) > 1/4."
            )
    if (~data.stable).any():
        if grid:
            handles.append(Patch(facecolor="none", edgecolor="k", hatch="///", label="breaks h (c1 + k) > 1/4"))
        else:
            handles.append(Line2D([], [], marker="x", color="k", ls="", label="breaks h (c1 + k) > 1/4"))
    cfx, cfy = config_value(data, ax_x), config_value(data, ax_y)
    if cfx is not None and cfy is not None:
        qx, qy = float(cx_.to_plot(cfx)), float(cy_.to_plot(cfy))
        if cx_.lim[0] <= qx <= cx_.lim[1] and cy_.lim[0] <= qy <= cy_.lim[1]:
            ax.plot(qx, qy, "o", ms=11, mfc="none", mec="C0", mew=2.0, transform=above(ax))
            handles.append(
                Line2D([], [], marker="o", ms=9, mfc="none", mec="C0", mew=2.0, ls="", label="as configured")
            )
    if best_xy is not None:
        # on a grid above the cell's value; on a sampled design around the point (hollow, so its colour shows)
        star = dict(ms=14, mfc="white", mew=1.0) if grid else dict(ms=20, mfc="none", mew=1.4)
        ax.plot(*best_xy, marker="*", mec="k", ls="", transform=above(ax), **star)
        worst = " (worst case over the scale)" if ax_x.is_scale or ax_y.is_scale else ""
        what = "lowest P(failure)" if st.stat == "failure" else f"best {primary.text}"
        handles.append(
            Line2D(
                [],
                [],
                marker="*",
                ms=12,
                mfc="white",
                mec="k",
                ls="",
                label=f"{what} = {format_value(best_val)}{worst}",
            )
        )
    if spec_drawn:
        words = f"P(failure) = {level:g}" if st.stat == "failure" else f"failure threshold {spec_level:g}"
        handles.append(Line2D([], [], color=SPEC_COLOR, lw=2.0, label=words))
    ax.set_xlabel(ax_x.label)
    ax.set_ylabel(ax_y.label)
    ax.set_title(variant_label(v) + (f"\n({held_txt})" if held_txt else ""), fontsize=10)
    cb = ax.figure.colorbar(mesh, ax=ax, shrink=0.92, pad=0.02)
    cb.set_label(statistic_title(data, st) if st.stat != "failure" else "P(failure)", fontsize=8.5)
    if st.stat != "failure" and type(norm) is Normalize and norm.vmin == 0:
        finite = vals[data.points_done][np.isfinite(vals[data.points_done])]
        cb.set_label(
            f"{cb.ax.get_ylabel()}\n(colour scale from 0; values {format_value(finite.min())}"
            f"–{format_value(finite.max())})",
            fontsize=8,
        )
    if handles:
        ax.legend(handles=handles, fontsize=7.5, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, frameon=False)


def _norm(st: Statistic, vals):
    """Colour scale: [0, 1] for a probability; log over more than a decade; else linear from 0 for positive
    values (so that values 1.7 % apart look alike, as they are), else over the values."""
    if st.stat == "failure":
        return Normalize(0.0, 1.0)
    v = vals[np.isfinite(vals)]
    pos = v[v > 0]
    if pos.size and pos.max() / pos.min() > 10:
        return LogNorm(pos.min(), pos.max())
    if v.size and v.min() > 0:
        return Normalize(0.0, float(v.max()))
    if v.size == 0:
        return Normalize(0, 1)
    lo, hi = float(v.min()), float(v.max())
    return Normalize(lo, hi if hi > lo else lo + 1e-12 + abs(lo) * 1e-6)
