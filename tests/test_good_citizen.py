"""mmjax is a good citizen of the user's Python and Jupyter session: importing it and drawing reports leaves
matplotlib's backend and rcParams as the user set them and does not import pyplot (figures are
`matplotlib.figure.Figure` objects); in a real Jupyter kernel a notebook's own ``plt.show()`` still draws inline.

Notebook 02 runs here, in a kernel, instead of in `tests/test_notebooks.py` (as a script there): the same
checks of its numbers and figures, plus its inline figures."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jupytext
import nbclient
import nbformat

ROOT = Path(__file__).resolve().parents[1]

# a fresh interpreter: the user picks a backend, then imports every module of mmjax and draws a report
SESSION = textwrap.dedent(
    """
    import copy, importlib, json, pkgutil, sys
    from pathlib import Path
    import matplotlib

    matplotlib.use("svg")
    backend, rc = matplotlib.get_backend(), copy.deepcopy(dict(matplotlib.rcParams))
    import mmjax

    modules = [m.name for m in pkgutil.walk_packages(mmjax.__path__, "mmjax.") if not m.name.endswith("__main__")]
    for name in modules:
        importlib.import_module(name)
    out = Path(sys.argv[1])
    tiny = ["simulation.horizon=0.2", "simulation.transient=0.1", "output.record_every=10",
            "output.compare_without_observer=false"]  # one variant, one compile
    sim = mmjax.simulate(overrides=tiny, out=out / "sim")
    files = [str(p) for p in [*sim.figures, *mmjax.report(sim.path, out / "report")]]
    now = dict(matplotlib.rcParams)
    print("FACTS " + json.dumps({
        "backend": [backend, matplotlib.get_backend()],
        "changed": sorted(k for k in set(rc) | set(now) if k not in rc or k not in now or rc[k] != now[k]),
        "pyplot": "matplotlib.pyplot" in sys.modules,
        "reports": sorted(n for n in modules if n.startswith("mmjax.reports.")),
        "files": files,
    }))
    """
)


def _facts(stdout: str, tag: str) -> dict:
    lines = [x for x in stdout.splitlines() if x.startswith(tag + " ")]
    assert len(lines) == 1, stdout[-3000:]
    return json.loads(lines[0][len(tag) + 1 :])


def test_import_and_report_leave_backend_rcparams_and_pyplot_alone(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}
    p = subprocess.run(
        [sys.executable, "-c", SESSION, str(tmp_path)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    f = _facts(p.stdout, "FACTS")
    assert f["backend"] == ["svg", "svg"]
    assert f["changed"] == []
    assert f["pyplot"] is False
    assert {"mmjax.reports.style", "mmjax.reports.pdf", "mmjax.reports.histograms"} <= set(f["reports"])
    names = {Path(x).name for x in f["files"]}
    assert {"fig2_tracking.png", "fig3_control.png", "fig4_disturbance.png", "report.pdf", "report.html"} <= names
    assert all(Path(x).is_file() and Path(x).stat().st_size > 1000 for x in f["files"])


# appended to notebook 02: what the test checks of its namespace, as one line of JSON
FACTS_CELL = """\
import json as _json
_m = np.asarray(mc.metrics["ndo"]["rms_total_late"])
print("NB02 " + _json.dumps({
    "OUT": str(OUT), "SIZE": SIZE, "complete": bool(mc.complete),
    "est": [int(est.n), int(est.k), float(est.lo), float(est.p_hat), float(est.hi)],
    "k_by_hand": int(np.sum(_m > 1e-3)),
    "top_r": [float(r) for _, (r, *_) in top], "replay": int(replay.sample), "worst": int(worst),
    "argmax": int(np.nanargmax(_m)), "figures": [str(p) for p in [*mc.figures, *replay.figures]],
}))
"""


def _pngs_exist(paths):
    paths = list(paths)
    assert paths and all(Path(p).is_file() and Path(p).stat().st_size > 1000 for p in paths), paths


def test_monte_carlo_notebook_in_a_jupyter_kernel_shows_its_own_pyplot_figures(tmp_path, monkeypatch):
    """Notebook 02 at its smallest size in a python3 kernel: the cells that end in ``plt.show()`` (drawn
    after ``import mmjax``) display a PNG, the Monte Carlo cell shows a progress bar, and its numbers are
    what the notebook says they are."""
    monkeypatch.setenv("MMJAX_NOTEBOOK_SIZE", "smallest")
    monkeypatch.setenv("MMJAX_NOTEBOOK_OUT", str(tmp_path))
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's own default: inline figures
    nb = jupytext.read(ROOT / "notebooks" / "02_monte_carlo_robustness.py", fmt="py:percent")
    nb.cells.append(nbformat.v4.new_code_cell(FACTS_CELL))
    client = nbclient.NotebookClient(
        nb, kernel_name="python3", timeout=600, resources={"metadata": {"path": str(ROOT)}}
    )
    client.execute()

    shows = [c for c in nb.cells if c.cell_type == "code" and "plt.show()" in c.source]
    assert len(shows) == 2  # the hand-made histogram and the driver scatter
    for c in shows:
        kinds = [(o.output_type, sorted(o.get("data", {}))) for o in c.outputs]
        assert any(t == "display_data" and "image/png" in d for t, d in kinds), (c.source[-200:], kinds)

    (run,) = [c for c in nb.cells if c.cell_type == "code" and "mmjax.monte_carlo(" in c.source]
    stderr = "".join(o.get("text", "") for o in run.outputs if o.get("name") == "stderr")
    assert "mc mc_paper_mass20_payload_multisine" in stderr and "32.0/32 samples" in stderr, stderr[-500:]  # its bar
    stdout = "".join(o.get("text", "") for o in nb.cells[-1].outputs if o.output_type == "stream")
    f = _facts(stdout, "NB02")
    out = tmp_path / "02_monte_carlo_robustness"
    assert f["OUT"] == str(out) and f["SIZE"] == "smallest"
    n, k, lo, p_hat, hi = f["est"]
    assert f["complete"] and n == 32 and 0 <= lo <= p_hat <= hi <= 1
    assert k == f["k_by_hand"]
    assert f["top_r"] and all(abs(r) <= 1 for r in f["top_r"])
    assert f["replay"] == f["worst"] == f["argmax"]
    _pngs_exist([out / "hist_rms_total_late_by_hand.png", out / "driver_scatter.png", *f["figures"]])


def test_cache_entries_without_access_time_are_dropped(tmp_path):
    """An entry of the uncapped cache (no ``-atime`` beside it) would make JAX's capped cache fail on every
    write: `configure` drops it and keeps the entries that have one."""
    from mmjax.runtime import drop_entries_without_access_time

    (tmp_path / "jit_a-1-cache").write_bytes(b"x")
    (tmp_path / "jit_b-2-cache").write_bytes(b"y")
    (tmp_path / "jit_b-2-atime").write_bytes(b"\0" * 8)
    drop_entries_without_access_time(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["jit_b-2-atime", "jit_b-2-cache"]
