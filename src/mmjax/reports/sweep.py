"""Figures and tables of sweep results (host side, matplotlib Agg, SciPy).

- `heatmap`: a statistic over any two axes (one panel per observer variant),
  other grid axes held at the best point; the stability boundary
  h (c1 + k) = 1/4 drawn where it falls on the axes, points that break it
  hatched, the best point starred and the config's own point circled.
- `scale_lines`: failure probability (Clopper–Pearson band) and a percentile
  statistic (bootstrap band, `scipy.stats.bootstrap`) against an uncertainty
  scale, with the robustness margin marked.
- `margin_rows` / `write_margin_tables`: robustness margins — the largest
  uncertainty scale at which P(failure) stays under `sweep.failure_level` —
  with their intervals, per variant and per value of the other axes;
  `margin_figure` draws them against another axis (e.g. against the observer bandwidth).
- `report_sweep`: all of the above for a results file; `summary_text`: printable.
"""

from __future__ import annotations

import csv
import itertools
import textwrap
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm, Normalize  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from matplotlib.transforms import offset_copy  # noqa: E402

from mmjax.analysis.margins import robustness_margin  # noqa: E402
from mmjax.analysis.statistics import unit_of  # noqa: E402
from mmjax.analysis.sweep import best_over_gains, design_best  # noqa: E402
from mmjax.config.design import point_tables  # noqa: E402
from mmjax.config.sweep import Axis  # noqa: E402
from mmjax.domain.catalog import GAIN_NAMES, PER_CHANNEL_METRICS  # noqa: E402
from mmjax.domain.choices import variant_label  # noqa: E402
from mmjax.domain.specs import FailureSpec, Statistic  # noqa: E402
from mmjax.reports.style import DPI, run_colors  # noqa: E402
from mmjax.store.sweep import SweepData, read_sweep  # noqa: E402

STAT_WORDS = {"mean": "mean", "std": "std", "p50": "median", "p90": "p90", "p95": "p95", "p99": "p99", "max": "max"}
CMAP = "YlOrRd"  # light = good, dark red = bad (every statistic: bigger is worse)


def _label(v: str) -> str:
    return variant_label(v)


def _units(data: SweepData):
    return data.channel_info.metric_units()


def statistic_title(data: SweepData, st: Statistic) -> str:
    """Human words for a statistic, with units: 'p95 of rms_total_late [m, rad]'."""
    if st.stat == "failure":
        return f"P(failure), failure = {data.cfg['mc']['failure']}"
    unit = unit_of(_units(data), st.metric, st.channel)
    where = "" if st.channel_name is None else f"[{st.channel_name}]"
    if st.channel is None and st.metric in PER_CHANNEL_METRICS:
        where = " (worst channel)"
    return f"{STAT_WORDS[st.stat]} of {st.metric}{where}" + (f" [{unit}]" if unit else "")


def _axis_text(a: Axis) -> str:
    return a.label


def _fmt(x: float) -> str:
    if not np.isfinite(x):
        return "—"
    return f"{x:.2g}" if abs(x) < 1e-2 or abs(x) >= 1e3 else f"{x:.3g}"


def _config_value(data: SweepData, a: Axis) -> float | None:
    """The config's own value on axis `a` (None when channels differ for a shared gain axis)."""
    if a.is_scale:
        return 1.0
    cfg = data.cfg
    if a.name == "bandwidth":
        return None if cfg["observer"]["L0"] is not None else float(cfg["observer"]["bandwidth"])
    v = np.asarray(data.config_gains[a.name])
    if a.channel is not None:
        return float(v[a.channel])
    return float(v[0]) if np.allclose(v, v[0]) else None


