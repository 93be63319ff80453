"""How every report figure looks and is saved: resolution, run colors, the one figure-saving tail."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

DPI = 130
# the project's colors for the two usual runs, then the default cycle
RUN_COLORS = {"SMC + NDO": "C0", "SMC alone": "C3"}
CYCLE = ["C0", "C3", "C2", "C1", "C4", "C5", "C6", "C8", "C9", "C7"]


def run_colors(labels: Sequence[str]) -> dict[str, str]:
    """A distinct color per run; the usual two runs keep their project colors."""
    reserved = {RUN_COLORS[k] for k in labels if k in RUN_COLORS}
    out: dict[str, str] = {}
    for lab in labels:
        c = RUN_COLORS.get(lab)
        if c is None or c in out.values():
            used = set(out.values()) | reserved
            c = next((x for x in CYCLE if x not in used), "k")
        out[lab] = c
    return out


def save_figure(fig, path, tight: bool = True) -> Path:
    """Lay out, save as PNG at `DPI` (folders made), close; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path
