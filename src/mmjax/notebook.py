"""What every tutorial in ``notebooks/`` sets up: its size preset, its output folder, inline figures.

``nb = mmjax.notebook.setup("02_monte_carlo_robustness", PRESETS)`` applies the CLI's runtime
(`mmjax.runtime.configure`), picks the preset named by
``MMJAX_NOTEBOOK_SIZE`` ("default" unless set), finds the repository (the folder holding
``sweeps/``) from the working directory, or else the installed package (whose ``sweeps/`` holds the
ready configs), and makes ``$MMJAX_NOTEBOOK_OUT/<name>`` (default ``results/notebooks/<name>`` in the
repository or the working directory). `show(paths)` displays PNG files inline in Jupyter and prints their
paths in a plain Python run.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from mmjax.domain.choices import variant_label as label  # "SMC + NDO", "SMC alone"

SIZE_VARIABLE = "MMJAX_NOTEBOOK_SIZE"
OUT_VARIABLE = "MMJAX_NOTEBOOK_OUT"


@dataclasses.dataclass(frozen=True)
class Notebook:
    """size: the preset's name; preset: its values; root: the repository (or the installed package), whose
    ``sweeps/`` holds the ready configs; out: this notebook's output folder."""

    size: str
    preset: dict
    root: Path
    out: Path


def setup(name: str, presets: dict) -> Notebook:
    """The preset named by ``$MMJAX_NOTEBOOK_SIZE`` and the output folder of notebook `name` (made)."""
    from mmjax.runtime import configure

    configure()  # the tutorials run as the CLI does (before their first JAX computation)
    size = os.environ.get(SIZE_VARIABLE, "default")
    if size not in presets:
        raise ValueError(f"{SIZE_VARIABLE}={size!r}: allowed: {', '.join(presets)}")
    cwd = Path.cwd()
    checkout = next((p for p in (cwd, *cwd.parents) if (p / "sweeps").is_dir()), None)
    root = checkout or Path(__file__).parent  # outside a checkout: the installed package (its sweeps/)
    out = Path(os.environ.get(OUT_VARIABLE, (checkout or cwd) / "results" / "notebooks")) / name
    out.mkdir(parents=True, exist_ok=True)
    print(f"size {size!r}: {presets[size]}; outputs in {out}")
    return Notebook(size, presets[size], root, out)


def show(paths) -> None:
    """Show PNG files inline in Jupyter; in a plain Python run, print their paths."""
    try:
        from IPython import get_ipython
        from IPython.display import Image, display
    except ImportError:
        get_ipython = None
    if get_ipython is None or get_ipython() is None:
        print("figures:", *[str(p) for p in paths], sep="\n  ")
        return
    for p in paths:
        display(Image(filename=str(p)))


__all__ = ["Notebook", "label", "setup", "show"]