def _slice(data: SweepData, keep: list[int], fixed: dict | None, variant: str, st: Statistic):
    """Points of a grid with the axes not in `keep` held fixed: (flat indices in C order of `keep`, fixed values)."""
    d = data.design
    shape = d.grid_shape
    idx = np.arange(d.n_points).reshape(shape)
    sel = []
    held = {}
    ib = data.best.get(variant, {}).get("point", -1)
    if ib is None or ib < 0:
        ib = 0
    best_multi = np.unravel_index(int(ib), shape)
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
    """min over channels of h (c1 + k) − 1/4 on the mesh gx × gy of axis values, shape (len(gy), len(gx)).

    The other swept axes are at their `held` values, unswept gains as
    configured. None when neither axis is c1, k or h, or when another swept
    c1 / k / h axis is not held (the boundary would then depend on it).
    """
    if not any(a.name in ("c1", "k", "h") for a in (ax_x, ax_y)):
        return None
    others = [a for a in data.design.axes if a.key not in (ax_x.key, ax_y.key)]
    if any(a.name in ("c1", "k", "h") and a.key not in held for a in others):
        return None
    mx, my = np.meshgrid(gx, gy)
    axes = [ax_x, ax_y] + [a for a in others if a.key in held]
    vals = [mx.ravel(), my.ravel()] + [np.full(mx.size, held[a.key]) for a in axes[2:]]
    base = {g: data.gains[g][0] for g in GAIN_NAMES}  # L0 does not enter the condition
    _, _, margin = point_tables(base, np.zeros_like(base["L0"]), axes, np.stack(vals, axis=1))
    return margin.reshape(mx.shape)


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
        ticks, labels = np.arange(len(self.values)), [_fmt(v * f) for v in self.values]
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
    """A heatmap of `statistic` over axes `x` and `y` (axis keys), one panel per variant.

    A grid is drawn as evenly spaced cells labelled with the axis values, each
    holding its value; the other grid axes are held at each variant's best point
    (or at the values in `fixed`, axis key -> value). A sampled design is drawn
    point by point at its values. The stability boundary h (c1 + k) = 1/4 is
    drawn where it falls on the axes (else a note says how far it is), points
    that break it are hatched (grid) or crossed, the best point (configured
    ``sweep.statistic``, stable points only) is starred and the config's own
    point circled. Returns the PNG path.
    """
    data = read_sweep(data, per_sample=False) if not isinstance(data, SweepData) else data
    d = data.design
    keys = [a.key for a in d.axes]
    for k in (x, y):
        if k not in keys:
            raise ValueError(f"heatmap: no axis {k!r} in this sweep; axes: {keys}")
    if x == y:
        raise ValueError("heatmap: x and y must be different axes")
    st = Statistic.parse(statistic, data.channels)
    variants = list(variants or data.variants)
    jx, jy = keys.index(x), keys.index(y)
    ax_x, ax_y = d.axes[jx], d.axes[jy]
    grid = d.grid_shape is not None
    cx_, cy_ = (_GridCoord(ax_x), _GridCoord(ax_y)) if grid else (_ValueCoord(ax_x), _ValueCoord(ax_y))
    n_col = len(variants)
    width = max(5.8 * n_col + 0.6, 7.0)
    fig, axs = plt.subplots(1, n_col, figsize=(width, 5.4), squeeze=False)
    axs = axs[0]
    primary = Statistic.parse(data.cfg["sweep"]["statistic"], data.channels)
    tiebreak = "p95(rms_total_late)" if primary.stat == "failure" else None
    # one colour scale for all panels of a failure probability; own scales otherwise (values differ by decades)
    notes = []
    above = lambda ax: offset_copy(ax.transData, fig=fig, x=0, y=7 if grid else 0, units="points")  # noqa: E731
    for col, v in enumerate(variants):
        ax = axs[col]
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
                ax.pcolor(xe, ye, np.ma.masked_where(~unstable, np.ones_like(z)), hatch="///", alpha=0.0,
                          shading="flat")  # fmt: skip
            if z.size <= 196:
                for (iy, ix), val in np.ndenumerate(z):
                    dark = np.isfinite(val) and norm(val) > 0.6
                    # below the cell centre, which is kept for the best / config markers
                    ax.annotate(_fmt(val), (ix, iy), xytext=(0, -5), textcoords="offset points", ha="center",
                                va="top", fontsize=7, color="white" if dark else "black")  # fmt: skip
            ib = best_over_gains(prim[sub].ravel(), (data.points_done & data.stable)[sub].ravel(), sub.shape,
                                 [ax_x.is_scale, ax_y.is_scale], None if tb is None else tb[sub].ravel())  # fmt: skip
            best_xy, best_val = (None, None) if ib < 0 else (np.unravel_index(ib, sub.shape), prim[sub].ravel()[ib])
            held_txt = ", ".join(f"{k} = {_fmt(val)}" for k, val in held.items())
        else:
            held = {}
            xv, yv = d.column(x), d.column(y)
            good = data.points_done
            mesh = ax.scatter(cx_.to_plot(xv[good]), cy_.to_plot(yv[good]), c=vals[good], cmap=CMAP, norm=norm,
                              s=46, edgecolors="0.3", linewidths=0.5)  # fmt: skip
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
            elif col == 0:
                inside = m[m > 0]
                notes.append(
                    "The stability boundary h (c1 + k) = 1/4 does not fall on these axes: "
                    f"h (c1 + k) ≥ {inside.min() + 0.25:.3g} over the area shown."
                    if inside.size
                    else "Every point shown breaks h (c1 + k) > 1/4."
                )
        if (~data.stable).any():
            if grid:
                handles.append(Patch(facecolor="none", edgecolor="k", hatch="///", label="breaks h (c1 + k) > 1/4"))
            else:
                handles.append(Line2D([], [], marker="x", color="k", ls="", label="breaks h (c1 + k) > 1/4"))
        cfx, cfy = _config_value(data, ax_x), _config_value(data, ax_y)
        if cfx is not None and cfy is not None:
            qx, qy = float(cx_.to_plot(cfx)), float(cy_.to_plot(cfy))
            if cx_.lim[0] <= qx <= cx_.lim[1] and cy_.lim[0] <= qy <= cy_.lim[1]:
                ax.plot(qx, qy, "o", ms=11, mfc="none", mec="C0", mew=2.0, transform=above(ax))
                handles.append(Line2D([], [], marker="o", ms=9, mfc="none", mec="C0", mew=2.0, ls="",
                                      label="as configured"))  # fmt: skip
        if best_xy is not None:
            # on a grid above the cell's value; on a sampled design around the point (hollow, so its colour shows)
            star = dict(ms=14, mfc="white", mew=1.0) if grid else dict(ms=20, mfc="none", mew=1.4)
            ax.plot(*best_xy, marker="*", mec="k", ls="", transform=above(ax), **star)
            worst = " (worst case over the scale)" if ax_x.is_scale or ax_y.is_scale else ""
            handles.append(Line2D([], [], marker="*", ms=12, mfc="white", mec="k", ls="",
                                  label=f"best {primary.text} = {_fmt(best_val)}{worst}"))  # fmt: skip
        ax.set_xlabel(_axis_text(ax_x))
        ax.set_ylabel(_axis_text(ax_y))
        ax.set_title(_label(v) + (f"\n({held_txt})" if held_txt else ""), fontsize=10)
        cb = fig.colorbar(mesh, ax=ax, shrink=0.92, pad=0.02)
        cb.set_label(statistic_title(data, st) if st.stat != "failure" else "P(failure)", fontsize=8.5)
        if handles:
            ax.legend(handles=handles, fontsize=7.5, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2,
                      frameon=False)  # fmt: skip
    n = int(data.attrs["n_samples"])
    title = f"{statistic_title(data, st)} over {_axis_text(ax_x)} × {_axis_text(ax_y)} ({n} samples per point)"
    fig.suptitle(textwrap.fill(title, int(width * 11)), fontsize=11)
    if notes:
        fig.text(0.5, 0.008, textwrap.fill(notes[0], int(width * 14)), ha="center", va="bottom", fontsize=8,
                 color="0.3")  # fmt: skip
    fig.tight_layout(rect=(0, 0.035 if notes else 0, 1, 1))
    out = Path(out_dir) if out_dir is not None else Path(".")
    out.mkdir(parents=True, exist_ok=True)
    path = Path(path) if path is not None else out / f"heatmap_{st.slug}_{x}_{y}.png"
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _norm(st: Statistic, vals):
    if st.stat == "failure":
        return Normalize(0.0, 1.0)
    v = vals[np.isfinite(vals)]
    pos = v[v > 0]
    if pos.size and pos.max() / pos.min() > 10:
        return LogNorm(pos.min(), pos.max())
    if v.size == 0:
        return Normalize(0, 1)
    lo, hi = float(v.min()), float(v.max())
    return Normalize(lo, hi if hi > lo else lo + 1e-12 + abs(lo) * 1e-6)


