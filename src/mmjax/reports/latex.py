"""Tables for papers: a table (headers, rows of cells) as a LaTeX ``booktabs`` tabular.

The same rows as the Markdown and CSV formatters (``percentiles.md``/``.csv``, ``compare.md``), one more
formatter: ``\\toprule``, ``\\midrule``, ``\\bottomrule``, text escaped for LaTeX (``_ % & # $ { } ~ ^ \\``,
``< >`` and the few Unicode signs the reports use), numbers to 4 significant digits with powers of ten
as ``$1.234\\times10^{-5}$``. A ``unit`` column goes into the headers: where every row has one unit, into
the header of each number column (``mean [m]``), else beside the row's metric (``rms_z1_late [m]``).
Needs ``\\usepackage{booktabs}`` in the paper's preamble (and ``\\usepackage[T1]{fontenc}`` as usual).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "<": r"\textless{}",
    ">": r"\textgreater{}",
    "−": "$-$",
    "—": "---",
    "–": "--",
    "…": r"\ldots{}",
    "×": r"$\times$",
    "±": r"$\pm$",
    "ψ": r"$\psi$",
    "·": r"$\cdot$",
}
_SPECIAL = re.compile("|".join(re.escape(k) for k in SPECIAL))


def escape(text) -> str:
    """`text` as LaTeX text: every character special to LaTeX escaped."""
    return _SPECIAL.sub(lambda m: SPECIAL[m.group()], str(text))


def number(v: float, digits: int = 4) -> str:
    """A float to `digits` significant digits (as the Markdown tables), exponents as powers of ten;
    NaN: ``--`` (no finite value), ±inf: ``$\\infty$``."""
    if math.isnan(v):
        return "--"
    if math.isinf(v):
        return r"$\infty$" if v > 0 else r"$-\infty$"
    text = f"{v:.{digits}g}"
    mantissa, e, exponent = text.partition("e")
    return f"${mantissa}\\times10^{{{int(exponent)}}}$" if e else text


def cell(v) -> str:
    """One cell: a float by `number`, anything else escaped text."""
    return number(v) if isinstance(v, float) else escape(v)


def units_in_headers(
    headers: Sequence[str], rows: Sequence[Sequence], align: str, label: str = "metric"
) -> tuple[list[str], list[list], str]:
    """(headers, rows, align) with the ``unit`` column moved into the headers: one unit for every row ->
    ``[unit]`` after each right-aligned (number) column's header; else after the `label` column's cells.
    A table without a ``unit`` column is returned as it is."""
    headers, rows = list(headers), [list(r) for r in rows]
    if "unit" not in headers:
        return headers, rows, align
    j = headers.index("unit")
    units = {str(r[j]) for r in rows}
    tag = lambda u: f" [{u}]" if u else ""  # noqa: E731
    if len(units) == 1:
        (u,) = units
        headers = [h + tag(u) if a == "r" else h for h, a in zip(headers, align, strict=True)]
    elif label in headers:
        i = headers.index(label)
        for r in rows:
            r[i] = f"{r[i]}{tag(str(r[j]))}"
    drop = lambda xs: [x for k, x in enumerate(xs) if k != j]  # noqa: E731
    return drop(headers), [drop(r) for r in rows], "".join(drop(list(align)))


def booktabs(headers: Sequence[str], rows: Sequence[Sequence], align: str = "", caption: str = "") -> str:
    """A ``table`` with a ``booktabs`` tabular: `headers`, then `rows` (floats by `number`, the rest
    escaped); `align`: one letter per column, ``l`` or ``r`` (default: the first left, the rest right);
    `caption` (escaped) above it, if given."""
    align = align or "l" + "r" * (len(headers) - 1)
    if len(align) != len(headers) or any(len(r) != len(headers) for r in rows):
        raise ValueError(
            f"booktabs: {len(headers)} headers, align {align!r} and rows of "
            f"{sorted({len(r) for r in rows})} cells do not match"
        )

    def line(cells) -> str:  # "{}" first: a row starting with "[" is not read as \\[...] or \midrule[...]
        text = " & ".join(cells)
        return ("{}" if text.startswith("[") else "") + text + r" \\"

    body = [r"\begin{table}[htbp]", r"\centering"]
    if caption:
        body.append(rf"\caption{{{escape(caption)}}}")
    body += [rf"\begin{{tabular}}{{{align}}}", r"\toprule", line(escape(h) for h in headers), r"\midrule"]
    body += [line(cell(v) for v in r) for r in rows]
    body += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(body) + "\n"
