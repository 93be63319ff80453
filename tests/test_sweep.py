"""Sweeps: config refusals, designs, one compilation, common random numbers, file layout,
resume, robustness margins, figures and the CLI."""

import copy
import json
import textwrap

import h5py
import numpy as np
import pytest
from results_files import equal_files

import mmjax
from mmjax import RunSpec, validate
from mmjax.analysis.margins import robustness_margin
from mmjax.analysis.statistics import batch_statistics
from mmjax.cli import main
from mmjax.config import ConfigError, from_json, to_json
from mmjax.config.design import make_design
from mmjax.domain.catalog import STATISTICS
from mmjax.engine.journal import ConfigMismatch
from mmjax.engine.rows import mc_arguments, row_function
from mmjax.jobs.sweep import chunk_function, make_sweep_plan
from mmjax.reports.sweep import heatmap, report_sweep, scale_lines, stability_boundary_mesh, summary_text
from mmjax.store.sweep import read_sweep


def run_sweep(cfg, out_dir, **kw):
    return mmjax.sweep(cfg, out=out_dir, **kw)


def plan_of(cfg):
    return make_sweep_plan(RunSpec.from_config(cfg))


def design_of(cfg):
    spec = RunSpec.from_config(cfg)
    return make_design(spec.config.sweep, spec.model.channels, spec.law_params)


BASE = {
    "run": {"name": "sweep-test", "seed": 3},
    "simulation": {"horizon": 0.2, "transient": 0.1},
    "mc": {"samples": 3, "chunk_size": 8, "observers": ["ndo"], "failure": "rms_total_late > 0.02"},
    "uncertainty": {
        "params": {"m1": {"dist": "uniform", "rel": 0.2}},
        "payload": [0.0, 1.0],
        "disturbance": {"multisine": {"modes": 1, "amplitude": [0.0, 0.5]}},
    },
}
# c1 × h: h = 0.01 breaks h (c1 + k) > 1/4 (k = 5): flagged, not refused; (c1, h) = (5, 20) is the config's point
GRID = {
    "axes": [{"name": "c1", "values": [1.0, 5.0]}, {"name": "h", "values": [0.01, 0.2, 20.0]}],
    "statistics": ["p95(rms_total_late)", "failure"],
}


def with_sweep(sweep, **mc):
    raw = copy.deepcopy(BASE)
    raw["sweep"] = copy.deepcopy(sweep)
    raw["mc"].update(mc)
    return raw


@pytest.fixture(scope="module")
def grid_cfg():
    return validate(with_sweep(GRID))


