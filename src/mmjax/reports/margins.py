"""Robustness margins of sweep results: the largest uncertainty scale at which P(failure) stays
under ``sweep.failure_level``, with its interval, per variant and per value of the other axes.

- `margin_rows`: the margins of every uncertainty-scale axis of a grid; `margin_text`: one as text.
- `write_margin_tables`: ``margins.md`` and ``margins.csv``.
- `margin_figure`: the margin against another axis (e.g. against the observer bandwidth).
"""

from __future__ import annotations

import csv
import textwrap
from pathlib import Path

import numpy as np

from mmjax.analysis.margins import robustness_margin
from mmjax.domain.choices import variant_label
from mmjax.reports.style import add_caption, conditions_caption, new_figure, run_colors, save_figure
from mmjax.reports.sweep_common import best_grid_index, format_value, held_text, lines_along
from mmjax.store.sweep import SweepData


def margin_rows(data: SweepData) -> list[dict]:
    """Robustness margins for every uncertainty-scale axis of a grid, per variant and other-axis values."""
    d = data.design
    if d.grid_shape is None:
        return []
    level = data.cfg.sweep.failure_level
    conf = data.cfg.mc.confidence
    rows = []
    for j, a in enumerate(d.axes):
        if not a.is_scale or len(a.values) < 2:
            continue
        for v in data.variants:
            f = data.failure[v]
            for held, pts in lines_along(data, j):
                if not data.points_done[pts].all():
                    continue
                m = robustness_margin(np.asarray(a.values), f["k"][pts], f["n"][pts], level, conf)
                rows.append(
                    dict(
                        variant=v,
                        axis=a.key,
                        label=a.label,
                        held=held,
                        level=level,
                        estimate=m.estimate * a.display_factor,
                        lo=m.lo * a.display_factor,
                        hi=m.hi * a.display_factor,
                        censored=m.censored,
                        smallest=min(a.values) * a.display_factor,
                        samples=int(data.attrs["n_samples"]),
                    )
                )
    return rows


def margin_text(r: dict) -> str:
    """'0.3 [0.2, 0.4]', '≥ 0.5 [0.3, 0.5]' (no scale run failed) or 'none: ... already at 0 [—, 0.1]'."""
    if np.isfinite(r["estimate"]):
        est = ("≥ " if r["censored"] else "") + format_value(r["estimate"])
    else:
        est = f"none (P > {r['level']:g} already at {format_value(r.get('smallest', np.nan))})"
    return f"{est} [{format_value(r['lo'])}, {format_value(r['hi'])}]"


