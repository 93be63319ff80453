"""Figures and tables from results files (host side: matplotlib figures without pyplot, NumPy, SciPy).

Each kind of results file has a `Document` builder here (``<kind>.document(path, out_dir)``: its figures
and markdown tables) and a printable summary (``<kind>.summary_text(path)``); the table of job kinds
(`mmjax.kinds`) names them. `write_report(build, formats, dpi, out)` writes a document's figures (PNG),
markdown tables, ``report.html`` (self-contained) and ``report.pdf`` (vector; a PDF beside each PNG too);
`mmjax.report(path)` does so for any results file from the file alone.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

from mmjax.reports import compare
from mmjax.reports.document import Document, report_folder
from mmjax.reports.heatmaps import heatmap, stability_boundary_mesh
from mmjax.reports.histograms import percentile_table_markdown, robustness_histograms, write_percentile_tables
from mmjax.reports.html import render_html, write_html
from mmjax.reports.margins import margin_rows
from mmjax.reports.montecarlo import report_mc
from mmjax.reports.pdf import write_pdf
from mmjax.reports.rare import report_rare
from mmjax.reports.scale_lines import scale_lines
from mmjax.reports.sensitivity import report_sensitivity
from mmjax.reports.simulation import report_simulation, simulation_figures
from mmjax.reports.style import keep_figures, resolution
from mmjax.reports.sweep import report_sweep
from mmjax.reports.tune import loss_curve_figure, report_tune
from mmjax.reports.worst import report_worst

FORMATS = ("html", "pdf", "md")


def parse_formats(formats) -> tuple[str, ...]:
    """'html,pdf' or a sequence of names -> the formats, checked against `FORMATS` (ValueError names them)."""
    names = [f.strip().lower() for f in (formats.split(",") if isinstance(formats, str) else formats)]
    bad = [f for f in names if f not in FORMATS]
    if bad or not names:
        raise ValueError(
            f"--format: unknown report format(s) {', '.join(map(repr, bad)) or '(none given)'}; "
            f"allowed: {', '.join(FORMATS)} (comma-separated)"
        )
    return tuple(dict.fromkeys(names))


def write_report(build, formats, dpi: float | None, out: Path) -> list[str]:
    """Draw the `Document` of `build()` and write it into `out`: figures (PNG at `dpi`, default `style.DPI`) and
    markdown tables, ``report.html`` if "html" in `formats`, ``report.pdf`` (and a vector PDF beside each PNG)
    if "pdf" ("md" alone: the figures and tables only); returns the paths written."""
    formats = parse_formats(formats)
    with resolution(dpi), keep_figures() if "pdf" in formats else contextlib.nullcontext([]) as figs:
        doc = build()
        files = [Path(p) for p in doc.files]
        if "pdf" in formats:
            files += [p.with_suffix(".pdf") for p in files if p.suffix == ".png"]
            files.append(write_pdf(doc, figs, out / "report.pdf"))
    if "html" in formats:
        files.append(write_html(doc, out / "report.html"))
    return [str(p) for p in files]


def report_comparison(
    paths, out_dir=None, variants=None, formats=FORMATS, dpi: float | None = None, comparison=None
) -> list[str]:
    """The comparison report of variants of one ``mc.h5``, or of two ``mc.h5`` on the same samples
    (`mmjax.reports.compare.document`; `comparison`: its `compare_runs`, if made), in ``compare/`` beside
    the first file unless `out_dir`: figures, ``compare.md``, ``compare.csv``, ``report.html``,
    ``report.pdf``. Returns the paths written."""
    first = Path(paths if isinstance(paths, (str, Path)) else paths[0])
    out = Path(out_dir) if out_dir is not None else first.parent / "compare"
    out.mkdir(parents=True, exist_ok=True)
    return write_report(lambda: compare.document(paths, out, variants, comparison=comparison), formats, dpi, out)


__all__ = [
    "FORMATS",
    "Document",
    "parse_formats",
    "report_folder",
    "render_html",
    "write_html",
    "write_pdf",
    "heatmap",
    "loss_curve_figure",
    "margin_rows",
    "percentile_table_markdown",
    "report_comparison",
    "report_mc",
    "report_rare",
    "report_simulation",
    "report_sweep",
    "report_sensitivity",
    "report_tune",
    "report_worst",
    "robustness_histograms",
    "scale_lines",
    "simulation_figures",
    "stability_boundary_mesh",
    "write_percentile_tables",
    "write_report",
]