# --------------------------------------------------------------------------- bands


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
    x = data.metrics[variant][st.metric][point]
    if x.ndim == 2:
        ch = st.channel
        if ch is None:  # the worst channel at this point
            ch = int(np.nanargmax(data.stats[variant][st.metric][point, ["mean", "std", "p50", "p90", "p95", "p99",
                                                                          "max"].index(st.stat)]))  # fmt: skip
        x = x[:, ch]
    return x


# --------------------------------------------------------------------------- margins and lines


def _lines_along(data: SweepData, j: int):
    """For a grid: [(held values dict, flat point indices along axis j)], one per combination of the other axes."""
    d = data.design
    idx = np.arange(d.n_points).reshape(d.grid_shape)
    others = [i for i in range(len(d.axes)) if i != j]
    out = []
    for combo in itertools.product(*[range(d.grid_shape[i]) for i in others]):
        sel = [slice(None)] * len(d.axes)
        for i, c in zip(others, combo, strict=True):
            sel[i] = c
        held = {d.axes[i].key: d.axes[i].values[c] for i, c in zip(others, combo, strict=True)}
        out.append((held, idx[tuple(sel)]))
    return out


def margin_rows(data: SweepData) -> list[dict]:
    """Robustness margins for every uncertainty-scale axis of a grid, per variant and other-axis values."""
    d = data.design
    if d.grid_shape is None:
        return []
    level = data.cfg["sweep"]["failure_level"]
    conf = data.cfg["mc"]["confidence"]
    rows = []
    for j, a in enumerate(d.axes):
        if not a.is_scale or len(a.values) < 2:
            continue
        for v in data.variants:
            f = data.failure[v]
            for held, pts in _lines_along(data, j):
                if not data.points_done[pts].all():
                    continue
                m = robustness_margin(np.asarray(a.values), f["k"][pts], f["n"][pts], level, conf)
                rows.append(dict(variant=v, axis=a.key, label=a.label, held=held, level=level,
                                 estimate=m.estimate * a.display_factor, lo=m.lo * a.display_factor,
                                 hi=m.hi * a.display_factor, censored=m.censored,
                                 smallest=min(a.values) * a.display_factor,
                                 samples=int(data.attrs["n_samples"])))  # fmt: skip
    return rows


