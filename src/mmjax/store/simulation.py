"""HDF5 results files (host side; never imported by the jitted core).

Simulation files: one group per run variant (``ndo``, ``none``) holding the
decimated trajectories; metrics as group attributes; the resolved config
(JSON) and provenance as file attributes; units and descriptions as dataset
attributes. Files are written to a temporary name and renamed when complete,
so a crash never leaves a truncated file under the final name.
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np

from mmjax.config.validation import to_json
from mmjax.core.metrics import METRIC_INFO
from mmjax.provenance import now

TRAJECTORY_INFO = {
    "t": ("s", "time"),
    "q": ("q", "joint positions"),
    "qd": ("qd", "joint velocities"),
    "q_d": ("q", "desired joint positions"),
    "pose": ("pose", "base pose from the constraint (nonholonomic models)"),
    "pose_d": ("pose", "desired base pose of the reference (NaN if it prescribes none)"),
    "tau": ("tau", "applied control input"),
    "tau_cmd": ("tau", "commanded control input (before saturation)"),
    "d": ("tau", "external disturbance d(t)"),
    "d_lumped": ("tau", "lumped disturbance the observer should estimate"),
    "d_hat": ("tau", "disturbance estimate"),
    "s": ("qd", "sliding variable s = k z1 + z2"),
}


def unit_for(kind: str, model) -> str:
    """A unit string for a unit kind and a model's channels."""
    if kind == "q":
        return ", ".join(model.units)
    if kind == "qd":
        return ", ".join(f"{u}/s" for u in model.units)
    if kind == "tau":
        return ", ".join(model.torque_units)
    if kind == "pose":
        return "m, m, rad"
    return kind


def write_attrs(obj, attrs: dict):
    for k, v in attrs.items():
        obj.attrs[k] = v


def atomic_path(path: Path) -> Path:
    return path.with_name(path.name + ".partial")


def write_simulation(path, cfg: dict, prov: dict, model, runs: dict[str, tuple[dict, dict]]):
    """Write a simulation file.

    Args:
        path: destination .h5.
        cfg: resolved config; prov: provenance dict.
        model: the `Model` (for units and channel names).
        runs: variant name -> (trajectory dict of arrays (T, ...), metrics dict).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = atomic_path(path)
    with h5py.File(tmp, "w") as f:
        f.attrs["config"] = to_json(cfg)
        f.attrs["kind"] = "mmjax.simulate"
        f.attrs["channels"] = list(model.channels)
        write_attrs(f, prov)
        for variant, (traj, metrics) in runs.items():
            g = f.create_group(variant)
            for name, arr in traj.items():
                arr = np.asarray(arr)
                ds = g.create_dataset(name, data=arr, compression="gzip", shuffle=True)
                unit, desc = TRAJECTORY_INFO.get(name, ("", name))
                ds.attrs["units"] = unit_for(unit, model)
                ds.attrs["description"] = desc
            m = g.create_group("metrics")
            for name, val in metrics.items():
                ds = m.create_dataset(name, data=np.asarray(val))
                unit, desc = METRIC_INFO[name]
                ds.attrs["units"] = unit_for(unit, model)
                ds.attrs["description"] = desc
        f.attrs["end_time"] = now()
    os.replace(tmp, path)
    return path
