"""Figures and tables from results files (host side: matplotlib figures without pyplot, NumPy, SciPy).

`report(path, out_dir, formats)` draws the report of any results file (simulate, Monte
Carlo, sweep, tune, worst case, sensitivity) from the file alone: figures (PNG), markdown tables, ``report.html``
(self-contained) and ``report.pdf`` (vector; a PDF beside each PNG too). A kind of results
file supplies a `Document` builder (`DOCUMENTS`, `register_document`); `summary(path)` is
its printable summary.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

from mmjax.reports import compare, montecarlo, rare, sensitivity, simulation, sweep, tune, worst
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
from mmjax.reports.simulation import summary_text as simulation_summary
from mmjax.reports.style import keep_figures, resolution
from mmjax.reports.sweep import report_sweep
from mmjax.reports.tune import loss_curve_figure, report_tune
from mmjax.reports.worst import report_worst
from mmjax.store.files import file_kind
from mmjax.store.simulation import read_simulation

# results-file kind -> (path, out_dir) -> Document (drawing its figures and markdown tables)
DOCUMENTS = {"mmjax.simulate": simulation.document, "mmjax.mc": montecarlo.document, "mmjax.sweep": sweep.document,
             "mmjax.tune": tune.document, "mmjax.worst": worst.document,
             "mmjax.sensitivity": sensitivity.document, "mmjax.rare": rare.document}  # fmt: skip
FORMATS = ("html", "pdf", "md")


def register_document(kind: str, builder) -> None:
    """Give results files of `kind` (their ``kind`` attribute) a report: `builder(path, out_dir) -> Document`."""
    DOCUMENTS[kind] = builder


def parse_formats(formats) -> tuple[str, ...]:
    """'html,pdf' or a sequence of names -> the formats, checked against `FORMATS` (ValueError names them)."""
    names = [f.strip().lower() for f in (formats.split(",") if isinstance(formats, str) else formats)]
    bad = [f for f in names if f not in FORMATS]
    if bad or not names:
        raise ValueError(f"--format: unknown report format(s) {', '.join(map(repr, bad)) or '(none given)'}; "
                         f"allowed: {', '.join(FORMATS)} (comma-separated)")  # fmt: skip
    return tuple(dict.fromkeys(names))


def report(path, out_dir=None, formats=FORMATS, dpi: float | None = None) -> list[str]:
    """The report of a results file (written next to it unless `out_dir`): figures (PNG at `dpi`, default
    `style.DPI`) and markdown tables, ``report.html`` if "html" in `formats`, ``report.pdf`` (and a vector
    PDF beside each PNG) if "pdf". "md" alone writes the figures and tables only. Returns the paths written."""
    build = DOCUMENTS[file_kind(path)]
    out = report_folder(path, out_dir)
    return _write(lambda: build(Path(path), out), formats, dpi, out)


def _write(build, formats, dpi, out: Path) -> list[str]:
    """Draw the `Document` of `build()` and write it in `formats` into `out`; returns the paths."""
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


def report_comparison(paths, out_dir=None, variants=None, formats=FORMATS, dpi: float | None = None,
                      comparison=None) -> list[str]:  # fmt: skip
    """The comparison report of variants of one ``mc.h5``, or of two ``mc.h5`` on the same samples
    (`mmjax.reports.compare.document`; `comparison`: its `compare_runs`, if made), in ``compare/`` beside
    the first file unless `out_dir`: figures, ``compare.md``, ``compare.csv``, ``report.html``,
    ``report.pdf``. Returns the paths written."""
    first = Path(paths if isinstance(paths, (str, Path)) else paths[0])
    out = Path(out_dir) if out_dir is not None else first.parent / "compare"
    out.mkdir(parents=True, exist_ok=True)
    return _write(lambda: compare.document(paths, out, variants, comparison=comparison), formats, dpi, out)


def summary(path) -> str:
    """The printable summary of a results file of any kind."""
    kind = file_kind(path)
    if kind == "mmjax.simulate":
        data = read_simulation(path)
        return simulation_summary(data.cfg, data.channels, data.metrics)
    return {"mmjax.mc": montecarlo.summary_text, "mmjax.sweep": sweep.summary_text,
            "mmjax.tune": tune.summary_text, "mmjax.worst": worst.summary_text,
            "mmjax.sensitivity": sensitivity.summary_text, "mmjax.rare": rare.summary_text}[kind](path)  # fmt: skip


__all__ = [
    "DOCUMENTS",
    "FORMATS",
    "Document",
    "parse_formats",
    "register_document",
    "render_html",
    "write_html",
    "write_pdf",
    "heatmap",
    "loss_curve_figure",
    "margin_rows",
    "percentile_table_markdown",
    "report",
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
    "summary",
    "write_percentile_tables",
]
