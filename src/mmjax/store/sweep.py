"""Sweep results files: assemble from chunks, read back, per-point statistics, robustness margins.

Layout of ``sweep.h5`` (h5py; every axis a named dimension, see `mmjax.store.files.put`, so xarray opens it).
``D...`` are the point dimensions: the grid axes for a grid design (one
dimension scale ``<key>_axis`` per axis, e.g. ``c1_axis`` × ``h_axis``; ``/<key>``
holds the same values), else one ``point`` dimension with the axis values as
(P,) variables ``/<key>``::

    attrs: kind="mmjax.sweep", schema_version, config (JSON), config_hash, provenance, design, axes (JSON),
           point_dims, n_points, n_samples, chunk_size, common_random_numbers, channels, channel_units, input_units,
           failure_spec, confidence, complete, n_chunks_done
    /<axis key> (n_axis,) or (P,)            axis values (grid: also the dimension scale /<axis key>_axis)
    /point (P,), /sample (N,), /channel (n,), /statistic (7,)   dimension scales
    /chunks_done (n_chunks,) bool, /points_done (D...) bool
    /stable (D...) bool                      h (c1 + k) > 1/4 on every channel
    /stability_margin (D...)                 min over channels of h (c1 + k) − 1/4
    /gains/<name> (D..., n), /scales/<name> (D...)   what each point ran with
    /config_gains/<name> (n,)                the config's own gains (L0 resolved)
    /draws/<name> (D..., N, ...)             per-sample drawn parameters and disturbances
    /<variant>/metrics/<name> (D..., N[, n]) per-sample metrics (variant: ndo | none)
    /<variant>/stats/<name> (D..., 7[, n])   mean, std, p50, p90, p95, p99, max per point
    /<variant>/worst/<name> (D...[, n])      index of the worst sample of each point
    /<variant>/failure/{k,n,p,ci_low,ci_high} (D...)   P(failure spec) per point, Clopper–Pearson
    /<variant> attrs: best_statistic, best_point, best_value, best_<axis key>: the gain setting
           whose worst sweep.statistic over the uncertainty-scale axes is smallest (stable points
           only), at its worst scale; best_point = −1 when no axis is a gain

Rows of chunks not (yet) run are NaN (status −1); statistics of a point use
its finished samples. The file is written to a temporary name and renamed:
it is always the previous complete version or the new one, never torn.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from mmjax.analysis.sweep import design_best, point_failures, point_statistics, statistic_values
from mmjax.config import Config
from mmjax.config.design import SweepDesign
from mmjax.config.sweep import Axis
from mmjax.domain.catalog import METRIC_INFO, STATISTICS, ChannelInfo, draw_dims, draw_info, metric_dims
from mmjax.domain.choices import variant_label
from mmjax.domain.specs import Statistic
from mmjax.runtime import now
from mmjax.store.files import (
    atomic_h5,
    dimension_scale,
    open_results,
    put,
    read_channels,
    read_config,
    rows_from_chunks,
    write_header,
)

KIND = "mmjax.sweep"


@dataclasses.dataclass
class PointTables:
    """What each design point runs with: gains[name] (P, n) or (P,) (every parameter of the controller
    and observer), scales[name] (P,), and its stability margin (P,): min over channels of the law's
    margin (SMC: h (c1 + k) − 1/4; +inf for a law without a condition); config_gains: the config's
    own values (derived defaults resolved); units: name -> unit kind (see `ChannelInfo.unit`);
    condition: the law's stability condition in words."""

    gains: dict
    scales: dict
    margin: np.ndarray
    config_gains: dict  # name -> (n,) or (): the config's own values (L0 resolved)
    units: dict = dataclasses.field(default_factory=dict)
    condition: str = ""

    @property
    def stable(self) -> np.ndarray:
        return self.margin > 0


# --------------------------------------------------------------------------- writing


