"""A `Document` as one self-contained HTML page (figures embedded as base64 PNG, stdlib `html` escaping)."""

from __future__ import annotations

import base64
import html
from pathlib import Path

from mmjax.reports.document import Document, Figure, Table
from mmjax.store.files import atomic_file

CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 0 auto; max-width: 1180px;
       padding: 1.2em 2em 3em; color: #222; line-height: 1.4; }
h1 { font-size: 1.55em; margin-bottom: 0.1em; } h2 { font-size: 1.2em; border-bottom: 1px solid #ccc;
     padding-bottom: 0.15em; margin-top: 1.8em; }
.source { color: #666; font-size: 0.9em; margin-top: 0; }
nav { font-size: 0.9em; margin: 0.6em 0 1em; } nav a { margin-right: 1em; }
table { border-collapse: collapse; margin: 0.5em 0 1em; font-size: 0.86em; }
th, td { border: 1px solid #d4d4d4; padding: 0.22em 0.6em; vertical-align: top; }
th { background: #f0f3f7; } td.r { text-align: right; font-variant-numeric: tabular-nums; }
table.conditions td:first-child { font-weight: 600; white-space: nowrap; background: #f7f7f7; }
caption { caption-side: top; text-align: left; color: #555; padding-bottom: 0.3em; font-size: 0.95em; }
figure { margin: 1em 0 1.6em; } figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { color: #444; font-size: 0.88em; margin-top: 0.25em; }
p.note { color: #444; } .prov td { font-family: ui-monospace, monospace; font-size: 0.95em; }
"""


def _table(t: Table, cls: str = "") -> str:
    al = t.align or "l" + "r" * (len(t.headers) - 1)
    out = [f'<table class="{cls}">' if cls else "<table>"]
    if t.caption:
        out.append(f"<caption>{html.escape(t.caption)}</caption>")
    if any(t.headers):
        out.append("<thead><tr>" + "".join(f"<th>{html.escape(str(h))}</th>" for h in t.headers) + "</tr></thead>")
    out.append("<tbody>")
    for r in t.rows:
        cells = "".join(f'<td class="{a}">{html.escape(str(c))}</td>' for a, c in zip(al, r, strict=False))
        out.append(f"<tr>{cells}</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def _figure(f: Figure) -> str:
    data = base64.b64encode(Path(f.path).read_bytes()).decode("ascii")
    alt = html.escape(f.caption or Path(f.path).stem)
    cap = f"<figcaption>{html.escape(f.caption)} <code>{html.escape(Path(f.path).name)}</code></figcaption>"
    return f'<figure><img alt="{alt}" src="data:image/png;base64,{data}">{cap}</figure>'


def _anchor(title: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in title.lower()).strip("-")


def render_html(doc: Document) -> str:
    """The page: title, conditions, P(failure), each section (text, tables, figures), provenance."""
    sections = [("Conditions", _table(Table(["", ""], [list(r) for r in doc.conditions], align="ll"), "conditions"))]
    if doc.failure is not None:
        sections.append(("P(failure)", _table(doc.failure)))
    for s in doc.sections:
        body = [f'<p class="note">{html.escape(p)}</p>' for p in s.text]
        body += [_table(t) for t in s.tables]
        body += [_figure(f) for f in s.figures]
        sections.append((s.title, "\n".join(body)))
    prov = Table(["key", "value"], [[k, str(v)] for k, v in doc.provenance.items()], align="ll")
    sections.append(("Provenance", _table(prov, "prov")))
    nav = " ".join(f'<a href="#{_anchor(t)}">{html.escape(t)}</a>' for t, _ in sections)
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(doc.title)}</title><style>{CSS}</style></head><body>",
        f"<h1>{html.escape(doc.title)}</h1>",
        f'<p class="source">{html.escape(doc.kind)} results file <code>{html.escape(str(doc.source))}</code></p>',
        f"<nav>{nav}</nav>",
    ]
    for title, body in sections:
        parts.append(f'<section id="{_anchor(title)}"><h2>{html.escape(title)}</h2>\n{body}\n</section>')
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_html(doc: Document, path) -> Path:
    """`render_html(doc)` written atomically to `path`."""
    path = Path(path)
    with atomic_file(path) as tmp:
        tmp.write_text(render_html(doc), encoding="utf-8")
    return path
