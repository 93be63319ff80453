"""Regenerate the notebooks the site shows: docs/notebooks/<name>.ipynb, every tutorial of notebooks/ run top
to bottom in a Jupyter kernel (python3) at its default size, with its outputs (text, tables, figures).

    python docs/execute_notebooks.py                       # all five (minutes each on 2 cores)
    python docs/execute_notebooks.py 03_gain_sweep         # one
    python docs/execute_notebooks.py --check               # only say whether the stored ones are fresh

The sources are notebooks/*.py (jupytext percent format); the stored notebook's cells are theirs, with
the outputs the kernel made (`tests/test_docs_site.py` checks that they are the same cells, so a
change to a tutorial without a rerun fails the tests). The site renders the stored outputs
(mkdocs-jupyter, ``execute: false``), so building it runs nothing. Each notebook runs from scratch: its results
files and PNGs go to results/docs-notebooks/<name>/, emptied first (nothing resumed from an earlier run);
progress bars are kept as a terminal ends them.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ROOT / "notebooks"
STORED = ROOT / "docs" / "notebooks"
SIZE = "default"  # the size the notebooks' text describes (MMJAX_NOTEBOOK_SIZE)
OUT = "results/docs-notebooks"  # this script's own output folder (MMJAX_NOTEBOOK_OUT, relative to ROOT)


def sources() -> list[Path]:
    """The tutorials, in order."""
    return sorted(SOURCES.glob("[0-9][0-9]_*.py"))


def cells(nb) -> list[tuple[str, str]]:
    """(cell type, source) of every cell: what a stored notebook must share with its source."""
    return [(c.cell_type, c.source) for c in nb.cells]


def source_notebook(path: Path):
    """The notebook of a jupytext percent-format source (no outputs)."""
    import jupytext

    return jupytext.read(path, fmt="py:percent")


def stale(path: Path) -> str | None:
    """Why the stored notebook of source `path` is not fresh, or None if it is."""
    import nbformat

    stored = STORED / f"{path.stem}.ipynb"
    if not stored.is_file():
        return f"{stored.relative_to(ROOT)} is missing"
    if cells(nbformat.read(stored, as_version=4)) != cells(source_notebook(path)):
        return f"{stored.relative_to(ROOT)} has other cells than {path.relative_to(ROOT)}"
    return None


def _terminal_text(text: str) -> str:
    """A stream as a terminal leaves it: of each line rewritten with carriage returns, its last state."""
    return "\n".join(line.rsplit("\r", 1)[-1] for line in text.split("\n"))


def tidy(nb):
    """The outputs as a reader sees them: consecutive writes to one stream joined, progress bars at their
    last state (`_terminal_text`), no execution timestamps (every rerun would differ). In place."""
    for c in nb.cells:
        c.metadata.pop("execution", None)
        if c.cell_type != "code":
            continue
        outputs = []
        for o in c.outputs:
            last = outputs[-1] if outputs else None
            if o.output_type == "stream" and last is not None and last.output_type == "stream" and last.name == o.name:
                last.text += o.text
            else:
                outputs.append(o)
        for o in outputs:
            if o.output_type == "stream":
                o.text = _terminal_text(o.text)
        c.outputs = outputs
    return nb


def execute(path: Path) -> Path:
    """Run the tutorial at `path` in a python3 kernel from the repository root; write its stored notebook."""
    import nbclient
    import nbformat

    nb = source_notebook(path)
    shutil.rmtree(ROOT / OUT / path.stem, ignore_errors=True)  # a run from scratch, not a resumed one
    env = {"MMJAX_NOTEBOOK_SIZE": SIZE, "MMJAX_NOTEBOOK_OUT": OUT}
    saved = {k: os.environ.get(k) for k in (*env, "MPLBACKEND")}
    os.environ.update(env)
    os.environ.pop("MPLBACKEND", None)  # the kernel's own default: inline figures
    try:
        client = nbclient.NotebookClient(
            nb, kernel_name="python3", timeout=3600, resources={"metadata": {"path": str(ROOT)}}
        )
        client.execute()
    finally:
        for k, v in saved.items():
            os.environ.pop(k, None) if v is None else os.environ.__setitem__(k, v)
    tidy(nb)
    nb.metadata.pop("jupytext", None)
    nb.metadata["mmjax"] = {"source": path.relative_to(ROOT).as_posix(), "size": SIZE}
    STORED.mkdir(exist_ok=True)
    out = STORED / f"{path.stem}.ipynb"
    nbformat.write(nb, out)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", help="tutorials to run (default: all), e.g. 03_gain_sweep")
    parser.add_argument("--check", action="store_true", help="only report stored notebooks that are not fresh")
    args = parser.parse_args(argv)
    known = {p.stem: p for p in sources()}
    unknown = [n for n in args.names if n not in known]
    if unknown:
        parser.error(f"unknown notebooks {unknown}; allowed: {sorted(known)}")
    chosen = [known[n] for n in args.names] if args.names else list(known.values())
    if args.check:
        reasons = [r for p in chosen if (r := stale(p))]
        print("\n".join(reasons) if reasons else f"{len(chosen)} stored notebooks are fresh")
        return 1 if reasons else 0
    for p in chosen:
        t0 = time.perf_counter()
        out = execute(p)
        print(f"{out.relative_to(ROOT)}: {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
