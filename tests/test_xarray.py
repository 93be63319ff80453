"""Results files open in xarray: every group of every kind of file (simulate, mc shard and merged,
grid and point sweeps, tune), with named dimensions, str channel coordinates, CF ``units`` and
``long_name``, and the values h5py reads from the same datasets."""

from __future__ import annotations

import copy
import warnings

import h5py
import jax.numpy as jnp
import numpy as np
import pytest

import mmjax
from mmjax.core.models import MODELS, Model, register_model
from mmjax.core.pytree import pytree_dataclass
from mmjax.domain.catalog import STATISTICS
from mmjax.store.montecarlo import merge_mc

xr = pytest.importorskip("xarray")

RAW = {
    "run": {"name": "xr", "seed": 3},
    "simulation": {"horizon": 0.2, "transient": 0.1},
    "output": {"compare_without_observer": False},  # one variant: one compile per job
    "mc": {"samples": 6, "chunk_size": 3, "observers": ["ndo"], "failure": "rms_total_late > 0.02"},
    "uncertainty": {
        "params": {"m1": {"dist": "uniform", "rel": 0.2}},
        "payload": [0.0, 1.0],
        "disturbance": {"multisine": {"modes": 2, "amplitude": [0.0, 0.5]}},
    },
}
CHANNELS = ["x", "theta1", "theta2"]


@pytree_dataclass
class MassParams:
    m: jnp.ndarray


# a free point mass in the plane: tuning through it compiles in half the time of the default model
MASS = Model(
    name="xarray_test_mass",
    n=2,
    nominal=MassParams(jnp.asarray(1.0)),
    mass_matrix=lambda p, q: p.m * jnp.eye(2, dtype=q.dtype),
    coriolis_force=lambda p, q, qd: jnp.zeros_like(qd),
    gravity=lambda p, q: jnp.zeros_like(q),
    channels=("x", "y"),
    units=("m", "m"),
    torque_units=("N", "N"),
)
TUNE_RAW = {
    "run": {"name": "xr-tune"},
    "model": {"name": MASS.name},
    "simulation": {"horizon": 0.2, "transient": 0.1},
    "mc": {"observers": ["ndo"]},
    "uncertainty": {"params": {"m": {"dist": "uniform", "rel": 0.2}}},
    "tune": {
        "gains": ["c1", "k"],
        "train_samples": 2,
        "val_samples": 3,
        "val_curve_samples": 2,
        "steps": 3,
        "steps_per_call": 3,
    },
}


def with_(**sections):
    raw = copy.deepcopy(RAW)
    for k, v in sections.items():
        raw[k] = {**raw.get(k, {}), **v}
    return raw


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """One tiny results file of each kind: name -> path."""
    out = tmp_path_factory.mktemp("xr")
    quiet = dict(progress=False, report=False)
    paths = {"simulate": mmjax.simulate(RAW, out=out / "sim", figures=False).path}
    shards = [mmjax.monte_carlo(RAW, out=out / f"shard{r}", shard=(r, 2), **quiet).path for r in (0, 1)]
    paths["mc_shard"] = shards[0]
    paths["mc_merged"] = merge_mc(shards, out / "merged.h5")[0]
    small = {"samples": 3, "chunk_size": 3}
    grid = {"axes": [{"name": "c1", "values": [1.0, 5.0]}, {"name": "params", "values": [0.5, 1.0]}]}
    paths["sweep_grid"] = mmjax.sweep(with_(mc=small, sweep=grid), out=out / "grid", **quiet).path
    lhs = {
        "design": "lhs",
        "points": 3,
        "axes": [{"name": "c1", "range": [1.0, 5.0]}, {"name": "params", "range": [0.5, 1.0]}],
    }
    paths["sweep_lhs"] = mmjax.sweep(with_(mc=small, sweep=lhs), out=out / "lhs", **quiet).path
    register_model(MASS)
    try:
        paths["tune"] = mmjax.tune(TUNE_RAW, out=out / "tune", **quiet).path
    finally:
        MODELS.pop(MASS.name, None)
    return paths


