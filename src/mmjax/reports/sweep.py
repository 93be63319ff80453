"""Report of a sweep results file: every figure and table, and the printable summary.

- `report_sweep`: heatmaps (`mmjax.reports.heatmaps`), lines along the uncertainty scales and
  gains (`mmjax.reports.scale_lines`), robustness margins (`mmjax.reports.margins`) and
  ``sweep_summary.md`` for a results file; `summary_text`: the printable summary.

The figure and table functions of those modules are importable from here as well.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from mmjax.domain.choices import variant_label
from mmjax.domain.specs import Statistic
from mmjax.reports.document import Document, Figure, Section, Table, condition_rows, provenance, report_folder
from mmjax.reports.heatmaps import CMAP, heatmap, stability_boundary_mesh
from mmjax.reports.margins import margin_figure, margin_rows, margin_text, write_margin_tables
from mmjax.reports.scale_lines import bootstrap_band, gain_lines, scale_lines
from mmjax.reports.style import conditions_caption
from mmjax.reports.sweep_common import STAT_WORDS, as_sweep, config_value, format_value, held_text, statistic_title
from mmjax.store.laws import read_laws
from mmjax.store.sweep import SweepData, read_sweep

__all__ = [
    "CMAP",
    "STAT_WORDS",
    "bootstrap_band",
    "heatmap",
    "margin_figure",
    "margin_rows",
    "report_sweep",
    "scale_lines",
    "stability_boundary_mesh",
    "statistic_title",
    "summary_text",
    "write_margin_tables",
]


def report_sweep(path, out_dir=None) -> list[str]:
    """Heatmaps (every pair of axes × every configured statistic), lines and margins along the
    uncertainty scales, and ``sweep_summary.md``. Returns the paths written."""
    return [str(p) for p in document(path, out_dir).files]


def _figures(data: SweepData, out: Path) -> tuple[list, list, list]:
    """(heatmaps, lines, margin figures) of a sweep, drawn into `out`."""
    d = data.design
    cfg = data.cfg
    stats = list(dict.fromkeys([cfg.sweep.statistic, *cfg.sweep.statistics]))
    heat, lines, margins = [], [], []
    keys = [a.key for a in d.axes]
    for x, y in itertools.combinations(keys, 2):
        # gains on x (c1 before k), scales on y
        ax_x, ax_y = d.axes[keys.index(x)], d.axes[keys.index(y)]
        if ax_x.is_scale and not ax_y.is_scale:
            x, y = y, x
        for s in stats:
            heat.append(heatmap(data, s, x, y, out))
    rows = margin_rows(data)
    if d.grid_shape is not None:
        for a in d.axes:
            if a.is_scale and len(a.values) >= 2:
                lines.append(scale_lines(data, a.key, out))
                for b in d.axes:
                    if b.key != a.key and len(b.values) >= 2:
                        p = margin_figure(data, rows, a.key, b.key, out)
                        if p is not None:
                            margins.append(p)
        if len(d.axes) == 1 and not d.axes[0].is_scale:
            lines.append(gain_lines(data, d.axes[0], out, stats))
    return heat, lines, margins


def document(path, out_dir=None) -> Document:
    """The report of a ``sweep.h5``: conditions, design, best and configured points with P(failure),
    margins, heatmaps, lines, margin figures (drawn), ``sweep_summary.md`` and ``margins.md``."""
    data = read_sweep(path)
    out = report_folder(path, out_dir)
    d, cfg = data.design, data.cfg
    n = int(data.attrs["n_samples"])
    done = int(data.points_done.sum())
    samples = f"{n} per point × {done}/{d.n_points} points" + ("" if data.complete else " (INCOMPLETE)")
    axes_txt = "; ".join(
        f"{a.label}: " + (", ".join(format_value(v * a.display_factor) for v in a.values) if a.values else f"{a.range}")
        for a in d.axes
    )
    conditions = condition_rows(cfg, samples, laws=read_laws(data.attrs)) + [
        ("design", f"{d.kind} over {' × '.join(a.key for a in d.axes)}; {axes_txt}"),
        (
            "statistic",
            f"{cfg.sweep.statistic} (the best point minimizes it; "
            f"common random numbers: {'yes' if cfg.sweep.common_random_numbers else 'no'})",
        ),
    ]
    heat, lines, margin_figs = _figures(data, out)
    points = point_table(data)
    rows = margin_rows(data)
    tables = []
    if rows:
        tables.append(
            Table(
                ["variant", "axis", "other axes", "level", "margin [lo, hi]"],
                [
                    [
                        variant_label(r["variant"]),
                        r["label"],
                        held_text(r["held"]) or "—",
                        f"{r['level']:g}",
                        margin_text(r),
                    ]
                    for r in rows
                ],
                "Largest uncertainty scale with P(failure) ≤ level; [lo, hi] from the Clopper–Pearson "
                "bounds (lo certified, hi not yet refuted); ≥: no scale run failed",
                align="lllrl",
            )
        )
    cap = conditions_caption(cfg, n)
    sections = [Section("Best and configured points", tables=[points])]
    if tables:
        sections.append(Section("Robustness margins", tables=tables))
    sections += [
        Section(
            "Heatmaps",
            [f"One panel per variant; the other axes held at each variant's best point. {cap}."],
            figures=[Figure(p, _caption(p)) for p in heat],
        ),
        Section("Along the uncertainty scales", figures=[Figure(p, _caption(p)) for p in lines]),
        Section("Margin figures", figures=[Figure(p, _caption(p)) for p in margin_figs]),
    ]
    sections = [s for s in sections if s.tables or s.figures]
    doc = Document(f"Sweep: {cfg.run.name}", "sweep", Path(path), conditions, None, sections, provenance(data.attrs))
    files = [*heat, *lines, *margin_figs]
    if rows:
        files.extend(write_margin_tables(rows, out))
    md = out / "sweep_summary.md"
    body = [doc.header_markdown(), "## Best and configured points", "", points.markdown()]
    if tables:
        body += ["## Robustness margins", "", tables[0].markdown()]
    md.write_text("\n".join(body), encoding="utf-8")
    doc.files = [*files, md]
    return doc


def _caption(path) -> str:
    """What a sweep figure shows, from its file name."""
    stem = Path(path).stem
    kind, _, rest = stem.partition("_")
    words = {
        "heatmap": "Heatmap (star: the best point of the statistic shown; circle: as configured; green: the "
        "failure spec where it falls on the axes).",
        "lines": "P(failure) and the statistic along the axis, with their intervals.",
        "margin": "Robustness margin: the largest scale with P(failure) ≤ level, with its interval.",
    }
    return f"{words.get(kind, '')} ({rest})" if kind in words else stem


def point_table(data: SweepData) -> Table:
    """Per variant: the best point and the config's own point, with the statistic and P(failure) [CI]."""
    d, cfg = data.design, data.cfg
    primary = Statistic.parse(cfg.sweep.statistic, data.channels)
    cfg_pt = _config_point(data)
    done = int(data.points_done.sum())
    scale_keys = [a.key for a in d.axes if a.is_scale]
    worst = f" (worst over {', '.join(scale_keys)})" if scale_keys else ""
    rows = []
    for v in data.variants:
        f = data.failure[v]
        vals = data.values(primary, v)
        for what, ip in (("best", int(data.best[v].get("point", -1))), ("as configured", cfg_pt)):
            if ip is None or ip < 0:
                continue
            at = ", ".join(
                f"{a.key} = {format_value(d.values[ip, j] * a.display_factor)}" for j, a in enumerate(d.axes)
            )
            rank = int(np.sum(vals[data.points_done] < vals[ip])) + 1
            value = data.best[v].get("value", np.nan) if what == "best" and scale_keys else vals[ip]
            rows.append(
                [
                    variant_label(v),
                    what,
                    at,
                    format_value(value),
                    f"{f['k'][ip]}/{f['n'][ip]}",
                    f"{f['p'][ip]:.3g}",
                    f"[{f['ci_low'][ip]:.3g}, {f['ci_high'][ip]:.3g}]",
                    f"{rank}/{done}",
                ]
            )
    heads = [
        "variant",
        "point",
        "at",
        f"{primary.text}{worst}",
        "failures",
        f"P({cfg.mc.failure})",
        f"{100 * cfg.mc.confidence:g} % Clopper–Pearson",
        "rank",
    ]
    return Table(heads, rows, align="lll" + "r" * 5)