def write_sweep_file(
    path,
    cfg: Config,
    prov: dict,
    channels: ChannelInfo,
    design: SweepDesign,
    tables: PointTables,
    n_samples: int,
    chunk_size: int,
    schema: tuple[dict, dict],
    chunks: dict,
) -> tuple[Path, bool]:
    """Write ``sweep.h5`` from chunk arrays {c: {"draws/x": rows, "<variant>/<metric>": rows}}.

    Rows are point-major (row r = sample r % N of point r // N); schema as for `write_mc_file`.
    """
    metric_schema, draw_schema = schema
    P, N, B = design.n_points, n_samples, chunk_size
    R = P * N
    cfg = Config.of(cfg)
    variants = cfg.variant_names
    data, done = rows_from_chunks(R, B, -(-R // B), draw_schema, metric_schema, variants, chunks)
    complete = bool(done.all())
    rows_done = np.repeat(done, B)[:R].reshape(P, N)
    data = {k: v.reshape(P, N, *v.shape[1:]) for k, v in data.items()}
    shape = design.shape
    grid = lambda a: a.reshape(*shape, *a.shape[1:])  # noqa: E731  (P, ...) -> (D..., ...)
    spec, conf = cfg.mc.failure, cfg.mc.confidence
    sweep = cfg.sweep
    primary = Statistic.parse(sweep.statistic, channels.names)
    tiebreak = Statistic.parse("p95(rms_total_late)", channels.names)

    with atomic_h5(path) as f:
        point_dims = [a.key for a in design.axes] if design.grid_shape is not None else ["point"]
        write_header(
            f,
            KIND,
            cfg,
            prov,
            channels,
            design=design.kind,
            axes=json.dumps([a.to_dict() for a in design.axes]),
            point_dims=point_dims,
            n_points=P,
            n_samples=N,
            chunk_size=B,
            common_random_numbers=bool(sweep.common_random_numbers),
            failure_spec=spec,
            confidence=conf,
            complete=complete,
            n_chunks_done=int(done.sum()),
        )
        f.attrs["end_time"] = now()
        dims = [f"{a.key}_axis" for a in design.axes] if design.grid_shape is not None else ["point"]
        if design.grid_shape is not None:  # not named `key`: that coordinate would shadow gains/<key>, scales/<key>
            for a, d in zip(design.axes, dims, strict=True):
                dimension_scale(f, d, np.asarray(a.values), a.label)
                put(f, a.key, np.asarray(a.values), description=a.label, dims=(d,))
        else:
            dimension_scale(f, "point", np.arange(P), "design point")
            for j, a in enumerate(design.axes):
                put(f, a.key, design.values[:, j], description=a.label, dims=("point",))
        for a in design.axes:
            f[a.key].attrs.update(
                {"axis": a.name, "scale": a.scale, "label": a.label, "display_factor": a.display_factor}
            )
        dimension_scale(f, "sample", np.arange(N), "Monte Carlo sample index (the same draws at every point)")
        dimension_scale(f, "channel", channels.names, "channel (joint or base coordinate)")
        dimension_scale(f, "statistic", STATISTICS, "statistic over the samples of a point")
        put(f, "chunks_done", done, description="the chunk is in the file", dims=("chunk",))

        def put_points(name, arr, trailing=(), units=None, description=None, **attrs):
            """Dataset (D..., *trailing) over the point dimensions."""
            return put(f, name, arr, units, description, dims=(*dims, *trailing), **attrs)

        put_points("points_done", grid(rows_done.all(1)), description="every sample of the point is in the file")
        condition = tables.condition or "none stated by the law"
        put_points(
            "stable",
            grid(tables.stable),
            description=f"the law's stability condition holds on every channel ({condition})",
        )
        put_points(
            "stability_margin",
            grid(tables.margin),
            description="min over channels of the law's stability margin (positive: the condition holds)",
        )
        for g, arr in tables.gains.items():
            unit = channels.dataset_units(tables.units.get(g, ""))
            put_points(f"gains/{g}", grid(arr), ["channel"][: arr.ndim - 1], unit, f"parameter {g} of each point")
        for g, arr in tables.config_gains.items():
            put(
                f,
                f"config_gains/{g}",
                arr,
                channels.dataset_units(tables.units.get(g, "")),
                f"parameter {g} of the config (derived defaults resolved)",
                dims=("channel",)[: np.ndim(arr)],
            )
        for s, arr in tables.scales.items():
            put_points(f"scales/{s}", grid(arr), description=f"uncertainty scale {s} of each point")
        for key, arr in data.items():
            name = key.rsplit("/", 1)[1]
            if key.startswith("draws/"):
                (unit, desc), trailing = draw_info(name), draw_dims(name, arr.ndim - 2)
            else:
                (unit, desc), trailing = METRIC_INFO[name], metric_dims(name)
            put_points(key, grid(arr), ["sample", *trailing], units=channels.dataset_units(unit), description=desc)
        for v in variants:
            g = f[v]
            g.attrs["label"] = variant_label(v)
            metrics = {k: data[f"{v}/metrics/{k}"] for k in metric_schema}
            stats, worst = point_statistics(metrics, rows_done)
            for k, st in stats.items():
                unit, desc = METRIC_INFO[k]
                put_points(
                    f"{v}/stats/{k}",
                    grid(st),
                    ["statistic", *metric_dims(k)],
                    channels.dataset_units(unit),
                    f"statistics of: {desc}",
                    statistics=list(STATISTICS),
                )
                put_points(
                    f"{v}/worst/{k}", grid(worst[k]), metric_dims(k), description=f"sample index of the largest {k}"
                )
            fail = point_failures(metrics, rows_done, spec, conf, channels.names)
            for k, arr in fail.items():
                put_points(f"{v}/failure/{k}", grid(arr), description=f"{k} of P({spec}) per point")
            vals = statistic_values(stats, fail, primary)
            eligible = rows_done.all(1) & tables.stable
            if not eligible.any():
                eligible = rows_done.all(1)
            tb = statistic_values(stats, fail, tiebreak) if primary.stat == "failure" else None
            ib = design_best(design.grid_shape, [a.is_scale for a in design.axes], vals, eligible, tb)
            g.attrs.update(
                {"best_statistic": primary.text, "best_point": ib, "best_value": float(vals[ib]) if ib >= 0 else np.nan}
            )
            for j, a in enumerate(design.axes):
                g.attrs[f"best_{a.key}"] = float(design.values[ib, j]) if ib >= 0 else np.nan
    return Path(path), complete


# --------------------------------------------------------------------------- reading


@dataclasses.dataclass
class SweepData:
    """A sweep file read back, every per-point array flat over the points (C order of the grid).

    metrics[variant][name] (P, N, ...); stats[variant][name] (P, 7, ...);
    failure[variant][k|n|p|ci_low|ci_high] (P,); gains[name] (P, n); scales[name] (P,);
    stable, margin, points_done (P,); design: the `SweepDesign` (axes and values (P, d)).
    """

    cfg: Config
    design: SweepDesign
    metrics: dict
    stats: dict
    failure: dict
    gains: dict
    scales: dict
    stable: np.ndarray
    margin: np.ndarray
    points_done: np.ndarray
    attrs: dict
    best: dict
    config_gains: dict

    @property
    def variants(self) -> list[str]:
        return self.cfg.variant_names

    @property
    def channels(self) -> list[str]:
        return list(self.channel_info.names)

    @property
    def channel_info(self) -> ChannelInfo:
        return read_channels(self.attrs)

    @property
    def complete(self) -> bool:
        return bool(self.attrs["complete"])

    def values(self, statistic: str | Statistic, variant: str) -> np.ndarray:
        """(P,) values of a statistic (see `mmjax.domain.specs.Statistic`) for one variant."""
        st = statistic if isinstance(statistic, Statistic) else Statistic.parse(statistic, self.channels)
        return statistic_values(self.stats[variant], self.failure[variant], st)


def read_sweep(path, per_sample: bool = True) -> SweepData:
    """Read a sweep file; ``per_sample=False`` skips the per-sample metrics (large)."""
    with open_results(path, KIND) as f:
        cfg = read_config(f.attrs)
        axes = tuple(Axis.from_dict(a) for a in json.loads(f.attrs["axes"]))
        P = int(f.attrs["n_points"])
        nd = len(f.attrs["point_dims"])
        flat = lambda ds: ds[()].reshape(P, *ds.shape[nd:])  # noqa: E731  (D..., ...) -> (P, ...)
        grid_shape = tuple(len(a.values) for a in axes) if f.attrs["design"] == "grid" else None
        if grid_shape is not None:
            mesh = np.meshgrid(*[f[a.key][()] for a in axes], indexing="ij")
            values = np.stack([m.reshape(-1) for m in mesh], axis=1)
        else:
            values = np.stack([f[a.key][()] for a in axes], axis=1)
        design = SweepDesign(str(f.attrs["design"]), axes, values, grid_shape)
        variants = cfg.variant_names
        metrics = (
            {v: {k: flat(f[f"{v}/metrics/{k}"]) for k in f[f"{v}/metrics"]} for v in variants} if per_sample else {}
        )
        stats = {
            v: {k: flat(f[f"{v}/stats/{k}"]) for k in f[f"{v}/stats"]} if "stats" in f[v] else {} for v in variants
        }
        failure = {v: {k: flat(f[f"{v}/failure/{k}"]) for k in f[f"{v}/failure"]} for v in variants}
        best = {v: {k[5:]: f[v].attrs[k] for k in f[v].attrs if k.startswith("best_")} for v in variants}
        return SweepData(
            cfg=cfg,
            design=design,
            metrics=metrics,
            stats=stats,
            failure=failure,
            gains={k: flat(f[f"gains/{k}"]) for k in f["gains"]},
            scales={k: flat(f[f"scales/{k}"]) for k in f["scales"]},
            stable=flat(f["stable"]),
            margin=flat(f["stability_margin"]),
            points_done=flat(f["points_done"]),
            attrs=dict(f.attrs),
            best=best,
            config_gains={k: f[f"config_gains/{k}"][()] for k in f["config_gains"]},
        )
