"""How every report figure is made, looks and is saved: new figures, resolution, run colours, the conditions
caption, the one figure-saving tail (PNG, and vector PDF beside it and into a collected ``report.pdf`` while one
is open).

Figures are `matplotlib.figure.Figure` objects, made without pyplot: drawing a report selects no backend, registers
no figure and changes no rcParams, so a user's own pyplot figures (inline in Jupyter) are left as they are."""

from __future__ import annotations

import contextlib
import dataclasses
import textwrap
from collections.abc import Sequence
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle
from matplotlib.text import Text
from matplotlib.transforms import ScaledTranslation

from mmjax.config import Config

DPI = 130
# one colour per usual run in every figure: SMC + NDO blue, SMC alone red (it is the worse one by design);
# default gains gray, tuned gains green (tuned is never red, which would read as "bad")
RUN_COLORS = {"SMC + NDO": "C0", "SMC alone": "C3", "default": "0.45", "tuned": "C2"}
CYCLE = ["C0", "C3", "C2", "C1", "C4", "C5", "C6", "C8", "C9", "C7"]
CAPTION_SIZE = 7.5
CAPTION_CHARS_PER_INCH = 15  # the caption wraps at this many characters per inch of figure width (7.5 pt text)
TABLE_SIZE = 8.0  # points: the text of tables drawn in figures (`draw_table`)
TABLE_LINE = 1.6  # a table line's height in font sizes (room for tight_layout to shrink the axes by a third)
TABLE_PAD = 0.09  # inches between two columns of a table
SWATCH = (0.17, 0.09)  # inches: the colour patch before a row's label


def new_figure(figsize: tuple[float, float]) -> Figure:
    """A new figure of `figsize` inches (no pyplot: not registered, no backend; `save_figure` writes it)."""
    return Figure(figsize=figsize)


def run_colors(labels: Sequence[str]) -> dict[str, str]:
    """A distinct color per run; the usual runs keep their project colors."""
    reserved = {RUN_COLORS[k] for k in labels if k in RUN_COLORS}
    out: dict[str, str] = {}
    for lab in labels:
        c = RUN_COLORS.get(lab)
        if c is None or c in out.values():
            used = set(out.values()) | reserved
            c = next((x for x in CYCLE if x not in used), "k")
        out[lab] = c
    return out


def conditions_caption(cfg: Config, samples: int | None = None, extra: str = "") -> str:
    """'horizon 2 s (default 10 s), dt 1 ms, metrics over [1, 2] s, 64 samples, failure: ...': what a
    figure was made under, for its caption."""
    sim = cfg.simulation
    T, dt, t0 = float(sim.horizon), float(sim.dt), float(sim.transient)
    paper = T < 10.0 and cfg.model.name.startswith("cart2link")  # the paper's scenario (a robot's is its own)
    parts = [
        f"model {cfg.model.name}",
        f"horizon {T:g} s" + (" (shortened; the paper: 10 s)" if paper else ""),
        f"dt {dt * 1e3:g} ms",
        f"late metrics over [{t0:g}, {T:g}] s",
    ]
    if samples is not None:
        parts.append(f"{samples} samples")
    if samples is not None:
        parts.append(f"failure: {cfg.mc.failure}")
    if extra:
        parts.append(extra)
    return "; ".join(p for p in parts if p)


def add_caption(fig, text: str, width: int | None = None) -> None:
    """The conditions line at the foot of a figure (room is made for it when saved), wrapped at `width`
    characters (default: `CAPTION_CHARS_PER_INCH` per inch of the figure's width, so it stays inside it)."""
    if width is None:
        width = int(CAPTION_CHARS_PER_INCH * fig.get_figwidth())
    if text:
        fig.text(0.005, 0.003, textwrap.fill(text, width), ha="left", va="bottom", fontsize=CAPTION_SIZE, color="0.35")
        fig.mmjax_caption_lines = textwrap.fill(text, width).count("\n") + 1


def text_width(fig, text: str, size: float, weight: str = "normal") -> float:
    """The rendered width (inches) of `text` at `size` points in `fig` (its lines' widest)."""
    if not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)  # a canvas of the figure's own, to measure with (no backend is selected)
    t = Text(0, 0, text, fontsize=size, fontweight=weight, figure=fig)
    return t.get_window_extent(fig.canvas.get_renderer()).width / fig.dpi


def wrap_to(fig, text: str, width: float, size: float) -> str:
    """`text` wrapped at spaces into lines no wider than `width` inches at `size` points where it can be
    (a single word longer than that stays whole)."""
    full = text_width(fig, text, size)
    if full <= width:
        return text
    for chars in range(max(1, int(len(text) * width / full)), 0, -1):  # from the average character's width down
        wrapped = textwrap.fill(text, chars, break_long_words=False, break_on_hyphens=False)
        if text_width(fig, wrapped, size) <= width or chars == 1:
            return wrapped
    return text


