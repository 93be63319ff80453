"""The notebooks cannot rot: each runs top to bottom at its smallest size (in this process, so the
JAX runtime is shared), writes its figures, and its numbers are what the notebook says they are.
Each is also a valid jupytext percent-format notebook (text and code cells). Notebook 02 runs in a
real Jupyter kernel instead, in `tests/test_good_citizen.py` (its inline figures are checked too)."""

from __future__ import annotations

import runpy
from pathlib import Path

import jupytext
import matplotlib
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py"))


def test_five_notebooks_in_percent_format():
    assert [p.stem[:2] for p in NOTEBOOKS] == ["01", "02", "03", "04", "05"]
    for p in NOTEBOOKS:
        nb = jupytext.read(p, fmt="py:percent")
        kinds = [c.cell_type for c in nb.cells]
        assert kinds[0] == "markdown" and nb.cells[0].source.startswith("# "), p.name
        assert kinds.count("markdown") >= 5 and kinds.count("code") >= 5, p.name
        assert "MMJAX_NOTEBOOK_SIZE" in p.read_text(encoding="utf-8")


@pytest.fixture
def run_notebook(tmp_path, monkeypatch):
    """Run notebooks/<name>.py at the smallest size with outputs under tmp_path; its namespace and folder."""
    matplotlib.use("Agg")
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("MMJAX_NOTEBOOK_SIZE", "smallest")
    monkeypatch.setenv("MMJAX_NOTEBOOK_OUT", str(tmp_path))

    def run(name):
        ns = runpy.run_path(str(ROOT / "notebooks" / f"{name}.py"), run_name="__main__")
        out = tmp_path / name
        assert ns["OUT"] == out and ns["SIZE"] == "smallest"
        return ns, out

    return run


def _pngs_exist(paths):
    paths = list(paths)
    assert paths and all(Path(p).is_file() and Path(p).stat().st_size > 1000 for p in paths), paths


def test_paper_reproduction(run_notebook):
    ns, out = run_notebook("01_paper_reproduction")
    _pngs_exist([out / "chattering_window.png", out / "chattering_hf_rms.png", *ns["runs"]["sign"].figures])
    s = ns["summary"]
    assert all(np.all(np.isfinite(v)) for v in s.values())
    assert np.all(s["hf_rms_sign"] > 5 * s["hf_rms_sat"])  # sign chatters, sat does not
    assert np.all(s["tv_rate_sign"] > s["tv_rate_sat"])
    sat = ns["runs"]["sat"]
    assert np.all(sat.metrics["none"]["rms_z1_late"] > 100 * sat.metrics["ndo"]["rms_z1_late"])


def test_gain_sweep(run_notebook):
    ns, out = run_notebook("03_gain_sweep")
    sw, p95, c1, k = ns["sw"], ns["p95"], ns["c1"], ns["k"]
    assert sw.complete and sw.design.n_points == 9 and np.all(np.isfinite(p95))
    # the law holds c1 and k only as c1 + k: the map is symmetric, and the error falls with the sum
    for i in range(9):
        j = int(np.flatnonzero((c1 == k[i]) & (k == c1[i]))[0])
        assert p95[i] == pytest.approx(p95[j], rel=1e-9)
    assert p95[np.argmax(c1 + k)] < p95[np.argmin(c1 + k)]
    _pngs_exist([out / "versus_c1_plus_k.png", *ns["heatmaps"]])
    assert len(ns["heatmaps"]) == len(sw.config.sweep.statistics)


def test_gradient_tuning(run_notebook):
    ns, out = run_notebook("04_gradient_tuning")
    tn, held = ns["tn"], ns["held_out"]
    assert len(tn.history["loss"]) == 4 and np.all(np.isfinite(tn.history["loss"]))
    for run in ("default", "tuned"):
        x = tn.validation[run]["rms_total_late"]
        assert len(x) == 16 and tn.failure[run].n == 16 and tn.failure[run].k == int(np.sum(~(x <= 1e-3)))
        assert np.isfinite(held[run]["p95"]) and 0 <= held[run]["ci"][0] <= held[run]["p_fail"] <= held[run]["ci"][1]
    assert tn.config_toml.is_file() and tn.gains_toml.is_file()
    _pngs_exist([out / "default_vs_tuned_held_out.png", *tn.figures])


def test_figure_eight_base(run_notebook):
    ns, out = run_notebook("05_figure_eight_base")
    sim, est = ns["sim"], ns["est"]
    assert sim.metrics["ndo"]["max_base_error_late"] < 0.01  # nominal plant: within 1 cm of the path
    assert est.n == 16 and est.hi <= 1
    r = ns["replay"]
    assert r.metrics["max_base_error_late"] == pytest.approx(r.stored["max_base_error_late"], rel=1e-9)
    _pngs_exist(
        [
            out / "base_path_nominal.png",
            out / "base_error_vs_odometry.png",
            *[p for p in sim.figures if p.name.startswith("fig5")],
            *r.figures,
        ]
    )
