"""The result objects' figures: each method returns the report's figure as a new `matplotlib.figure.Figure`
(no pyplot) or draws into the user's own Axes and returns it; labels name the parameter or statistic with its
units; a bad argument raises one line naming it and what is allowed; the user's matplotlib backend is left
as it was.

The results files are small runs of the configs other tests already run (the same compiled programs)."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from matplotlib.figure import Figure
from test_sensitivity import SMALL
from test_sweep import GRID, with_sweep
from test_tune import MASS, TUNE_RAW
from test_worst import MONOTONE

import mmjax
from mmjax import validate
from mmjax.core.models import MODELS, register_model


def _sweep(out, sweep, **kw):
    return mmjax.sweep(validate(with_sweep(sweep)), out=out, progress=False, report=False, **kw)


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    """c1 × h (the grid of tests/test_sweep.py): h = 0.01 breaks the stability condition."""
    return _sweep(tmp_path_factory.mktemp("grid"), GRID)


@pytest.fixture(scope="module")
def gain_line(tmp_path_factory):
    """A sweep along one gain, c1 (h held at one value)."""
    return _sweep(
        tmp_path_factory.mktemp("gain"),
        {
            "axes": [{"name": "c1", "values": [1.0, 3.0, 5.0]}, {"name": "h", "values": [20.0]}],
            "statistics": ["failure"],
        },
    )


@pytest.fixture(scope="module")
def scale_line(tmp_path_factory):
    """A sweep along one uncertainty scale (params)."""
    return _sweep(
        tmp_path_factory.mktemp("scale"),
        {"axes": [{"name": "params", "values": [0.0, 2.0, 4.0]}], "statistics": ["failure"], "bootstrap": 99},
    )


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    """The 1-DOF tuning run of tests/test_tune.py."""
    fresh = MASS.name not in MODELS
    if fresh:
        register_model(MASS)
    try:
        yield mmjax.tune(TUNE_RAW, out=tmp_path_factory.mktemp("tune"), progress=False, report=False)
    finally:
        if fresh:
            MODELS.pop(MASS.name, None)


@pytest.fixture(scope="module")
def worst(tmp_path_factory):
    """The worst-case search of tests/test_worst.py (target rms_tau[theta1])."""
    return mmjax.worst_case(MONOTONE, out=tmp_path_factory.mktemp("worst"), progress=False, report=False)


@pytest.fixture(scope="module")
def sensitivity(tmp_path_factory):
    """The sensitivity analysis from a config of tests/test_sensitivity.py (correlations and Sobol indices; no
    local gradients, which compile apart)."""
    raw = {**SMALL, "sensitivity": {**SMALL["sensitivity"], "gradient_samples": 0}}
    return mmjax.sensitivity(raw, out=tmp_path_factory.mktemp("sens"), progress=False, report=False)


def _new_figure(fig) -> None:
    """A `matplotlib.figure.Figure` of its own, not a pyplot figure (which has a manager)."""
    assert isinstance(fig, Figure) and fig.canvas.manager is None


def _users_axes():
    return Figure().subplots()


def _one_line_error(call, match: str) -> None:
    with pytest.raises(ValueError, match=match) as e:
        call()
    assert "\n" not in str(e.value)


def test_sweep_heatmap_as_a_figure_and_in_your_axes(grid):
    fig = grid.heatmap("p95(rms_total_late)")
    _new_figure(fig)
    panel, bar = fig.axes  # one variant (ndo): its panel and colour bar
    assert (panel.get_xlabel(), panel.get_ylabel()) == ("c1", "h")
    assert bar.get_ylabel().startswith("p95 of rms_total_late [m, rad added]")
    legend = [t.get_text() for t in panel.get_legend().get_texts()]
    assert "h (c1 + k) = 1/4" in legend and "breaks h (c1 + k) > 1/4" in legend  # the stability boundary
    assert fig.get_suptitle().startswith("p95 of rms_total_late [m, rad added] over c1 × h")

    fig = Figure()
    ax = fig.subplots()
    assert grid.heatmap("failure", x="h", y="c1", ax=ax, variant="SMC + NDO") is ax
    assert ax.collections and len(fig.axes) == 2  # the cells (and the boundary), a colour bar beside them
    assert (ax.get_xlabel(), ax.get_ylabel(), fig.axes[1].get_ylabel()) == ("h", "c1", "P(failure)")
    assert len(grid.heatmap("failure", variant="ndo").axes) == 2


def test_sweep_heatmap_refuses_bad_arguments_in_one_line(grid, gain_line):
    _one_line_error(lambda: grid.heatmap("p42(rms_total_late)"), r"^statistic: .*unknown statistic 'p42'; allowed")
    _one_line_error(lambda: grid.heatmap(x="k"), r"^x: no axis 'k' in this sweep; allowed: \['c1', 'h'\]")
    _one_line_error(lambda: grid.heatmap(x="c1", y="c1"), r"^y: x and y must be different axes; allowed: \['h'\]")
    _one_line_error(lambda: grid.heatmap(variant="eso", ax=_users_axes()), r"^variant: 'eso' .*; allowed: \['ndo'\]")
    _one_line_error(lambda: gain_line.heatmap(), r"^x, y: a heatmap needs two axes .* varies 1 axis \(c1\)")
    _one_line_error(lambda: grid.plot(), r"^plot: draws a sweep along one axis; this one varies 2 axes \(c1, h\)")


def test_sweep_plot_along_one_axis(gain_line, scale_line):
    fig = gain_line.plot("failure")
    _new_figure(fig)
    (ax,) = fig.axes
    assert ax.get_xlabel() == "c1" and ax.get_ylabel() == "P(failure), failure = rms_total_late > 0.02"
    ax = _users_axes()
    assert gain_line.plot("p95(rms_total_late)", ax=ax) is ax
    (line,) = ax.lines  # one variant
    np.testing.assert_array_equal(line.get_xdata(), [1.0, 3.0, 5.0])
    np.testing.assert_array_equal(line.get_ydata(), gain_line.values("p95(rms_total_late)"))
    assert ax.get_ylabel() == "p95 of rms_total_late [m, rad added]"
    ax = _users_axes()
    gain_line.plot("failure", ax=ax)
    assert ax.collections  # the Clopper–Pearson band

    # along an uncertainty scale, as the report: P(failure) above the statistic with its bootstrap band
    fig = scale_line.plot("p95(rms_z1_late[theta2])")
    _new_figure(fig)
    top, bottom = fig.axes
    assert top.get_ylabel().startswith("P(failure)") and bottom.get_xlabel() == "params"
    assert bottom.get_ylabel().startswith("p95 of rms_z1_late[theta2] [rad]")
    ax = _users_axes()
    assert scale_line.plot("failure", ax=ax) is ax and ax.lines and ax.collections
    _one_line_error(lambda: scale_line.plot("p95(rms_z1_late[elbow])"), r"^statistic: .*unknown channel 'elbow'")


def test_tune_history_and_histogram(tuned):
    fig = tuned.plot_history()
    _new_figure(fig)
    has_penalty = bool(np.any(tuned.history["peak_penalty"] > 0))
    assert len(fig.axes) == (3 if has_penalty else 2)  # loss (and the penalty), the gains
    ax = _users_axes()
    assert tuned.plot_history(ax=ax) is ax
    training = ax.lines[0]
    np.testing.assert_array_equal(training.get_ydata(), tuned.history["loss"])
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("optimizer step", "loss (1 = default gains)")
    labels = ax.get_legend_handles_labels()[1]
    assert "training loss" in labels and "validation loss" in labels

    fig = tuned.histogram("rms_total_late")
    _new_figure(fig)
    assert len(fig.axes) == 2  # one channel: the histogram and its percentile table
    ax = _users_axes()
    assert tuned.histogram("rms_z1_late", ax=ax, channel="x") is ax
    assert ax.get_xlabel() == "rms_z1_late [m]" and ax.patches
    assert [label.split(" (")[0] for label in ax.get_legend_handles_labels()[1]][:2] == ["default", "tuned"]
    _one_line_error(lambda: tuned.histogram("rms_z9"), r"^metric: 'rms_z9' is not in this file; allowed")
    _one_line_error(lambda: tuned.histogram("rms_z9", ax=ax), r"^metric: 'rms_z9' is not in this result")
    _one_line_error(lambda: tuned.histogram("rms_z1_late", ax=ax), r"^channel: rms_z1_late has one value per chan")


def test_worst_case_search(worst):
    fig = worst.plot_search()
    _new_figure(fig)
    search, baseline = fig.axes
    assert search.get_ylabel() == baseline.get_xlabel() == "rms_tau[theta1] [N m]"
    assert baseline.patches  # the histogram of the random baseline
    ax = _users_axes()
    assert worst.plot_search(ax=ax) is ax
    n_starts = worst.data.history["value"].shape[1]
    assert len(ax.lines) >= n_starts + 1  # every start, the worst case
    assert ax.get_xlabel() == "ascent step" and ax.get_ylabel() == "rms_tau[theta1] [N m]"
    assert ax.lines[-1].get_ydata()[0] == pytest.approx(worst.value)  # dashed: the worst case


def test_sensitivity_bars(sensitivity):
    r = sensitivity
    n = len(r.data.inputs)
    fig = r.plot()
    _new_figure(fig)
    (ax,) = fig.axes
    assert len(ax.patches) == 2 * n  # Spearman and PRCC per input
    assert ax.get_xlabel().startswith("correlation with rms_tau[theta1]")
    ax = _users_axes()
    assert r.plot("prcc", output="rms_tau[theta1]", ax=ax) is ax and len(ax.patches) == n
    assert [t.get_text() for t in ax.get_yticklabels()][-1] == "payload"  # the largest on top
    fig = r.plot("sobol")
    assert len(fig.axes) == len(r.data.sobol_targets) and fig.axes[0].get_ylabel() == "Sobol index"
    ax = _users_axes()
    assert r.plot("sobol", output="rms_tau[theta1]", ax=ax) is ax and len(ax.patches) == 2 * n  # S1 and ST

    _one_line_error(lambda: r.plot("kendall"), r"^measure: 'kendall' .*; allowed: \[.*'spearman'.*'sobol'\]")
    _one_line_error(lambda: r.plot(output="rms_z9"), r"^output: 'rms_z9' is not a metric column .*; allowed")
    _one_line_error(lambda: r.plot("sobol", output="peak_tau[x]"), r"^output: 'peak_tau\[x\]' has no Sobol ind")
    no_sobol = dataclasses.replace(r, data=dataclasses.replace(r.data, sobol=None))
    _one_line_error(lambda: no_sobol.plot("sobol"), r"^measure: .* has no Sobol indices .*; allowed: \[")


# a fresh interpreter whose backend is svg: import mmjax, load the files, draw every figure both ways
SESSION = textwrap.dedent(
    """
    import json, sys
    import matplotlib

    before = matplotlib.get_backend()
    import mmjax
    from matplotlib.figure import Figure

    r = {k: mmjax.load(p) for k, p in json.loads(sys.argv[1]).items()}
    ax = lambda: Figure().subplots()
    figs = [r["grid"].heatmap(), r["grid"].heatmap(ax=ax()), r["gain"].plot(), r["gain"].plot(ax=ax()),
            r["scale"].plot(), r["tune"].plot_history(), r["tune"].plot_history(ax=ax()), r["tune"].histogram(),
            r["worst"].plot_search(), r["worst"].plot_search(ax=ax()), r["sens"].plot(), r["sens"].plot("sobol")]
    print("FACTS " + json.dumps({"backend": [before, matplotlib.get_backend()], "n": len(figs),
                                 "pyplot": "matplotlib.pyplot" in sys.modules}))
    """
)


def test_figures_leave_the_backend_alone(grid, gain_line, scale_line, tuned, worst, sensitivity, tmp_path):
    paths = {"grid": grid, "gain": gain_line, "scale": scale_line, "tune": tuned, "worst": worst, "sens": sensitivity}
    p = subprocess.run(
        [sys.executable, "-c", SESSION, json.dumps({k: str(r.path) for k, r in paths.items()})],
        cwd=tmp_path,
        env={**os.environ, "MPLBACKEND": "svg"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    (line,) = [x for x in p.stdout.splitlines() if x.startswith("FACTS ")]
    facts = json.loads(line[len("FACTS ") :])
    assert facts == {"backend": ["svg", "svg"], "n": 12, "pyplot": False}
