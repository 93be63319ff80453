"""Sweep results files: assemble from chunks, read back, per-point statistics, robustness margins.

Layout of ``sweep.h5`` (plain h5py; dimension scales so xarray can name the axes).
``D...`` are the point dimensions: the grid axes for a grid design (one
dimension scale per axis, e.g. ``c1`` × ``k``), else one ``point`` dimension
with the axis values as (P,) coordinates::

    attrs: kind="mmjax.sweep", config (JSON), config_hash, provenance, design, axes (JSON),
           point_dims, n_points, n_samples, chunk_size, common_random_numbers, channels,
           failure_spec, confidence, complete, n_chunks_done
    /<axis key> (n_axis,) or (P,)            axis values (grid: dimension scales)
    /point (P,), /sample (N,), /channel (n,), /statistic (7,)   dimension scales
    /chunks_done (n_chunks,) bool, /points_done (D...) bool
    /stable (D...) bool                      h (c1 + k) > 1/4 on every channel
    /stability_margin (D...)                 min over channels of h (c1 + k) − 1/4
    /gains/<name> (D..., n), /scales/<name> (D...)   what each point ran with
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
import os
from pathlib import Path
from typing import NamedTuple

import h5py
import numpy as np

from mmjax.config.validation import from_json, to_json
from mmjax.store.simulation import unit_for
from mmjax.engine.journal import config_hash
from mmjax.core.metrics import METRIC_INFO
from mmjax.core.models import get_model
from mmjax.provenance import now
from mmjax.store.montecarlo import STATISTICS, _draw_schema, _metric_schema, _stats, _worst, rows_from_chunks
from mmjax.analysis.statistics import FailureSpec, clopper_pearson
from mmjax.jobs.sweep_design import Axis, Statistic, SweepDesign
from mmjax.uncertainty import DRAW_UNITS

LABELS = {"ndo": "SMC + NDO", "none": "SMC alone"}


# --------------------------------------------------------------------------- per-point statistics


def point_statistics(metrics: dict, done: np.ndarray) -> tuple[dict, dict]:
    """Statistics and worst-sample indices per point.

    metrics[name]: (P, N, ...) per-sample metrics; done: (P, N) bool, finished samples.
    Returns (stats[name] (P, 7, ...), worst[name] (P, ...)) over the finished samples.
    """
    stats, worst = {}, {}
    for k, x in metrics.items():
        if k in ("status", "fail_time"):
            continue
        mask = done.reshape(done.shape + (1,) * (x.ndim - 2))
        xs = np.moveaxis(np.where(mask, x, np.nan), 1, 0)  # (N, P, ...)
        stats[k] = np.moveaxis(_stats(xs), 0, 1)
        worst[k] = _worst(xs)
    return stats, worst


def point_failures(metrics: dict, done: np.ndarray, spec: str, confidence: float, channels) -> dict:
    """P(failure) per point: k, n (finished samples), p = k/n and its Clopper–Pearson interval, each (P,)."""
    p_, n_ = done.shape
    flat = {k: v.reshape(p_ * n_, *v.shape[2:]) for k, v in metrics.items()}
    fail = FailureSpec.parse(spec, channels=channels).mask(flat, channels).reshape(p_, n_) & done
    k = fail.sum(1)
    n = done.sum(1)
    lo, hi = np.full(p_, np.nan), np.full(p_, np.nan)
    for i in np.flatnonzero(n):
        lo[i], hi[i] = clopper_pearson(int(k[i]), int(n[i]), confidence)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.where(n > 0, k / np.maximum(n, 1), np.nan)
    return {"k": k.astype(np.int64), "n": n.astype(np.int64), "p": p, "ci_low": lo, "ci_high": hi}


def statistic_values(stats: dict, failure: dict, statistic: Statistic) -> np.ndarray:
    """(P,) values of `statistic` from per-point stats[name] (P, 7, ...) and failure['p'] (P,).

    A per-channel metric without a channel gives the worst channel.
    """
    if statistic.stat == "failure":
        return np.asarray(failure["p"], np.float64)
    s = stats[statistic.metric][:, STATISTICS.index(statistic.stat)]
    if s.ndim == 2:
        if statistic.channel is not None:
            return s[:, statistic.channel]
        with np.errstate(all="ignore"):
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                return np.nanmax(s, axis=1)
    return s


def best_point(values: np.ndarray, eligible: np.ndarray, tiebreak: np.ndarray | None = None) -> int:
    """Index of the smallest finite value among `eligible` points (ties broken by `tiebreak`); −1 if none."""
    ok = eligible & np.isfinite(values)
    if not ok.any():
        return -1
    idx = np.flatnonzero(ok)
    keys = [values[idx]] if tiebreak is None else [np.nan_to_num(tiebreak[idx], nan=np.inf), values[idx]]
    return int(idx[np.lexsort(keys)[0]])


def best_over_gains(
    values: np.ndarray, eligible: np.ndarray, shape, is_scale, tiebreak: np.ndarray | None = None
) -> int:
    """The best point of a grid: the gain setting whose worst value over the uncertainty-scale axes is smallest.

    values, eligible, tiebreak: (P,) over the grid `shape` (C order); is_scale: per axis, whether it
    is an uncertainty scale (a larger scale is not a better choice, so those axes are worst-cased, not
    optimized). Returns the flat index of that gain setting at its worst scale values; −1 when no
    gain setting is eligible at every scale, or when no axis is a gain.
    """
    if all(is_scale):
        return -1
    scale_axes = tuple(i for i, sc in enumerate(is_scale) if sc)
    v = np.where(eligible & np.isfinite(values), values, np.nan).reshape(shape)
    gain_shape = tuple(n for n, sc in zip(shape, is_scale, strict=True) if not sc)
    worst = v.max(axis=scale_axes) if scale_axes else v  # NaN anywhere (not run, unstable) rules a setting out
    tb = None
    if tiebreak is not None:
        t = np.asarray(tiebreak, float).reshape(shape)
        tb = (t.max(axis=scale_axes) if scale_axes else t).ravel()
    combo = best_point(worst.ravel(), np.isfinite(worst.ravel()), tb)
    if combo < 0:
        return -1
    g_multi = list(np.unravel_index(combo, gain_shape))
    at = v[tuple(slice(None) if sc else g_multi.pop(0) for sc in is_scale)]  # over the scale axes, at this setting
    s_multi = list(np.unravel_index(int(np.argmax(at)), at.shape)) if scale_axes else []
    g_multi = list(np.unravel_index(combo, gain_shape))
    full = tuple(s_multi.pop(0) if sc else g_multi.pop(0) for sc in is_scale)
    return int(np.ravel_multi_index(full, shape))


def design_best(design: SweepDesign, values, eligible, tiebreak=None) -> int:
    """`best_over_gains` for a grid; for a sampled design the best of all eligible points (−1: no gain axis)."""
    is_scale = [a.is_scale for a in design.axes]
    if design.grid_shape is not None:
        return best_over_gains(values, eligible, design.grid_shape, is_scale, tiebreak)
    return -1 if all(is_scale) else best_point(values, eligible, tiebreak)


# --------------------------------------------------------------------------- robustness margins


class RobustnessMargin(NamedTuple):
    """The largest uncertainty scale at which P(failure) stays ≤ level (among the scales run).

    estimate: from the point estimates k/n; lo: from the Clopper–Pearson upper
    bounds (P(failure) ≤ level certified at every scale up to it); hi: from the
    lower bounds (P(failure) > level not yet certified below it). NaN when
    even the smallest scale fails the test; `censored` when the estimate is
    the largest scale run (the true margin may be larger).
    """

    level: float
    estimate: float
    lo: float
    hi: float
    censored: bool


def robustness_margin(scale, k, n, level: float, confidence: float = 0.95) -> RobustnessMargin:
    """Robustness margin along one uncertainty axis.

    scale: (m,) scale values; k, n: (m,) failures and samples at each scale;
    level: the failure-probability level; confidence: of the Clopper–Pearson intervals.
    """
    scale, k, n = (np.asarray(x) for x in (scale, k, n))
    order = np.argsort(scale)
    scale, k, n = scale[order].astype(float), k[order], n[order]
    p = k / np.maximum(n, 1)
    ci = np.array(
        [clopper_pearson(int(a), int(b), confidence) if b > 0 else (np.nan, np.nan) for a, b in zip(k, n, strict=True)]
    )

    def largest(passes):
        passes = np.where(np.isnan(passes), False, passes).astype(bool)
        if not passes[0]:
            return np.nan
        first_bad = np.flatnonzero(~passes)
        return scale[-1] if first_bad.size == 0 else scale[first_bad[0] - 1]

    est = largest(p <= level)
    return RobustnessMargin(
        level=float(level),
        estimate=float(est),
        lo=float(largest(ci[:, 1] <= level)),
        hi=float(largest(ci[:, 0] <= level)),
        censored=bool(np.isfinite(est) and est == scale[-1]),
    )


# --------------------------------------------------------------------------- writing


def _attach(ds, scales):
    for i, s in enumerate(scales):
        if s is not None:
            ds.dims[i].attach_scale(s)


def write_sweep_file(path, plan, prov: dict, draw_schema: dict, metric_schema: dict, chunks: dict) -> tuple[Path, bool]:
    """Write ``sweep.h5`` from chunk arrays {c: {"draws/x": rows, "<variant>/<metric>": rows}}."""
    path = Path(path)
    cfg = plan.cfg
    model = get_model(cfg["model"]["name"])
    design = plan.design
    P, N, B = plan.n_points, plan.n_samples, plan.chunk_size
    R = P * N
    variants = cfg["mc"]["observers"]
    data, done = rows_from_chunks(R, B, plan.n_chunks, draw_schema, metric_schema, variants, chunks)
    complete = bool(done.all())
    rows_done = np.repeat(done, B)[:R].reshape(P, N)
    data = {k: v.reshape(P, N, *v.shape[1:]) for k, v in data.items()}
    shape = design.shape
    grid = lambda a: a.reshape(*shape, *a.shape[1:])  # noqa: E731  (P, ...) -> (D..., ...)
    spec, conf = cfg["mc"]["failure"], cfg["mc"]["confidence"]
    sweep = cfg["sweep"]
    primary = Statistic.parse(sweep["statistic"], model.channels)
    tiebreak = Statistic.parse("p95(rms_total_late)", model.channels)

    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(tmp, "w") as f:
        config_json = to_json(cfg)
        point_dims = [a.key for a in design.axes] if design.grid_shape is not None else ["point"]
        f.attrs.update({
            "kind": "mmjax.sweep", "config": config_json, "config_hash": config_hash(config_json),
            "design": design.kind, "axes": json.dumps([a.to_dict() for a in design.axes]),
            "point_dims": point_dims, "n_points": P, "n_samples": N, "chunk_size": B,
            "common_random_numbers": bool(sweep["common_random_numbers"]), "channels": list(model.channels),
            "failure_spec": spec, "confidence": conf, "complete": complete, "n_chunks_done": int(done.sum()),
        })  # fmt: skip
        f.attrs.update(prov)
        f.attrs["end_time"] = now()

        def scale(name, values, description=""):
            ds = f.create_dataset(name, data=values)
            ds.make_scale(name)
            if description:
                ds.attrs["description"] = description
            return ds

        if design.grid_shape is not None:
            dims = [scale(a.key, np.asarray(a.values), a.label) for a in design.axes]
        else:
            point = scale("point", np.arange(P), "design point")
            dims = [point]
            for j, a in enumerate(design.axes):
                ds = f.create_dataset(a.key, data=design.values[:, j])
                ds.attrs["description"] = a.label
                ds.dims[0].attach_scale(point)
        for a in design.axes:
            f[a.key].attrs.update({"axis": a.name, "scale": a.scale, "label": a.label,
                                   "display_factor": a.display_factor})  # fmt: skip
        sample = scale("sample", np.arange(N))
        channel = scale("channel", np.array(model.channels, dtype="S"))
        statistic = scale("statistic", np.array(STATISTICS, dtype="S"))
        nd = len(dims)
        f.create_dataset("chunks_done", data=done)

        def put(name, arr, extra=(), **attrs):
            """Dataset (D..., *extra dims...) with the point dims and the given trailing dims attached."""
            arr = np.asarray(arr)
            kw = dict(compression="gzip", shuffle=True) if arr.size > 64 else {}
            ds = f.create_dataset(name, data=arr, **kw)
            trailing = list(extra) + [None] * (arr.ndim - nd - len(extra))
            if arr.ndim > nd + len(extra) and arr.shape[-1] == model.n and trailing[-1] is None:
                trailing[-1] = channel
            _attach(ds, dims + trailing)
            ds.attrs.update(attrs)
            return ds

        put("points_done", grid(rows_done.all(1)), description="every sample of the point is in the file")
        put("stable", grid(plan.stable), description="h (c1 + k) > 1/4 on every channel (Lyapunov condition)")
        put("stability_margin", grid(plan.margin), description="min over channels of h (c1 + k) - 1/4")
        for g, arr in plan.gains.items():
            put(f"gains/{g}", grid(arr), description=f"gain {g} of each point")
        for s, arr in plan.scales.items():
            put(f"scales/{s}", grid(arr), description=f"uncertainty scale {s} of each point")
        for key, arr in data.items():
            name = key.rsplit("/", 1)[1]
            if key.startswith("draws/"):
                unit = DRAW_UNITS.get(name, "")
                unit, desc = ("SI", f"true value of parameter {name[6:]}") if name.startswith("param_") else (
                    unit, name.replace("_", " "))  # fmt: skip
            else:
                unit, desc = METRIC_INFO[name]
            put(key, grid(arr), [sample], units=unit_for(unit, model), description=desc)
        for v in variants:
            g = f[v]
            g.attrs["label"] = LABELS.get(v, v)
            metrics = {k: data[f"{v}/metrics/{k}"] for k in metric_schema}
            stats, worst = point_statistics(metrics, rows_done)
            for k, st in stats.items():
                unit = unit_for(METRIC_INFO[k][0], model)
                put(f"{v}/stats/{k}", grid(st), [statistic], units=unit, statistics=list(STATISTICS))
                put(f"{v}/worst/{k}", grid(worst[k]), description=f"sample index of the largest {k}")
            fail = point_failures(metrics, rows_done, spec, conf, model.channels)
            for k, arr in fail.items():
                put(f"{v}/failure/{k}", grid(arr), description=f"{k} of P({spec}) per point")
            vals = statistic_values(stats, fail, primary)
            eligible = rows_done.all(1) & plan.stable
            if not eligible.any():
                eligible = rows_done.all(1)
            tb = statistic_values(stats, fail, tiebreak) if primary.stat == "failure" else None
            ib = design_best(design, vals, eligible, tb)
            g.attrs.update({"best_statistic": primary.text, "best_point": ib,
                            "best_value": float(vals[ib]) if ib >= 0 else np.nan})  # fmt: skip
            for j, a in enumerate(design.axes):
                g.attrs[f"best_{a.key}"] = float(design.values[ib, j]) if ib >= 0 else np.nan
    os.replace(tmp, path)
    return path, complete


def assemble_sweep_file(path, plan, journal, prov, schema: tuple | None = None) -> tuple[Path, bool]:
    """Assemble ``sweep.h5`` from every chunk in the journal.

    schema: (metric schema, draw schema) of one row, as the compiled chunk function gives
    them (default: worked out from the config, which traces the rollout once more).
    """
    chunks = {c: journal.read(c) for c in sorted(journal.done()) if c < plan.n_chunks}
    metric_schema, draw_schema = schema or (_metric_schema(plan.mc), _draw_schema(plan.mc))
    return write_sweep_file(path, plan, prov, draw_schema, metric_schema, chunks)


# --------------------------------------------------------------------------- reading


@dataclasses.dataclass
class SweepData:
    """A sweep file read back, every per-point array flat over the points (C order of the grid).

    metrics[variant][name] (P, N, ...); stats[variant][name] (P, 7, ...);
    failure[variant][k|n|p|ci_low|ci_high] (P,); gains[name] (P, n); scales[name] (P,);
    stable, margin, points_done (P,); design: the `SweepDesign` (axes and values (P, d)).
    """

    cfg: dict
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

    @property
    def variants(self) -> list[str]:
        return list(self.cfg["mc"]["observers"])

    @property
    def channels(self) -> list[str]:
        return [str(c) for c in self.attrs["channels"]]

    @property
    def complete(self) -> bool:
        return bool(self.attrs["complete"])

    def values(self, statistic: str | Statistic, variant: str) -> np.ndarray:
        """(P,) values of a statistic (see `mmjax.sweep_design.Statistic`) for one variant."""
        st = statistic if isinstance(statistic, Statistic) else Statistic.parse(statistic, self.channels)
        return statistic_values(self.stats[variant], self.failure[variant], st)


def read_sweep(path, per_sample: bool = True) -> SweepData:
    """Read a sweep file; ``per_sample=False`` skips the per-sample metrics (large)."""
    with h5py.File(path, "r") as f:
        if f.attrs.get("kind") != "mmjax.sweep":
            raise ValueError(f"{path}: not an mmjax sweep results file")
        cfg = from_json(f.attrs["config"])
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
        variants = cfg["mc"]["observers"]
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
        )