@dataclasses.dataclass
class TableLayout:
    """Where `draw_table` puts a table's texts: font size (points), column widths (inches, from the rendered
    text), the cells (wrapped), lines per row (the header first); `lines` in all, `width` in inches."""

    size: float
    widths: list
    header: list
    rows: list
    row_lines: list

    @property
    def lines(self) -> int:
        return sum(self.row_lines)

    @property
    def width(self) -> float:
        return SWATCH[0] + TABLE_PAD + sum(self.widths) + TABLE_PAD * (len(self.widths) - 1)

    def height(self) -> float:
        """Inches the table needs (its lines at `TABLE_LINE` font sizes, plus a half line of margin)."""
        return (self.lines + 0.5) * TABLE_LINE * self.size / 72


def table_layout(
    fig,
    header: Sequence[str],
    rows: Sequence[Sequence[str]],
    max_width: float,
    label_width: float = 3.0,
    size: float = TABLE_SIZE,
) -> TableLayout:
    """Lay out a table with one row per entry of `rows` (the first column a label, wrapped to `label_width`
    inches) within `max_width` inches: column widths are the widest rendered text of each column; a table
    still too wide gets a smaller font (down to 6 pt), then narrower labels."""
    while True:
        labels = [wrap_to(fig, str(r[0]), label_width, size) for r in rows]
        cells = [[lab, *map(str, r[1:])] for lab, r in zip(labels, rows, strict=True)]
        widths = [
            max(
                text_width(fig, c[j], size, "bold" if i == 0 else "normal")
                for i, c in enumerate([list(header), *cells])
            )
            for j in range(len(header))
        ]
        layout = TableLayout(size, widths, list(header), cells, [1] + [c[0].count("\n") + 1 for c in cells])
        if layout.width <= max_width or (size <= 6.0 and label_width <= 1.0):
            return layout
        if size > 6.0:
            size = max(6.0, size - 0.5)
        else:
            label_width = max(1.0, label_width - 0.25)


def draw_table(ax, layout: TableLayout, colors: Sequence[str] | None = None) -> None:
    """Draw `layout` into `ax` (its frame off), centred: rows top to bottom over the axes' height, columns at
    their widths (the first left-aligned, the others right-aligned), a rule under the header, and a colour patch
    before each row's label (`colors`, one per row; none: no patches)."""
    ax.axis("off")
    inches = ax.figure.dpi_scale_trans
    at = lambda y: inches + ScaledTranslation(0.5, y, ax.transAxes)  # noqa: E731  inches from (middle, y)
    total = layout.lines + 0.5
    x0 = -layout.width / 2
    lefts, x = [], x0 + SWATCH[0] + TABLE_PAD
    for w in layout.widths:
        lefts.append(x)
        x += w + TABLE_PAD
    line = 0.25
    for i, (cells, n) in enumerate(zip([layout.header, *layout.rows], layout.row_lines, strict=True)):
        row = at(1 - (line + n / 2) / total)  # the row's middle, as a fraction of the axes' height
        for j, text in enumerate(cells):
            right = j > 0
            ax.text(
                lefts[j] + (layout.widths[j] if right else 0),
                0,
                text,
                transform=row,
                fontsize=layout.size,
                ha="right" if right else "left",
                va="center",
                fontweight="bold" if i == 0 else "normal",
                linespacing=1.15,
                clip_on=False,
            )
        if i > 0 and colors is not None:
            h = SWATCH[1] * layout.size / TABLE_SIZE
            ax.add_patch(
                Rectangle(
                    (x0, -h / 2),
                    SWATCH[0],
                    h,
                    transform=row,
                    facecolor=colors[i - 1],
                    edgecolor=colors[i - 1],
                    alpha=0.5,
                    lw=1.2,
                    clip_on=False,
                )
            )
        line += n
        if i == 0:
            ax.add_line(Line2D([x0, -x0], [0, 0], transform=at(1 - line / total), color="0.3", lw=0.6, clip_on=False))


_DPI: list = []  # while `resolution` is open: the PNG resolution it set


@contextlib.contextmanager
def resolution(dpi: float | None):
    """While open, `save_figure` writes PNGs at `dpi` (None: `DPI`), e.g. small ones for a README."""
    if dpi is not None and not 20 <= dpi <= 600:
        raise ValueError(f"--dpi: expected a resolution between 20 and 600, got {dpi:g}")
    _DPI.append(dpi or DPI)
    try:
        yield
    finally:
        _DPI.pop()


_KEPT: list = []  # while `keep_figures` is open: the list its saved figures go to, open


@contextlib.contextmanager
def keep_figures():
    """While open, every `save_figure` also writes a vector PDF beside its PNG and keeps the figure open in
    the yielded list (for a collected ``report.pdf``, see `mmjax.reports.pdf`)."""
    figs: list = []
    _KEPT.append(figs)
    try:
        yield figs
    finally:
        _KEPT.remove(figs)


def save_figure(fig, path, tight: bool = True) -> Path:
    """Lay out, save as PNG at `DPI` (folders made; a vector PDF beside it and a page of the collected
    report while `keep_figures` is open); returns the PNG path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = getattr(fig, "mmjax_caption_lines", 0)
    if tight:
        foot = (0.16 + 0.13 * lines) / fig.get_figheight() if lines else 0.0
        fig.tight_layout(rect=(0, foot, 1, 1))
    fig.savefig(path, dpi=_DPI[-1] if _DPI else DPI)
    if _KEPT:
        fig.savefig(path.with_suffix(".pdf"))
        _KEPT[-1].append(fig)
    return path