def summary_text(data: SweepData | str | Path) -> str:
    """Design, best point per variant, the config's own point where the design holds it, margins."""
    data = as_sweep(data, per_sample=False)
    d, cfg = data.design, data.cfg
    lines = []
    axes_txt = " × ".join(f"{a.key} ({len(a.values)})" if a.values else a.key for a in d.axes)
    done = int(data.points_done.sum())
    lines.append(
        f"{d.kind} sweep over {axes_txt}: {done}/{d.n_points} points × {int(data.attrs['n_samples'])} samples"
        f"{'' if data.complete else ' (INCOMPLETE)'}; common random numbers: "
        f"{'yes' if cfg.sweep.common_random_numbers else 'no (fresh samples per point)'}"
    )
    n_bad = int((~data.stable).sum())
    if n_bad:
        lines.append(f"{n_bad} point(s) break h (c1 + k) > 1/4 (flagged in /stable)")
    primary = Statistic.parse(cfg.sweep.statistic, data.channels)
    cfg_pt = _config_point(data)
    scale_keys = [a.key for a in d.axes if a.is_scale]
    for v in data.variants:
        b = data.best[v]
        ib = int(b.get("point", -1))
        f = data.failure[v]
        if ib >= 0:
            at = ", ".join(
                f"{a.key} = {format_value(d.values[ib, j] * a.display_factor)}" for j, a in enumerate(d.axes)
            )
            worst = f" (worst case over {', '.join(scale_keys)})" if scale_keys else ""
            lines.append(
                f"{variant_label(v):>10}: best {primary.text} = {format_value(b.get('value', np.nan))}{worst} "
                f"at {at} (P(failure) {f['p'][ib]:.3g} "
                f"[{f['ci_low'][ib]:.3g}, {f['ci_high'][ib]:.3g}])"
            )
        else:
            lines.append(f"{variant_label(v):>10}:")
        if cfg_pt is not None:
            val = data.values(primary, v)[cfg_pt]
            rank = int(np.sum(data.values(primary, v)[data.points_done] < val)) + 1
            lines.append(
                f"{'':>10}  as configured: {primary.text} = {format_value(val)}, "
                f"P(failure) {f['p'][cfg_pt]:.3g} [{f['ci_low'][cfg_pt]:.3g}, {f['ci_high'][cfg_pt]:.3g}], "
                f"rank {rank}/{done}"
            )
    for r in margin_rows(data):
        held = held_text(r["held"])
        ib = int(data.best[r["variant"]].get("point", -1))
        at_best = ib >= 0 and all(np.isclose(d.column(k)[ib], val) for k, val in r["held"].items())
        if len(d.axes) <= 2 or at_best:  # more axes: the margin at the best gains only (all in margins.md)
            lines.append(
                f"{variant_label(r['variant']):>10}: margin in {r['label']} (P(failure) ≤ {r['level']:g})"
                f"{' at ' + held if held else ''}: {margin_text(r)}"
            )
    return "\n".join(lines)


def _config_point(data: SweepData) -> int | None:
    """Index of the design point whose values equal the config's own (gains as configured, scales 1)."""
    d = data.design
    target = []
    for a in d.axes:
        v = config_value(data, a)
        if v is None:
            return None
        target.append(v)
    hit = np.flatnonzero(np.all(np.isclose(d.values, np.asarray(target)[None, :], rtol=1e-9, atol=0), axis=1))
    return int(hit[0]) if hit.size else None
