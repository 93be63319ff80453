"""Simulation results files (``simulate.h5``): decimated trajectories of each run variant.

attrs: kind="mmjax.simulate", schema_version, config (JSON), config_hash, provenance,
       channels, channel_units, input_units, end_time
/channel (n,)                     dimension scale (coordinates); every axis a named dimension
/<variant>/t (T,)                 time, the dimension scale ``t`` of the variant's trajectories
/<variant>/<signal> (T, ...)      trajectories (t, q, qd, q_d, tau, d_hat, ...; mmjax.domain.catalog)
/<variant>/metrics/<name> ([n])   metrics of the run
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import h5py
import numpy as np

from mmjax.config import Config
from mmjax.domain.catalog import METRIC_INFO, TRAJECTORY_INFO, ChannelInfo, metric_dims, trajectory_dims
from mmjax.domain.choices import variant_label
from mmjax.runtime import now
from mmjax.store.files import atomic_h5, dimension_scale, open_results, put, read_channels, read_config, write_header

KIND = "mmjax.simulate"


def write_simulation(path, cfg: Config, prov: dict, channels: ChannelInfo, runs: dict[str, tuple[dict, dict]]) -> Path:
    """Write a simulation file atomically.

    runs: variant name -> (trajectory dict of arrays (T, ...), metrics dict).
    """
    with atomic_h5(path) as f:
        write_header(f, KIND, cfg, prov, channels)
        dimension_scale(f, "channel", channels.names, "channel (joint or base coordinate)")
        for variant, (traj, metrics) in runs.items():
            f.create_group(variant).attrs["label"] = variant_label(variant)
            dimension_scale(f, f"{variant}/t", traj["t"], TRAJECTORY_INFO["t"][1], "s")
            for name, arr in traj.items():
                if name == "t":
                    continue
                unit, desc = TRAJECTORY_INFO.get(name, ("", name))
                arr = np.asarray(arr)
                units = channels.dataset_units(unit)
                put(f, f"{variant}/{name}", arr, units, desc, dims=trajectory_dims(name, arr.ndim))
            for name, val in metrics.items():
                unit, desc = METRIC_INFO[name]
                put(f, f"{variant}/metrics/{name}", val, channels.dataset_units(unit), desc, dims=metric_dims(name))
        f.attrs["end_time"] = now()
    return Path(path)


@dataclasses.dataclass
class SimulationData:
    """A ``simulate.h5`` read back: trajectories[variant][signal], metrics[variant][name]."""

    cfg: Config
    channels: ChannelInfo
    trajectories: dict
    metrics: dict
    attrs: dict


def read_simulation(path) -> SimulationData:
    with open_results(path, KIND) as f:
        variants = [k for k in f if isinstance(f[k], h5py.Group)]  # the root's datasets are dimensions
        traj = {v: {k: f[f"{v}/{k}"][()] for k in f[v] if k != "metrics"} for v in variants}
        metrics = {v: {k: f[f"{v}/metrics/{k}"][()] for k in f[f"{v}/metrics"]} for v in variants}
        return SimulationData(read_config(f.attrs), read_channels(f.attrs), traj, metrics, dict(f.attrs))