def _margin_text(r: dict) -> str:
    """'0.3 [0.2, 0.4]', '≥ 0.5 [0.3, 0.5]' (no scale run failed) or 'none: ... already at 0 [—, 0.1]'."""

    def one(x):
        return _fmt(x) if np.isfinite(x) else "—"

    if np.isfinite(r["estimate"]):
        est = ("≥ " if r["censored"] else "") + _fmt(r["estimate"])
    else:
        est = f"none (P > {r['level']:g} already at {_fmt(r.get('smallest', np.nan))})"
    return f"{est} [{one(r['lo'])}, {one(r['hi'])}]"


def write_margin_tables(rows: list[dict], out_dir) -> tuple[Path, Path]:
    """``margins.md`` and ``margins.csv`` of `margin_rows`."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md = ["## Robustness margins", "",
          "Largest uncertainty scale at which P(failure) ≤ level; [lo, hi] from the Clopper–Pearson "
          "upper / lower bounds at every scale up to it (lo: certified, hi: not yet refuted); "
          "≥: no scale run failed; —: no scale qualifies.", "",
          "| variant | axis | other axes | level | margin [lo, hi] |", "|---|---|---|---:|---|"]  # fmt: skip
    for r in rows:
        held = ", ".join(f"{k} = {_fmt(v)}" for k, v in r["held"].items()) or "—"
        md.append(f"| {_label(r['variant'])} | {r['label']} | {held} | {r['level']:g} | {_margin_text(r)} |")
    md_path = out / "margins.md"
    md_path.write_text("\n".join(md) + "\n", encoding="utf-8")
    csv_path = out / "margins.csv"
    with csv_path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["variant", "axis", "held", "level", "estimate", "lo", "hi", "censored", "samples"])
        for r in rows:
            held = ";".join(f"{k}={v!r}" for k, v in r["held"].items())
            w.writerow([r["variant"], r["axis"], held, r["level"], repr(r["estimate"]), repr(r["lo"]),
                        repr(r["hi"]), r["censored"], r["samples"]])  # fmt: skip
    return md_path, csv_path


def scale_lines(data: SweepData | str | Path, scale: str, out_dir=None, statistic: str | None = None,
                max_lines: int = 5, path=None) -> Path:  # fmt: skip
    """P(failure) with its Clopper–Pearson band and `statistic` with a bootstrap band against scale axis `scale`.

    One column per variant; with other grid axes, one line per value of the
    first other axis (at most `max_lines`, evenly picked), the rest held at the
    best point. The robustness margin (level `sweep.failure_level`) is marked.
    """
    data = read_sweep(data) if not isinstance(data, SweepData) else data
    d = data.design
    if d.grid_shape is None:
        raise ValueError("scale_lines: needs a grid design (a sampled design has no lines along an axis)")
    keys = [a.key for a in d.axes]
    if scale not in keys:
        raise ValueError(f"scale_lines: no axis {scale!r}; axes: {keys}")
    j = keys.index(scale)
    a = d.axes[j]
    cfg = data.cfg
    st = Statistic.parse(statistic or (cfg["sweep"]["statistic"] if cfg["sweep"]["statistic"] != "failure"
                                       else "p95(rms_total_late)"), data.channels)  # fmt: skip
    level, conf, nboot = cfg["sweep"]["failure_level"], cfg["mc"]["confidence"], cfg["sweep"]["bootstrap"]
    variants = data.variants
    lines = _lines_along(data, j)
    others = [i for i in range(len(d.axes)) if i != j]
    if others:
        # hold the axes after the first other one at the best point of the first variant
        ib = int(data.best[variants[0]].get("point", 0))
        best_multi = np.unravel_index(max(ib, 0), d.grid_shape)
        keep = [
            (h, p) for h, p in lines if all(h[d.axes[i].key] == d.axes[i].values[best_multi[i]] for i in others[1:])
        ]
        if len(keep) > max_lines:
            pick = np.unique(np.round(np.linspace(0, len(keep) - 1, max_lines)).astype(int))
            keep = [keep[i] for i in pick]
        lines = keep
    x = np.asarray(a.values) * a.display_factor
    width = max(5.4 * len(variants) + 0.4, 7.5)
    fig, axs = plt.subplots(2, len(variants), figsize=(width, 7.0), squeeze=False, sharex=True)
    alpha = 0.18 if len(lines) == 1 else 0.08  # many overlaid bands stay readable
    colors = plt.cm.viridis(np.linspace(0.05, 0.85, len(lines))) if len(lines) > 1 else [None]
    spec = FailureSpec.parse(cfg["mc"]["failure"], channels=data.channels)
    for col, v in enumerate(variants):
        top, bot = axs[0, col], axs[1, col]
        f = data.failure[v]
        vals = data.values(st, v)
        for li, (held, pts) in enumerate(lines):
            c = colors[li] if colors[li] is not None else run_colors([_label(x) for x in variants])[_label(v)]
            lab = (
                ", ".join(f"{k} = {_fmt(val)}" for k, val in held.items() if k == d.axes[others[0]].key)
                if others
                else None
            )
            top.plot(x, f["p"][pts], "o-", color=c, lw=1.5, ms=4, label=lab)
            top.fill_between(x, f["ci_low"][pts], f["ci_high"][pts], color=c, alpha=alpha, lw=0)
            band = np.array([bootstrap_band(_sample_column(data, v, st, p), st, conf, nboot) for p in pts])
            bot.plot(x, vals[pts], "o-", color=c, lw=1.5, ms=4, label=lab)
            bot.fill_between(x, band[:, 0], band[:, 1], color=c, alpha=alpha, lw=0)
            if data.points_done[pts].all():
                m = robustness_margin(np.asarray(a.values), f["k"][pts], f["n"][pts], level, conf)
                if np.isfinite(m.estimate) and len(lines) == 1:  # many lines: see the margin figure
                    top.axvline(m.estimate * a.display_factor, color=c, ls=":", lw=1.4, label="margin")
                if np.isfinite(m.lo) and np.isfinite(m.hi) and len(lines) == 1:
                    top.axvspan(m.lo * a.display_factor, m.hi * a.display_factor, color="0.5", alpha=0.12, lw=0)
                if len(lines) == 1:
                    shown = {k: getattr(m, k) * a.display_factor for k in ("estimate", "lo", "hi")}
                    shown["smallest"] = min(a.values) * a.display_factor
                    text = f"{_label(v)}: margin {_margin_text({**m._asdict(), **shown})}"
                    top.set_title(textwrap.fill(text, 60), fontsize=9.5)
        if len(lines) > 1:
            top.set_title(_label(v), fontsize=10)
        top.axhline(level, color="k", ls="--", lw=1.0, label=f"level {level:g}")
        top.set_ylim(-0.03, 1.03)
        top.set_ylabel(f"P(failure) ({conf:.0%} Clopper–Pearson)")
        top.grid(alpha=0.3, lw=0.5)
        if st.metric == spec.metric and (st.channel == spec.channel or spec.channel is None):
            bot.axhline(spec.threshold, color="k", ls="--", lw=1.0, label=f"failure threshold {spec.threshold:g}")
        finite = vals[np.isfinite(vals)]
        if finite.size and finite.min() > 0 and finite.max() / finite.min() > 20:
            bot.set_yscale("log")
        bot.set_ylabel(f"{statistic_title(data, st)}\n({conf:.0%} bootstrap band)", fontsize=9)
        bot.set_xlabel(a.label)
        bot.grid(alpha=0.3, lw=0.5, which="both")
        top.legend(fontsize=7.5, loc="best")
        bot.legend(fontsize=7.5, loc="best")
    title = (f"P({cfg['mc']['failure']}) and {statistic_title(data, st)} against {a.label} "
             f"({int(data.attrs['n_samples'])} samples per point)")  # fmt: skip
    fig.suptitle(textwrap.fill(title, int(width * 12)), fontsize=10.5)

    fig.tight_layout()
    out = Path(out_dir) if out_dir is not None else Path(".")
    out.mkdir(parents=True, exist_ok=True)
    path = Path(path) if path is not None else out / f"lines_{scale}.png"
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def margin_figure(data: SweepData, rows: list[dict], scale: str, against: str, out_dir) -> Path | None:
    """Robustness margin along `scale` against grid axis `against` (other axes at the best point), per variant."""
    d = data.design
    keys = [a.key for a in d.axes]
    ax_a = d.axes[keys.index(against)]
    sc = d.axes[keys.index(scale)]
    fig, ax = plt.subplots(figsize=(7.2, 4.6))
    colors = run_colors([_label(v) for v in data.variants])
    drawn = False
    for v in data.variants:
        rs = [r for r in rows if r["variant"] == v and r["axis"] == scale]
        if len(keys) > 2:
            ib = int(data.best[v].get("point", 0))
            bm = np.unravel_index(max(ib, 0), d.grid_shape)
            rest = {a.key: a.values[bm[i]] for i, a in enumerate(d.axes) if a.key not in (scale, against)}
            rs = [r for r in rs if all(r["held"][k] == val for k, val in rest.items())]
        if not rs:
            continue
        xa = np.array([r["held"][against] for r in rs]) * ax_a.display_factor
        est, lo, hi = (np.array([r[k] for r in rs]) for k in ("estimate", "lo", "hi"))
        c = colors[_label(v)]
        ax.plot(xa, est, "o-", color=c, lw=1.6, label=f"{_label(v)}")
        ax.fill_between(xa, np.nan_to_num(lo, nan=0.0), np.nan_to_num(hi, nan=0.0), color=c, alpha=0.18, lw=0)
        none = ~np.isfinite(est)
        if none.any():
            ax.plot(xa[none], np.zeros(none.sum()), "x", color=c, ms=8, mew=1.8, ls="",
                    label=f"{_label(v)}: P(failure) > level already at the smallest scale")  # fmt: skip
        cens = np.array([r["censored"] for r in rs])
        if cens.any():
            ax.plot(
                xa[cens], est[cens], "^", color=c, ms=9, ls="", label=f"{_label(v)}: no failure up to the largest scale"
            )
        drawn = True
    if not drawn:
        plt.close(fig)
        return None
    if ax_a.scale == "log":
        ax.set_xscale("log")
    ax.set_xlabel(ax_a.label)
    ax.set_ylabel(f"margin: largest {sc.label}\nwith P(failure) ≤ {data.cfg['sweep']['failure_level']:g}", fontsize=9)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3, lw=0.5, which="both")
    ax.legend(fontsize=8)
    title = f"Robustness margin in {sc.label} against {ax_a.label}"
    n = int(data.attrs["n_samples"])
    ax.set_title(textwrap.fill(title, 70) + f"\n(band: Clopper–Pearson, {n} samples per point)", fontsize=10)
    fig.tight_layout()
    path = Path(out_dir) / f"margin_{scale}_vs_{against}.png"
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- report and summary


def report_sweep(path, out_dir=None) -> list[str]:
    """Heatmaps (every pair of axes × every configured statistic), lines and margins along the
    uncertainty scales, and ``sweep_summary.md``. Returns the paths written."""
    data = read_sweep(path)
    out = Path(out_dir) if out_dir is not None else Path(path).parent
    out.mkdir(parents=True, exist_ok=True)
    d = data.design
    cfg = data.cfg
    stats = list(dict.fromkeys([cfg["sweep"]["statistic"], *cfg["sweep"]["statistics"]]))
    written = []
    keys = [a.key for a in d.axes]
    for x, y in itertools.combinations(keys, 2):
        # gains on x (c1 before k), scales on y
        ax_x, ax_y = d.axes[keys.index(x)], d.axes[keys.index(y)]
        if ax_x.is_scale and not ax_y.is_scale:
            x, y = y, x
        for s in stats:
            written.append(heatmap(data, s, x, y, out))
    rows = margin_rows(data)
    if d.grid_shape is not None:
        for a in d.axes:
            if a.is_scale and len(a.values) >= 2:
                written.append(scale_lines(data, a.key, out))
                for b in d.axes:
                    if b.key != a.key and len(b.values) >= 2:
                        p = margin_figure(data, rows, a.key, b.key, out)
                        if p is not None:
                            written.append(p)
        if len(d.axes) == 1 and not d.axes[0].is_scale:
            written.append(_gain_lines(data, d.axes[0], out, stats))
    if rows:
        written.extend(write_margin_tables(rows, out))
    md = out / "sweep_summary.md"
    md.write_text("```\n" + summary_text(data) + "\n```\n", encoding="utf-8")
    written.append(md)
    return [str(p) for p in written]


def _gain_lines(data: SweepData, a: Axis, out, stats) -> Path:
    """A one-axis gain sweep: each statistic against the gain, one line per variant."""
    fig, axs = plt.subplots(len(stats), 1, figsize=(6.4, 2.6 * len(stats)), sharex=True, squeeze=False)
    colors = run_colors([_label(v) for v in data.variants])
    x = np.asarray(a.values) * a.display_factor
    for ax, s in zip(axs[:, 0], stats, strict=True):
        st = Statistic.parse(s, data.channels)
        for v in data.variants:
            ax.plot(x, data.values(st, v), "o-", color=colors[_label(v)], label=_label(v))
        if st.stat == "failure":
            f = data.failure
            for v in data.variants:
                ax.fill_between(x, f[v]["ci_low"], f[v]["ci_high"], color=colors[_label(v)], alpha=0.18, lw=0)
        ax.set_ylabel(statistic_title(data, st), fontsize=8)
        ax.grid(alpha=0.3, lw=0.5)
        if a.scale == "log":
            ax.set_xscale("log")
        ax.legend(fontsize=7.5)
    axs[-1, 0].set_xlabel(a.label)
    fig.suptitle(f"Against {a.label} ({int(data.attrs['n_samples'])} samples per point; band: Clopper–Pearson)",
                 fontsize=10)  # fmt: skip
    fig.tight_layout()
    path = Path(out) / f"lines_{a.key}.png"
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def summary_text(data: SweepData | str | Path) -> str:
    """Design, best point per variant, the config's own point where the design holds it, margins."""
    data = read_sweep(data, per_sample=False) if not isinstance(data, SweepData) else data
    d, cfg = data.design, data.cfg
    lines = []
    axes_txt = " × ".join(f"{a.key} ({len(a.values)})" if a.values else a.key for a in d.axes)
    done = int(data.points_done.sum())
    lines.append(f"{d.kind} sweep over {axes_txt}: {done}/{d.n_points} points × {int(data.attrs['n_samples'])} samples"
                 f"{'' if data.complete else ' (INCOMPLETE)'}; common random numbers: "
                 f"{'yes' if cfg['sweep']['common_random_numbers'] else 'no (fresh samples per point)'}")  # fmt: skip
    n_bad = int((~data.stable).sum())
    if n_bad:
        lines.append(f"{n_bad} point(s) break h (c1 + k) > 1/4 (flagged in /stable)")
    primary = Statistic.parse(cfg["sweep"]["statistic"], data.channels)
    cfg_pt = _config_point(data)
    scale_keys = [a.key for a in d.axes if a.is_scale]
    for v in data.variants:
        b = data.best[v]
        ib = int(b.get("point", -1))
        f = data.failure[v]
        if ib >= 0:
            at = ", ".join(f"{a.key} = {_fmt(d.values[ib, j] * a.display_factor)}" for j, a in enumerate(d.axes))
            worst = f" (worst case over {', '.join(scale_keys)})" if scale_keys else ""
            lines.append(f"{_label(v):>10}: best {primary.text} = {_fmt(b.get('value', np.nan))}{worst} at {at} "
                         f"(P(failure) {f['p'][ib]:.3g} [{f['ci_low'][ib]:.3g}, {f['ci_high'][ib]:.3g}])")  # fmt: skip
        else:
            lines.append(f"{_label(v):>10}:")
        if cfg_pt is not None:
            val = data.values(primary, v)[cfg_pt]
            rank = int(np.sum(data.values(primary, v)[data.points_done] < val)) + 1
            lines.append(f"{'':>10}  as configured: {primary.text} = {_fmt(val)}, P(failure) {f['p'][cfg_pt]:.3g} "
                         f"[{f['ci_low'][cfg_pt]:.3g}, {f['ci_high'][cfg_pt]:.3g}], rank {rank}/{done}")  # fmt: skip
    for r in margin_rows(data):
        held = ", ".join(f"{k} = {_fmt(v)}" for k, v in r["held"].items())
        ib = int(data.best[r["variant"]].get("point", -1))
        at_best = ib >= 0 and all(np.isclose(d.column(k)[ib], val) for k, val in r["held"].items())
        if len(d.axes) <= 2 or at_best:  # more axes: the margin at the best gains only (all in margins.md)
            lines.append(f"{_label(r['variant']):>10}: margin in {r['label']} (P(failure) ≤ {r['level']:g})"
                         f"{' at ' + held if held else ''}: {_margin_text(r)}")  # fmt: skip
    return "\n".join(lines)


def _config_point(data: SweepData) -> int | None:
    """Index of the design point whose values equal the config's own (gains as configured, scales 1)."""
    d = data.design
    target = []
    for a in d.axes:
        v = _config_value(data, a)
        if v is None:
            return None
        target.append(v)
    hit = np.flatnonzero(np.all(np.isclose(d.values, np.asarray(target)[None, :], rtol=1e-9, atol=0), axis=1))
    return int(hit[0]) if hit.size else None
