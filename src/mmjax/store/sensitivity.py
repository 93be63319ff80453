"""Sensitivity results files (``sensitivity.h5``), written atomically, read back.

Layout (dimension scales ``input``, ``output``, ``row``, ``target``, ``parameter``, ``gradient_sample``,
``gradient_target``)::

    attrs: kind="mmjax.sensitivity", config, provenance, channels, source ("config" or the mc file),
           main_target, confidence, resamples, n_used, seconds_<phase>
    /input (d,), /output (m,)                  the sampled quantities and the metric columns
    /data/inputs (R, d), /data/outputs (R, m)  the rows the correlations are over
    /correlation/<measure>/{value,lo,hi} (m, d)  pearson, spearman, prcc, src; interval lo..hi (bootstrap)
    /box/{lo,hi,nominal} (d,)                   (from a config) the box
    /design/points (P, d), /design/metrics/<name> (P[, n])   (from a config) the Saltelli design and its metrics
    /sobol/{S1,S1_conf,ST,ST_conf} (k, d)       (from a config) per target; interval S ± conf
    /gradient/{at (G, p), values (G, t), jacobian (G, t, p)}  (from a config) exact local sensitivities
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from mmjax.config import Config
from mmjax.domain.catalog import METRIC_INFO, ChannelInfo, metric_dims
from mmjax.store.files import atomic_h5, dimension_scale, open_results, put, read_channels, read_config, write_header
from mmjax.store.laws import FileLaws

KIND = "mmjax.sensitivity"


def _names(values) -> np.ndarray:
    return np.array([str(v) for v in values], dtype="S")


def write_sensitivity_file(
    path,
    cfg,
    prov,
    channels: ChannelInfo,
    *,
    source: str,
    corr,
    data,
    seconds: dict,
    sobol: dict | None = None,
    box=None,
    design=None,
    gradients: dict | None = None,
    attrs: dict | None = None,
    laws: FileLaws | None = None,
) -> Path:
    """Write ``sensitivity.h5`` (see the module docstring); corr: `Correlations`; data: (X, Y) rows; laws:
    the source file's descriptions (`mmjax.store.files.write_header`)."""
    X, Y = data
    with atomic_h5(path) as f:
        write_header(
            f,
            KIND,
            cfg,
            prov,
            channels,
            laws,
            source=source,
            confidence=corr.confidence,
            resamples=corr.resamples,
            n_used=corr.n_used,
            **{f"seconds_{k}": v for k, v in seconds.items()},
            **(attrs or {}),
        )
        dimension_scale(f, "input", _names(corr.inputs), "sampled quantity")
        dimension_scale(f, "output", _names(corr.outputs), "metric column")
        dimension_scale(f, "row", np.arange(len(X)), "sample the statistics are over")
        put(f, "data/inputs", X, description="sampled quantities of each row", dims=("row", "input"))
        put(f, "data/outputs", Y, description="metric columns of each row", dims=("row", "output"))
        put(f, "data/n_rows", corr.n_rows, description="rows each output's statistics are over", dims=("output",))
        for m, v in corr.value.items():
            for part, arr in (("value", v), ("lo", corr.lo[m]), ("hi", corr.hi[m])):
                put(
                    f, f"correlation/{m}/{part}", arr, description=f"{m} correlation ({part})", dims=("output", "input")
                )
        if box is not None:
            for k in ("lo", "hi", "nominal"):
                put(f, f"box/{k}", getattr(box, k), description=f"{k} of each box coordinate", dims=("input",))
        if design is not None:
            points, metrics = design
            dimension_scale(f, "point", np.arange(len(points)), "design point")
            put(f, "design/points", points, description="Saltelli design (physical values)", dims=("point", "input"))
            if metrics:
                dimension_scale(f, "channel", channels.names, "channel (joint or base coordinate)")
            for k, v in metrics.items():
                unit, desc = METRIC_INFO[k]
                put(f, f"design/metrics/{k}", v, channels.dataset_units(unit), desc, dims=("point", *metric_dims(k)))
        if sobol:
            dimension_scale(f, "target", _names(sobol), "metric of the Sobol indices")
            for k in ("S1", "S1_conf", "ST", "ST_conf"):
                put(
                    f,
                    f"sobol/{k}",
                    np.stack([getattr(s, k) for s in sobol.values()]),
                    description=f"Sobol {k}",
                    dims=("target", "input"),
                )
            put(
                f,
                "sobol/n_nonfinite",
                np.array([s.n_nonfinite for s in sobol.values()]),
                description="design rows with a non-finite metric",
                dims=("target",),
            )
        if gradients:
            dimension_scale(f, "parameter", _names(gradients["parameters"]), "physical parameter")
            dimension_scale(f, "gradient_target", _names(gradients["targets"]), "differentiated target")
            dimension_scale(f, "gradient_sample", np.arange(len(gradients["at"])), "design point (A rows)")
            put(
                f,
                "gradient/at",
                gradients["at"],
                description="parameter values at each sample",
                dims=("gradient_sample", "parameter"),
            )
            put(
                f,
                "gradient/values",
                gradients["values"],
                description="target values (smoothed law)",
                dims=("gradient_sample", "gradient_target"),
            )
            put(
                f,
                "gradient/jacobian",
                gradients["jacobian"],
                description="d target / d parameter per sample (forward mode, exact)",
                dims=("gradient_sample", "gradient_target", "parameter"),
            )
    return Path(path)


@dataclasses.dataclass
class SensitivityData:
    """A sensitivity file read back (missing parts None)."""

    cfg: Config
    channels: ChannelInfo
    attrs: dict
    inputs: list
    outputs: list
    X: np.ndarray
    Y: np.ndarray
    correlation: dict
    sobol: dict | None
    sobol_targets: list | None
    box: dict | None
    gradients: dict | None
    n_rows: np.ndarray | None = None


def _decode(a) -> list[str]:
    return [s.decode() if isinstance(s, bytes) else str(s) for s in a]


def read_sensitivity(path) -> SensitivityData:
    with open_results(path, KIND) as f:
        corr = {m: {p: f[f"correlation/{m}/{p}"][()] for p in ("value", "lo", "hi")} for m in f["correlation"]}
        sobol = {k: f[f"sobol/{k}"][()] for k in f["sobol"]} if "sobol" in f else None
        grads = None
        if "gradient" in f:
            grads = {k: f[f"gradient/{k}"][()] for k in f["gradient"]}
            grads.update(parameters=_decode(f["parameter"][()]), targets=_decode(f["gradient_target"][()]))
        box = {k: f[f"box/{k}"][()] for k in f["box"]} if "box" in f else None
        return SensitivityData(
            read_config(f.attrs),
            read_channels(f.attrs),
            dict(f.attrs),
            _decode(f["input"][()]),
            _decode(f["output"][()]),
            f["data/inputs"][()],
            f["data/outputs"][()],
            corr,
            sobol,
            _decode(f["target"][()]) if "target" in f else None,
            box,
            grads,
            f["data/n_rows"][()] if "n_rows" in f["data"] else None,
        )
