"""A `Document` as one vector PDF (matplotlib PdfPages): text pages (conditions, P(failure), tables,
provenance), then every figure as drawn (vector, so a page or the PDF beside each PNG drops into LaTeX)."""

from __future__ import annotations

import textwrap
from pathlib import Path

from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure

from mmjax.reports.document import Document, Table
from mmjax.store.files import atomic_file

PAGE = (8.27, 11.69)  # A4 portrait, inches
LINES_PER_PAGE = 100
WIDTH = 136  # characters per line at the page font size (6.2 pt monospace on A4)


def _table_lines(t: Table) -> list[str]:
    cols = [t.headers, *t.rows]
    w = [max(len(str(r[j])) for r in cols) for j in range(len(t.headers))]
    al = t.align or "l" + "r" * (len(t.headers) - 1)

    def fmt(r):
        return "  ".join(str(c).rjust(w[j]) if al[j] == "r" else str(c).ljust(w[j]) for j, c in enumerate(r))

    out = [t.caption] if t.caption else []
    if any(t.headers):
        out += [fmt(t.headers), "  ".join("-" * x for x in w)]
    return out + [fmt(r) for r in t.rows]


def text_lines(doc: Document) -> list[str]:
    """The report's text as lines of monospace text (what the PDF's first pages show)."""
    out = [doc.title, f"{doc.kind} results file {doc.source}", "", "CONDITIONS"]
    for k, v in doc.conditions:
        wrapped = textwrap.wrap(v, WIDTH - 22) or [""]
        out += [f"  {k:<19} {wrapped[0]}"] + [f"  {'':<19} {x}" for x in wrapped[1:]]
    if doc.failure is not None:
        out += ["", "P(FAILURE)"] + ["  " + x for x in _table_lines(doc.failure)]
    for s in doc.sections:
        if not s.text and not s.tables:
            continue
        out += ["", s.title.upper()]
        for p in s.text:
            out += ["  " + x for x in textwrap.wrap(p, WIDTH - 2)]
        for t in s.tables:
            out += ["  " + x for x in _table_lines(t)] + [""]
    out += ["", "PROVENANCE"] + [f"  {k:<19} {v}" for k, v in doc.provenance.items()]
    return out


def write_pdf(doc: Document, figures: list, path) -> Path:
    """Text pages, then the open matplotlib `figures` (see `mmjax.reports.style.keep_figures`), to `path`."""
    path = Path(path)
    lines = text_lines(doc)
    with atomic_file(path) as tmp, PdfPages(tmp) as pdf:
        for i in range(0, len(lines), LINES_PER_PAGE):
            fig = Figure(figsize=PAGE)
            chunk = [x if len(x) <= WIDTH else x[: WIDTH - 1] + "…" for x in lines[i : i + LINES_PER_PAGE]]
            fig.text(0.05, 0.97, "\n".join(chunk), family="monospace", fontsize=6.2, va="top", ha="left")
            pdf.savefig(fig)
        for fig in figures:
            pdf.savefig(fig)
    return path
