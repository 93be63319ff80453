"""How every report figure is made, looks and is saved: new figures, resolution, run colours, the conditions
caption, the one figure-saving tail (PNG, and vector PDF beside it and into a collected ``report.pdf`` while one
is open).

Figures are `matplotlib.figure.Figure` objects, made without pyplot: drawing a report selects no backend, registers
no figure and changes no rcParams, so a user's own pyplot figures (inline in Jupyter) are left as they are."""

from __future__ import annotations

import contextlib
import textwrap
from collections.abc import Sequence
from pathlib import Path

from matplotlib.figure import Figure

from mmjax.config import Config

DPI = 130
# one colour per usual run in every figure: SMC + NDO blue, SMC alone red (it is the worse one by design);
# default gains gray, tuned gains green (tuned is never red, which would read as "bad")
RUN_COLORS = {"SMC + NDO": "C0", "SMC alone": "C3", "default": "0.45", "tuned": "C2"}
CYCLE = ["C0", "C3", "C2", "C1", "C4", "C5", "C6", "C8", "C9", "C7"]
CAPTION_SIZE = 7.5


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
    parts = [f"model {cfg.model.name}", f"horizon {T:g} s" + (" (shortened; the paper: 10 s)" if T < 10.0 else ""),
             f"dt {dt * 1e3:g} ms", f"late metrics over [{t0:g}, {T:g}] s"]  # fmt: skip
    if samples is not None:
        parts.append(f"{samples} samples")
    if samples is not None:
        parts.append(f"failure: {cfg.mc.failure}")
    if extra:
        parts.append(extra)
    return "; ".join(p for p in parts if p)


def add_caption(fig, text: str, width: int = 150) -> None:
    """The conditions line at the foot of a figure (room is made for it when saved)."""
    if text:
        fig.text(0.005, 0.003, textwrap.fill(text, width), ha="left", va="bottom", fontsize=CAPTION_SIZE,
                 color="0.35")  # fmt: skip
        fig.mmjax_caption_lines = textwrap.fill(text, width).count("\n") + 1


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