@pytest.fixture(scope="module")
def grid_run(grid_cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("grid")
    res = run_sweep(grid_cfg, out_dir=out, progress=False, report=False)
    return res, read_sweep(res.path)


# --------------------------------------------------------------------------- config


@pytest.mark.parametrize(
    "sweep, match",
    [
        ({"axes": []}, r"sweep.axes: expected a non-empty list"),
        ({"axes": [{"name": "gain", "values": [1.0]}]}, r"sweep.axes\[0\].name: 'gain' is not allowed; allowed"),
        ({"axes": [{"name": "c1", "values": []}]}, r"sweep.axes\[0\] \(c1\).values: expected a non-empty list"),
        ({"axes": [{"name": "c1", "values": [1.0, -2.0]}]}, r"sweep.axes\[0\] \(c1\): c1 must be > 0"),
        ({"axes": [{"name": "k", "values": [-1.0]}]}, r"\(k\): k is a gain and must be >= 0"),
        ({"axes": [{"name": "bandwidth", "range": [0.0, 10.0], "num": 3}]}, r"bandwidth must be > 0"),
        (
            {"axes": [{"name": "params", "values": [0.0, 6.0]}]},
            r"scale 6 × uncertainty.params.m1.rel = 0.2 .* can make m1 negative; allowed: scale < 5",
        ),
        ({"axes": [{"name": "payload", "values": [-1.0, 1.0]}]}, r"payload is an uncertainty scale and must be >= 0"),
        ({"axes": [{"name": "c1", "values": [1.0]}], "desing": "grid"}, r"sweep.desing: unknown key"),
        ({"axes": [{"name": "c1", "values": [1.0], "step": 1}]}, r"sweep.axes\[0\].step: unknown key"),
        ({"design": "lhs", "axes": [{"name": "c1", "values": [1.0, 2.0]}]}, r"\(c1\).values: only for design = 'grid'"),
        ({"design": "random", "axes": [{"name": "c1"}]}, r"\(c1\).range: required for design = 'random'"),
        ({"design": "sobol", "points": 0, "axes": [{"name": "c1", "range": [1, 2]}]}, r"sweep.points: expected a"),
        ({"points": 4, "axes": [{"name": "c1", "values": [1.0]}]}, r"sweep.points: only for the random"),
        ({"axes": [{"name": "c1", "range": [1.0, 2.0]}]}, r"\(c1\).num: expected a positive integer"),
        ({"axes": [{"name": "c1", "range": [0.0, 2.0], "num": 3, "scale": "log"}]}, r"scale = 'log' needs lo > 0"),
        (
            {"axes": [{"name": "c1", "values": [1.0]}, {"name": "c1", "channel": "x", "values": [1.0]}]},
            r"sweep.axes\[1\] \(c1_x\): conflicts with sweep.axes\[0\] \(c1\)",
        ),
        ({"axes": [{"name": "L0", "values": [1.0]}, {"name": "bandwidth", "values": [1.0]}]}, r"sweep one of them"),
        ({"axes": [{"name": "c1", "channel": "theta3", "values": [1.0]}]}, r"\(c1\).channel: 'theta3' is not a"),
        ({"axes": [{"name": "params", "channel": 0, "values": [1.0]}]}, r"only the per-channel gains"),
        ({"axes": [{"name": "c1", "values": [1.0, 1.0]}]}, r"\(c1\).values: duplicate values"),
        ({"axes": [{"name": "c1", "values": [1.0]}], "statistic": "p95(rms)"}, r"sweep.statistic: .*unknown metric"),
        ({"axes": [{"name": "c1", "values": [1.0]}], "statistics": ["p42(peak_tau)"]}, r"unknown statistic 'p42'"),
        ({"axes": [{"name": "c1", "values": [1.0]}], "failure_level": 1.5}, r"sweep.failure_level: must be in"),
    ],
)
def test_impossible_sweep_refused_before_compiling(sweep, match):
    with pytest.raises(ConfigError, match=match):
        validate(with_sweep(sweep))


def test_scale_of_unconfigured_family_refused():
    raw = with_sweep({"axes": [{"name": "params", "values": [0.0, 1.0]}]})
    del raw["uncertainty"]["params"]
    with pytest.raises(ConfigError, match=r"scale 'params' changes nothing"):
        validate(raw)
    raw = with_sweep({"axes": [{"name": "disturbance", "values": [1.0]}]})
    raw["uncertainty"]["disturbance"] = {}
    with pytest.raises(ConfigError, match=r"scale 'disturbance' changes nothing"):
        validate(raw)
    with pytest.raises(ConfigError, match=r"no \[sweep\] section"):
        mmjax.sweep(copy.deepcopy(BASE))  # refused before anything compiles


def test_resolved_config_validates_to_itself():
    # every job may validate a resolved config again (e.g. simulate from a results file's config)
    for raw in (
        copy.deepcopy(BASE),
        with_sweep(GRID),
        with_sweep(
            {
                "design": "lhs",
                "points": 5,
                "axes": [
                    {"name": "k", "channel": "theta1", "range": [1.0, 3.0], "scale": "log"},
                    {"name": "bandwidth", "range": [10.0, 100.0]},
                ],
            }
        ),
        with_sweep({"axes": [{"name": "c1", "range": [1.0, 9.0], "num": 3}]}),
    ):
        cfg = validate(raw)
        assert validate(from_json(to_json(cfg))) == cfg
    assert validate(copy.deepcopy(BASE))["sweep"] == {}  # no [sweep]: no sweep
    assert cfg["sweep"]["axes"][0]["values"] == [1.0, 5.0, 9.0]


def test_points_breaking_stability_are_allowed(grid_cfg):
    # the [controller] check sees the configured gains only; the sweep crosses the boundary on purpose
    assert grid_cfg["controller"]["h"] == [20.0] * 3
    plan = plan_of(grid_cfg)
    h = plan.tables.gains["h"][:, 0]
    np.testing.assert_array_equal(plan.tables.stable, h * (plan.tables.gains["c1"][:, 0] + 5.0) > 0.25)
    assert (~plan.tables.stable).sum() == 2  # h = 0.01 with c1 = 1 and 5


# --------------------------------------------------------------------------- designs


def test_designs_grid_random_lhs_qmc():
    cfg = validate(with_sweep(GRID))
    d = design_of(cfg)
    assert d.grid_shape == (2, 3) and d.values.shape == (6, 2)
    np.testing.assert_array_equal(d.values[:3, 0], 1.0)  # C order: last axis fastest
    np.testing.assert_array_equal(d.values[:3, 1], [0.01, 0.2, 20.0])
    axes = [{"name": "bandwidth", "range": [10.0, 1000.0], "scale": "log"}, {"name": "params", "range": [0.0, 2.0]}]
    for kind in ("random", "lhs", "sobol", "halton"):
        cfg = validate(with_sweep({"design": kind, "points": 16, "axes": axes, "seed": 5}))
        d = design_of(cfg)
        assert d.grid_shape is None and d.values.shape == (16, 2)
        assert (d.values[:, 0] >= 10.0).all() and (d.values[:, 0] <= 1000.0).all()
        assert (d.values[:, 1] >= 0.0).all() and (d.values[:, 1] <= 2.0).all()
        np.testing.assert_array_equal(d.values, design_of(cfg).values)  # deterministic in sweep.seed
        if kind == "lhs":  # one point per stratum on every axis (log axis: strata in log space)
            u = np.stack([np.log10(d.values[:, 0] / 10.0) / 2.0, d.values[:, 1] / 2.0], axis=1)
            for j in range(2):
                np.testing.assert_array_equal(np.sort(np.floor(u[:, j] * 16)), np.arange(16))
    # L0 through the bandwidth: L0 = bandwidth · diag(M̂(q0)) (the config's default bandwidth is 80)
    cfg = validate(with_sweep({"design": "lhs", "points": 4, "axes": axes}))
    plan = plan_of(cfg)
    base_L0 = np.asarray(plan.spec.params["L0"])
    np.testing.assert_allclose(plan.tables.gains["L0"], plan.design.values[:, :1] * base_L0[None, :] / 80.0, rtol=1e-12)
    np.testing.assert_array_equal(plan.tables.scales["params"], plan.design.values[:, 1])


# --------------------------------------------------------------------------- one compilation


def test_whole_sweeps_trace_once(grid_cfg, grid_run, tmp_path):
    """Gains are traced: every chunk of two different sweeps over c1 and h (other points, designs,
    sizes, padded last chunks) runs through one compiled function, built once."""
    res, _ = grid_run
    assert res.complete and res.times.chunks_run == 3  # 6 points × 3 samples = 18 rows in chunks of 8, the last padded
    lhs = {
        "design": "lhs",
        "points": 7,
        "axes": [{"name": "h", "range": [0.1, 50.0], "scale": "log"}, {"name": "c1", "range": [1.0, 9.0]}],
    }
    cfg = validate(with_sweep(lhs, samples=5))
    other = run_sweep(cfg, out_dir=tmp_path, progress=False, report=False)
    assert other.complete and other.times.chunks_run == 5 and other.times.traces == {"ndo": 0}
    assert other.times.compile_seconds == 0
    entry, new = chunk_function(plan_of(grid_cfg), "ndo")
    assert not new
    plan = plan_of(grid_cfg)
    with pytest.raises(TypeError):  # compiled for the chunk's shape: another one is an error, never a retrace
        entry.fn(*plan.arguments(plan.layout.call([0])[:-1]))
    assert res.times.traces["ndo"] + other.times.traces["ndo"] <= 1
    # only what varies between points is a per-row input
    assert plan_of(cfg).batched == frozenset({"c1", "h"})


# --------------------------------------------------------------------------- samples and results


def test_common_random_numbers_equal_mc_at_the_config_point(grid_cfg, grid_run):
    _, data = grid_run
    # every point sees the same draws
    with h5py.File(grid_run[0].path, "r") as f:
        for name in ("param_m1", "payload", "multisine_amplitude"):
            draws = f[f"draws/{name}"][()].reshape(6, 3, -1)
            np.testing.assert_array_equal(draws, np.broadcast_to(draws[0], draws.shape), err_msg=name)
    # the point with the config's gains gives the Monte Carlo run's per-sample metrics
    spec = RunSpec.from_config(grid_cfg)
    mc_metrics, mc_draws = row_function(spec, "ndo")(*mc_arguments(spec, np.arange(3)))
    p = int(np.flatnonzero((data.design.values[:, 0] == 5.0) & (data.design.values[:, 1] == 20.0))[0])
    for k in ("rms_total_late", "rms_z1_late", "peak_tau", "chattering", "status"):
        np.testing.assert_allclose(data.metrics["ndo"][k][p], np.asarray(mc_metrics[k])[:3], rtol=1e-12, err_msg=k)
    assert "as configured: p95(rms_total_late)" in summary_text(data)


def test_fresh_samples_and_traced_scales(tmp_path):
    # c1 × h as in the grid fixture (the same compiled function), times the parameter uncertainty scale
    axes = [*GRID["axes"][:1], {"name": "h", "values": [0.2, 20.0]}, {"name": "params", "values": [0.5, 1.0, 2.0]}]
    sweep = {"axes": axes, "common_random_numbers": False}
    fresh = run_sweep(validate(with_sweep(sweep)), out_dir=tmp_path / "fresh", progress=False, report=False)
    sweep["common_random_numbers"] = True
    common = run_sweep(validate(with_sweep(sweep)), out_dir=tmp_path / "crn", progress=False, report=False)
    assert fresh.times.traces == common.times.traces == {"ndo": 0}
    nominal, scale = 2.0, np.array([0.5, 1.0, 2.0])[None, None, :, None]  # m1 of cart2link
    with h5py.File(fresh.path, "r") as ff, h5py.File(common.path, "r") as fc:
        assert ff["draws/param_m1"].shape == (2, 2, 3, 3) and not ff.attrs["common_random_numbers"]
        u_fresh = ((ff["draws/param_m1"][()] / nominal - 1) / scale / 0.2).reshape(12, 3)
        u_common = ((fc["draws/param_m1"][()] / nominal - 1) / scale / 0.2).reshape(12, 3)
    # common: the scale multiplies the same U(-1, 1) draw at every point; fresh: other draws per point
    np.testing.assert_allclose(u_common, np.broadcast_to(u_common[0], u_common.shape), rtol=1e-9)
    assert np.abs(u_common).max() <= 1.0 and np.abs(u_fresh).max() <= 1.0
    assert min(np.abs(u_fresh[i] - u_fresh[j]).max() for i in range(12) for j in range(i)) > 1e-6


def test_file_layout_dimension_scales_and_point_statistics(grid_run):
    res, data = grid_run
    with h5py.File(res.path, "r") as f:
        assert f.attrs["kind"] == "mmjax.sweep" and list(f.attrs["point_dims"]) == ["c1", "h"]
        m = f["ndo/metrics/rms_z1_late"]
        assert m.shape == (2, 3, 3, 3)  # c1 × h × sample × channel
        assert [m.dims[i][0].name for i in range(4)] == ["/c1_axis", "/h_axis", "/sample", "/channel"]
        np.testing.assert_array_equal(f["h"][()], [0.01, 0.2, 20.0])
        s = f["ndo/stats/rms_total_late"]
        assert s.shape == (2, 3, 7) and s.dims[2][0].name == "/statistic"
        assert list(s.attrs["statistics"]) == list(STATISTICS)
        np.testing.assert_array_equal(f["stable"][()], [[False, True, True], [False, True, True]])
        assert f["gains/h"].shape == (2, 3, 3) and f["scales/params"].shape == (2, 3)
        assert f["points_done"][()].all() and f.attrs["complete"]
    # statistics per point are the Monte Carlo statistics of the point's samples
    for p in range(6):
        np.testing.assert_allclose(
            data.stats["ndo"]["rms_total_late"][p], batch_statistics(data.metrics["ndo"]["rms_total_late"][p])
        )
    fail = data.metrics["ndo"]["rms_total_late"] > 0.02
    np.testing.assert_array_equal(data.failure["ndo"]["k"], fail.sum(1))
    assert (data.failure["ndo"]["n"] == 3).all()
    # the best point is a stable one
    best = int(data.best["ndo"]["point"])
    assert data.stable[best]
    vals = data.values("p95(rms_total_late)", "ndo")
    assert vals[best] == vals[data.stable].min()


def test_interrupted_sweep_resumes_to_the_same_file(grid_cfg, grid_run, tmp_path):
    part = run_sweep(grid_cfg, out_dir=tmp_path, progress=False, report=False, max_chunks=1)
    assert not part.complete
    with h5py.File(part.path, "r") as f:
        assert f.attrs["n_chunks_done"] == 1
        assert f["points_done"][()].sum() == 2  # rows 0..7: points 0 and 1 (3 samples each)
        assert np.isnan(f["ndo/metrics/rms_total_late"][1, 2]).all()
    rest = run_sweep(grid_cfg, out_dir=tmp_path, progress=False, report=False)
    assert rest.complete and rest.times.chunks_run == 2
    equal_files(rest.path, grid_run[0].path)
    changed = validate(with_sweep({**GRID, "axes": [GRID["axes"][0], {"name": "h", "values": [0.2, 20]}]}))
    with pytest.raises(ConfigMismatch, match="different config"):
        run_sweep(changed, out_dir=tmp_path, progress=False, report=False)


# --------------------------------------------------------------------------- margins and figures


def test_robustness_margin():
    s = np.array([0.0, 0.5, 1.0, 1.5, 2.0])
    n = np.full(5, 400)
    m = robustness_margin(s, [0, 2, 10, 40, 200], n, level=0.05)
    # p = 0, 0.005, 0.025, 0.1, 0.5: under 5 % up to 1.0; CP upper at 1.0 is 0.045 < 0.05; lower at 1.5 is 0.07
    assert (m.estimate, m.lo, m.hi, m.censored) == (1.0, 1.0, 1.0, False)
    m = robustness_margin(s, [0, 0, 0, 1, 1], np.full(5, 20), level=0.05)
    assert m.estimate == 2.0 and m.censored and np.isnan(m.lo) and m.hi == 2.0  # 20 samples certify nothing
    m = robustness_margin(s[::-1], [200, 40, 10, 2, 0], n, level=0.05)  # order of the scales does not matter
    assert m.estimate == 1.0
    assert np.isnan(robustness_margin(s, [30] * 5, n, level=0.05).estimate)


def test_heatmaps_lines_margins_and_boundary(grid_run, tmp_path):
    res, data = grid_run
    # h × c1: the boundary h (c1 + 5) = 1/4 crosses the plotted area; c1 × k at h = 20 does not
    gx, gy = np.linspace(0.5, 6.0, 50), np.geomspace(0.005, 30.0, 60)
    m = stability_boundary_mesh(data, data.design.axes[0], data.design.axes[1], gx, gy, {})
    assert m.shape == (60, 50) and m.min() < 0 < m.max()
    np.testing.assert_allclose(m, gy[:, None] * (gx[None, :] + 5.0) - 0.25)
    figs = report_sweep(res.path, tmp_path)
    names = {p.rsplit("/", 1)[1] for p in figs}
    assert {"heatmap_p95_rms_total_late_c1_h.png", "heatmap_failure_c1_h.png", "sweep_summary.md"} <= names
    p = heatmap(data, "max(peak_tau[theta1])", "h", "c1", tmp_path)
    assert p.stat().st_size > 10_000
    with pytest.raises(ValueError, match="no axis 'k'"):
        heatmap(data, "failure", "c1", "k", tmp_path)

    # three axes (c1 × h as above, the same compiled function) with an uncertainty scale: lines and margins
    axes = [
        {"name": "c1", "values": [2.0, 5.0]},
        {"name": "h", "values": [0.2, 20.0]},
        {"name": "params", "values": [0.0, 2.0, 4.0]},
    ]
    raw = with_sweep({"axes": axes, "statistics": ["failure"], "bootstrap": 99})
    sc = run_sweep(validate(raw), out_dir=tmp_path / "scale", progress=False)
    names = {p.name for p in sc.figures}
    assert {
        "heatmap_failure_c1_h.png",
        "heatmap_failure_c1_params.png",
        "lines_params.png",
        "margins.md",
        "margins.csv",
        "margin_params_vs_c1.png",
    } <= names
    assert len(read_sweep(sc.path, per_sample=False).values("failure", "ndo")) == 12
    assert "margin in params" in summary_text(sc.path)
    assert scale_lines(sc.path, "params", tmp_path, statistic="p90(rms_z1_late[theta2])").exists()


def test_cli_sweep_and_report(tmp_path, capsys):
    toml = tmp_path / "s.toml"
    toml.write_text(
        textwrap.dedent("""
        [run]
        name = "cli-sweep"
        seed = 3
        [simulation]
        horizon = 0.2
        transient = 0.1
        [mc]
        samples = 3
        chunk_size = 8
        observers = ["ndo"]
        failure = "rms_total_late > 0.02"
        [uncertainty]
        payload = [0.0, 1.0]
        [uncertainty.params]
        m1 = { dist = "uniform", rel = 0.2 }
        [uncertainty.disturbance.multisine]
        modes = 1
        amplitude = [0.0, 0.5]
        [sweep]
        statistics = ["failure"]
        [[sweep.axes]]
        name = "c1"
        values = [1.0, 5.0]
        [[sweep.axes]]
        name = "h"
        values = [0.2, 20.0]
    """)
    )
    assert main(["sweep", str(toml), "--out", str(tmp_path / "o"), "--samples", "2"]) == 0
    out, err = capsys.readouterr()
    assert "grid sweep over c1 (2) × h (2): 4/4 points × 2 samples" in out and "results:" in out
    # no progress bar when not a terminal: log lines (compile time, progress with the rate)
    assert "\r" not in err and all(line.startswith("mmjax: ") for line in err.splitlines()), err
    assert "compiled in" in err and "4/4 points (100 %)" in err
    assert main(["report", str(tmp_path / "o" / "sweep.h5"), "--out", str(tmp_path / "r")]) == 0
    assert "heatmap_failure_c1_h.png" in capsys.readouterr().out
    assert main(["sweep", str(toml), "--set", "sweep.axes=[]"]) == 2
    assert "sweep.axes: expected a non-empty list" in capsys.readouterr().err
    with h5py.File(tmp_path / "o" / "sweep.h5", "r") as f:
        assert [a["key"] for a in json.loads(f.attrs["axes"])] == ["c1", "h"]