def write_margin_tables(rows: list[dict], out_dir) -> tuple[Path, Path]:
    """``margins.md`` and ``margins.csv`` of `margin_rows`."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md = [
        "## Robustness margins",
        "",
        "Largest uncertainty scale at which P(failure) ≤ level; [lo, hi] from the Clopper–Pearson "
        "upper / lower bounds at every scale up to it (lo: certified, hi: not yet refuted); "
        "≥: no scale run failed; —: no scale qualifies.",
        "",
        "| variant | axis | other axes | level | margin [lo, hi] |",
        "|---|---|---|---:|---|",
    ]
    for r in rows:
        held = held_text(r["held"]) or "—"
        md.append(f"| {variant_label(r['variant'])} | {r['label']} | {held} | {r['level']:g} | {margin_text(r)} |")
    md_path = out / "margins.md"
    md_path.write_text("\n".join(md) + "\n", encoding="utf-8")
    csv_path = out / "margins.csv"
    with csv_path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["variant", "axis", "held", "level", "estimate", "lo", "hi", "censored", "samples"])
        for r in rows:
            held = ";".join(f"{k}={v!r}" for k, v in r["held"].items())
            w.writerow(
                [
                    r["variant"],
                    r["axis"],
                    held,
                    r["level"],
                    repr(r["estimate"]),
                    repr(r["lo"]),
                    repr(r["hi"]),
                    r["censored"],
                    r["samples"],
                ]
            )
    return md_path, csv_path


def margin_figure(data: SweepData, rows: list[dict], scale: str, against: str, out_dir) -> Path | None:
    """Robustness margin along `scale` against grid axis `against` (other axes at the best point), per variant."""
    d = data.design
    keys = [a.key for a in d.axes]
    ax_a = d.axes[keys.index(against)]
    sc = d.axes[keys.index(scale)]
    fig = new_figure((7.2, 4.8))
    ax = fig.subplots()
    colors = run_colors([variant_label(v) for v in data.variants])
    drawn = False
    nones = []
    conf_word = f"{100 * data.cfg.mc.confidence:g} % Clopper–Pearson"
    for v in data.variants:
        rs = [r for r in rows if r["variant"] == v and r["axis"] == scale]
        if len(keys) > 2:
            bm = best_grid_index(data, v)
            rest = {a.key: a.values[bm[i]] for i, a in enumerate(d.axes) if a.key not in (scale, against)}
            rs = [r for r in rs if all(r["held"][k] == val for k, val in rest.items())]
        if not rs:
            continue
        xa = np.array([r["held"][against] for r in rs]) * ax_a.display_factor
        est, lo, hi = (np.array([r[k] for r in rs]) for k in ("estimate", "lo", "hi"))
        c = colors[variant_label(v)]
        ax.plot(xa, est, "o-", color=c, lw=1.6, label=f"{variant_label(v)} (band: {conf_word})")
        ok = np.isfinite(est) & np.isfinite(hi)  # lo not finite: nothing certified, the band starts at 0
        ax.fill_between(
            xa, np.where(ok, np.nan_to_num(lo, nan=0.0), np.nan), np.where(ok, hi, np.nan), color=c, alpha=0.18, lw=0
        )
        none = ~np.isfinite(est)
        if none.any():  # no margin is not a margin of 0: drawn in the strip below the axis, apart
            nones.append((xa[none], c, variant_label(v)))
        cens = np.array([r["censored"] for r in rs])
        if cens.any():
            ax.plot(
                xa[cens],
                est[cens],
                "^",
                color=c,
                ms=9,
                ls="",
                label=f"{variant_label(v)}: no failure up to the largest scale",
            )
        drawn = True
    if not drawn:
        return None
    if ax_a.scale == "log":
        ax.set_xscale("log")
    ax.set_xlabel(ax_a.label)
    ax.set_ylabel(f"margin: largest {sc.label}\nwith P(failure) ≤ {data.cfg.sweep.failure_level:g}", fontsize=9)
    top = max(ax.get_ylim()[1], 1e-9)
    if nones:
        strip = -0.14 * top
        ax.axhspan(strip, 0, color="0.88", lw=0)
        ax.text(
            0.995,
            strip / 2,
            "no margin ",
            transform=ax.get_yaxis_transform(),
            va="center",
            ha="right",
            fontsize=7.5,
            color="0.3",
        )
        for xs, c, lab in nones:
            ax.plot(
                xs,
                np.full(xs.size, strip / 2),
                "x",
                color=c,
                ms=8,
                mew=1.8,
                ls="",
                label=f"{lab}: no margin (P(failure) > level already at the smallest scale)",
            )
        ax.set_ylim(strip, top)
    else:
        ax.set_ylim(0, top)
    ax.grid(alpha=0.3, lw=0.5, which="both")
    ax.legend(fontsize=8)
    title = f"Robustness margin in {sc.label} against {ax_a.label}"
    n = int(data.attrs["n_samples"])
    ax.set_title(textwrap.fill(title, 70) + f"\n(band: {conf_word}, {n} samples per point)", fontsize=10)
    add_caption(fig, conditions_caption(data.cfg), width=110)
    return save_figure(fig, Path(out_dir) / f"margin_{scale}_vs_{against}.png")