def open_checked(path, channels=CHANNELS):
    """The file's DataTree (by `to_xarray`), checked variable by variable against h5py: no phony or
    unnamed dimension (and no warning about one), units and long_name, equal values, str labels."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tree = mmjax.load(path).to_xarray()
        assert tree.attrs["schema_version"] == 2
        n = 0
        with h5py.File(path, "r") as f:
            for node in tree.subtree:
                for name, var in node.to_dataset(inherit=False).variables.items():
                    where = f"{node.path.rstrip('/')}/{name}"
                    # one CF unit string, or none and the unit of each channel where they differ
                    units, per = var.attrs.get("units"), var.attrs.get("component_units")
                    assert var.attrs.get("long_name") and (units is None) != (per is None), where
                    assert per is not None or ("," not in units and units.strip()), (where, units)
                    assert per is None or (len(set(per)) > 1 and all(per)), (where, per)
                    assert not any(d.startswith("phony_dim") for d in var.dims), (where, var.dims)
                    raw = f[where][()]
                    if raw.dtype.kind in "OS":
                        raw = np.array([x.decode() for x in np.atleast_1d(raw)])
                        assert all(type(x) is str for x in var.values.tolist()), where
                    assert var.dtype == raw.dtype or var.dtype.kind == "U", (where, var.dtype, raw.dtype)
                    np.testing.assert_array_equal(var.values, raw, err_msg=where)
                    n += 1
    assert n > 10
    assert tree["channel"].values.tolist() == channels
    return tree


def test_simulate_file(files):
    tree = open_checked(files["simulate"])
    q = tree["ndo/q"]
    assert q.dims == ("t", "channel") and list(q.attrs["component_units"]) == ["m", "rad", "rad"]
    assert "units" not in q.attrs and q.attrs["long_name"]
    assert tree["ndo/t"].attrs["units"] == "s" and tree["ndo/t"].size == q.shape[0]
    assert q.sel(channel="theta2").values.tolist() == q.values[:, 2].tolist()
    assert tree["ndo/metrics/rms_z1"].dims == ("channel",) and tree["ndo/metrics/rms_total"].dims == ()
    assert tree["ndo/pose"].dims == ("t", "pose_component")
    assert tree["ndo"].attrs["label"] == "SMC + NDO"


@pytest.mark.parametrize("kind", ["mc_shard", "mc_merged"])
def test_monte_carlo_files(files, kind):
    tree = open_checked(files[kind])
    m = tree["ndo/metrics/rms_z1_late"]
    assert m.dims == ("sample", "channel") and list(m.attrs["component_units"]) == ["m", "rad", "rad"]
    assert tree["sample"].values.tolist() == list(range(6))
    assert tree["statistic"].values.tolist() == list(STATISTICS)
    assert tree["draws/multisine_amplitude"].dims == ("sample", "channel", "multisine_mode")
    assert tree["draws/payload"].attrs["units"] == "kg" and tree["chunks_done"].dims == ("chunk",)
    st = tree["ndo/stats/peak_tau"]
    assert st.dims == ("statistic", "channel") and list(st.attrs["component_units"]) == ["N", "N m", "N m"]
    res = mmjax.load(files[kind])
    assert float(st.sel(statistic="p95", channel="x")) == res.statistics["ndo"]["peak_tau"]["p95"][0]
    done = res.samples_done
    assert done.sum() == (3 if kind == "mc_shard" else 6)
    assert np.isnan(m.values[~done]).all() and np.isfinite(m.values[done]).all()
    if kind == "mc_merged":
        assert "shard0" in tree.attrs["merged_from"]


def test_grid_sweep_file(files):
    tree = open_checked(files["sweep_grid"])
    st = tree["ndo/stats/rms_total_late"]
    assert st.dims == ("c1_axis", "params_axis", "statistic")
    assert tree["c1_axis"].values.tolist() == [1.0, 5.0] and tree["params_axis"].values.tolist() == [0.5, 1.0]
    assert tree["ndo/metrics/rms_z1"].dims == ("c1_axis", "params_axis", "sample", "channel")
    # gains/c1 and scales/params are the group's own variables, not the axes' coordinates
    assert tree["gains/c1"].dims == ("c1_axis", "params_axis", "channel") and tree["gains/c1"].attrs["units"] == "1/s"
    assert tree["scales/params"].values[:, 1].tolist() == [1.0, 1.0]
    assert tree["config_gains/c1"].dims == ("channel",)
    p95 = st.sel(c1_axis=5.0, params_axis=1.0, statistic="p95")
    data = mmjax.load(files["sweep_grid"]).data
    assert float(p95) == data.stats["ndo"]["rms_total_late"][3, STATISTICS.index("p95")]
    assert tree["ndo/failure/p"].dims == ("c1_axis", "params_axis")


def test_point_sweep_file(files):
    tree = open_checked(files["sweep_lhs"])
    assert tree["c1"].dims == ("point",) and tree["point"].values.tolist() == [0, 1, 2]
    assert tree["ndo/metrics/rms_z1"].dims == ("point", "sample", "channel")
    assert tree["ndo/stats/rms_z1"].dims == ("point", "statistic", "channel")
    assert tree["gains/c1"].sel(channel="x").values.tolist() == tree["c1"].values.tolist()
    assert tree["scales/params"].values.tolist() == tree["params"].values.tolist()


def test_tune_file(files):
    tree = open_checked(files["tune"], ["x", "y"])
    assert tree["history/loss"].dims == ("step",) and tree["step"].values.tolist() == [0, 1, 2]
    assert tree["history/val_loss"].dims == ("val_step",)
    assert tree["history/gains/c1"].dims == ("step", "channel")
    assert tree["history/gains/eta"].attrs["units"] == "m/s^2"  # both channels: one unit string
    assert tree["validation/tuned/metrics/rms_z1"].dims == ("val_samples", "channel")
    assert tree["validation/default/stats/rms_total_late"].dims == ("statistic",)
    assert tree["gains/tuned/k"].dims == ("channel",)


@pytest.mark.parametrize("kind", ["simulate", "mc_merged", "sweep_grid", "sweep_lhs", "tune"])
def test_cf_coordinates_flags_and_conventions(files, kind):
    """Every dimension of every variable has a coordinate variable (chunk, multisine_mode, pose_component
    included); status carries CF flag_values (of its own type) and flag_meanings; the file says Conventions."""
    from mmjax.domain.choices import NOT_RUN, Status

    tree = mmjax.load(files[kind]).to_xarray()
    assert tree.attrs["Conventions"] == "CF-1.10"
    n_status = 0
    for node in tree.subtree:
        ds = node.to_dataset()  # coordinates of the ancestors included, as netCDF scopes dimensions
        for name, var in ds.variables.items():
            for d in var.dims:
                assert d in ds.coords and ds.coords[d].dims == (d,), (node.path, name, d)
            if name == "status":
                n_status += 1
                assert var.attrs["flag_values"].dtype == var.dtype
                codes = dict(zip(var.attrs["flag_values"].tolist(), var.attrs["flag_meanings"].split(), strict=True))
                assert codes == {NOT_RUN: "not_run", **{int(s): s.name.lower() for s in Status}}
                assert set(np.unique(var.values).tolist()) <= set(codes)
    assert n_status > 0
    if kind == "mc_merged":
        assert tree["chunk"].values.tolist() == [0, 1] and tree["multisine_mode"].values.tolist() == [0, 1]


def test_dimensions_made_without_values_get_coordinates(tmp_path):
    """A dimension the writer gives no values: labels where its entries have names (a pose's x, y, psi;
    not at another size), else the index, described."""
    from mmjax.store.files import dimension_scale, put

    with h5py.File(tmp_path / "d.h5", "w") as f:
        dimension_scale(f, "t", [0.0, 0.5], "time", "s")
        put(f, "g/pose", np.zeros((2, 3)), "m", "a pose", dims=("t", "pose_component"))
        put(f, "g/odd", np.zeros((2, 4)), "1", "four entries", dims=("t", "mode_x"))
        put(f, "g/more", np.zeros(4), "1", "the same dimension again", dims=("mode_x",))
    tree = xr.open_datatree(tmp_path / "d.h5", engine="h5netcdf")
    assert tree["pose_component"].values.tolist() == ["x", "y", "psi"]
    assert tree["mode_x"].values.tolist() == [0, 1, 2, 3] and tree["mode_x"].attrs["long_name"] == "index along mode_x"
    assert tree["g/odd"].dims == ("t", "mode_x") and tree["g/more"].dims == ("mode_x",)
