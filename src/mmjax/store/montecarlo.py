"""Monte Carlo results files: assemble from chunks, read back, merge shards, report.

Layout of ``mc.h5`` (plain h5py; dimension scales so xarray can name axes):

    attrs: kind="mmjax.mc", config (JSON), config_hash, provenance, n_samples,
           chunk_size, channels, complete, n_chunks_done
    /sample (N,), /channel (n,)               dimension scales
    /chunks_done (n_chunks,) bool             which chunks are in the file
    /draws/<name> (N, ...)                    per-sample drawn parameters and disturbances
    /<variant>/metrics/<name> (N[, n])        per-sample metrics (variant: ndo | none)
    /<variant>/stats/<name> (7[, n])          mean, std, p50, p90, p95, p99, max
    /<variant>/worst/<name> ([n])             index of the worst sample
    /<variant> attrs: failure_spec, failure_k, failure_n, failure_p, failure_ci_low/high

Rows of chunks not (yet) run are NaN (status −1). The file is written to a
temporary name and renamed, so it is always either the previous complete
version or the new one, never a torn file.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import h5py
import jax
import jax.numpy as jnp
import numpy as np

from mmjax.config.validation import from_json, to_json
from mmjax.store.simulation import unit_for
from mmjax.engine.journal import config_hash
from mmjax.core.metrics import METRIC_INFO
from mmjax.core.models import get_model
from mmjax.provenance import now
from mmjax.uncertainty import DRAW_UNITS

STATISTICS = ("mean", "std", "p50", "p90", "p95", "p99", "max")


def _draw_schema(plan):
    from mmjax.jobs.montecarlo import draw_samples

    idx = jax.ShapeDtypeStruct((1,), jnp.int32)
    _, draws = jax.eval_shape(lambda i: draw_samples(plan, i), idx)
    return {k: (v.shape[1:], np.dtype(v.dtype)) for k, v in draws.items()}


def _metric_schema(plan):
    from mmjax.engine.build import build_system
    from mmjax.core.rollout import rollout

    system = build_system(plan.cfg)
    m = jax.eval_shape(lambda s, g: rollout(system, s, g).metrics, plan.base, plan.gains)
    return {k: (v.shape, np.dtype(v.dtype)) for k, v in m.items()}


def _fill(dtype):
    return -1 if np.issubdtype(dtype, np.integer) else np.nan


def _stats(x: np.ndarray) -> np.ndarray:
    """(7, ...) statistics over the finite values of axis 0."""
    x = np.asarray(x, np.float64)
    finite = np.where(np.isfinite(x), x, np.nan)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.stack([
                np.nanmean(finite, 0), np.nanstd(finite, 0, ddof=1),
                *np.nanpercentile(finite, [50, 90, 95, 99], axis=0), np.nanmax(finite, 0),
            ])  # fmt: skip


def _worst(x: np.ndarray):
    x = np.where(np.isfinite(x), x, -np.inf)
    return np.argmax(x, axis=0).astype(np.int64)


def rows_from_chunks(n_rows, chunk_size, n_chunks, draw_schema, metric_schema, variants, chunks):
    """Per-row arrays {"draws/x", "<variant>/metrics/m": (n_rows, ...)} filled from the finished chunks.

    Rows of chunks not present are NaN (−1 for integers). Returns (data, done (n_chunks,) bool).
    """
    data = {}
    for k, (shape, dt) in draw_schema.items():
        data[f"draws/{k}"] = np.full((n_rows, *shape), _fill(dt), dt)
    for v in variants:
        for k, (shape, dt) in metric_schema.items():
            data[f"{v}/metrics/{k}"] = np.full((n_rows, *shape), _fill(dt), dt)
    done = np.zeros(n_chunks, bool)
    for c, arrays in chunks.items():
        lo = c * chunk_size
        for key, rows in arrays.items():
            group, name = key.split("/", 1)
            target = f"draws/{name}" if group == "draws" else f"{group}/metrics/{name}"
            data[target][lo : lo + len(rows)] = rows
        done[c] = True
    return data, done


def write_mc_file(
    path,
    cfg: dict,
    prov: dict,
    n_samples: int,
    chunk_size: int,
    draw_schema: dict,
    metric_schema: dict,
    chunks: dict[int, dict],
) -> tuple[Path, bool]:
    """Write ``mc.h5`` from chunk arrays {c: {"draws/x": rows, "<variant>/<metric>": rows}}."""
    from mmjax.analysis.statistics import failure_probability

    path = Path(path)
    model = get_model(cfg["model"]["name"])
    n_chunks = -(-n_samples // chunk_size)
    variants = cfg["mc"]["observers"]
    data, done = rows_from_chunks(n_samples, chunk_size, n_chunks, draw_schema, metric_schema, variants, chunks)
    complete = bool(done.all())
    rows_done = np.repeat(done, chunk_size)[:n_samples]

    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(tmp, "w") as f:
        config_json = to_json(cfg)
        f.attrs.update({"kind": "mmjax.mc", "config": config_json, "config_hash": config_hash(config_json),
                        "n_samples": n_samples, "chunk_size": chunk_size, "complete": complete,
                        "n_chunks_done": int(done.sum()), "channels": list(model.channels)})  # fmt: skip
        f.attrs.update(prov)
        f.attrs["end_time"] = now()
        sample = f.create_dataset("sample", data=np.arange(n_samples))
        sample.make_scale("sample")
        channel = f.create_dataset("channel", data=np.array(model.channels, dtype="S"))
        channel.make_scale("channel")
        f.create_dataset("chunks_done", data=done)
        for key, arr in data.items():
            ds = f.create_dataset(key, data=arr, chunks=(min(chunk_size, n_samples), *arr.shape[1:]),
                                  compression="gzip", shuffle=True)  # fmt: skip
            ds.dims[0].attach_scale(sample)
            if arr.ndim == 2 and arr.shape[1] == model.n:
                ds.dims[1].attach_scale(channel)
            name = key.rsplit("/", 1)[1]
            if key.startswith("draws/"):
                unit = DRAW_UNITS.get(name, "")
                if name.startswith("param_"):
                    unit, desc = "SI", f"true value of parameter {name[6:]}"
                else:
                    desc = name.replace("_", " ")
                ds.attrs["units"] = unit_for(unit, model) if unit in ("q", "qd", "tau") else unit
            else:
                unit, desc = METRIC_INFO[name]
                ds.attrs["units"] = unit_for(unit, model)
            ds.attrs["description"] = desc
        for v in variants:
            g = f[v]
            metrics = {k: data[f"{v}/metrics/{k}"][rows_done] for k in metric_schema}
            if rows_done.any():
                for k in metric_schema:
                    if k in ("status", "fail_time"):
                        continue
                    s = g.create_dataset(f"stats/{k}", data=_stats(metrics[k]))
                    s.attrs["statistics"] = list(STATISTICS)
                    g.create_dataset(f"worst/{k}", data=_worst(metrics[k]))
                est = failure_probability(metrics, cfg["mc"]["failure"], cfg["mc"]["confidence"],
                                          channels=model.channels)  # fmt: skip
                g.attrs.update({"failure_spec": cfg["mc"]["failure"], "failure_k": est.k, "failure_n": est.n,
                                "failure_p": est.p_hat, "failure_ci_low": est.lo, "failure_ci_high": est.hi,
                                "confidence": cfg["mc"]["confidence"]})  # fmt: skip
    os.replace(tmp, path)
    return path, complete


def assemble_mc_file(path, plan, journal, prov) -> tuple[Path, bool]:
    """Assemble ``mc.h5`` from every chunk in the journal."""
    chunks = {c: journal.read(c) for c in sorted(journal.done()) if c < plan.n_chunks}
    return write_mc_file(path, plan.cfg, prov, plan.n_samples, plan.chunk_size,
                         _draw_schema(plan), _metric_schema(plan), chunks)  # fmt: skip


@dataclasses.dataclass
class McData:
    """A Monte Carlo file read back: metrics[variant][name] (N, ...), draws[name] (N, ...)."""

    cfg: dict
    metrics: dict
    draws: dict
    chunks_done: np.ndarray
    chunk_size: int
    attrs: dict

    @property
    def complete(self) -> bool:
        return bool(self.chunks_done.all())


def read_mc(path) -> McData:
    with h5py.File(path, "r") as f:
        if f.attrs.get("kind") != "mmjax.mc":
            raise ValueError(f"{path}: not an mmjax Monte Carlo results file")
        cfg = from_json(f.attrs["config"])
        metrics = {v: {k: f[f"{v}/metrics/{k}"][()] for k in f[f"{v}/metrics"]} for v in cfg["mc"]["observers"]}
        draws = {k: f[f"draws/{k}"][()] for k in f["draws"]} if "draws" in f else {}
        return McData(cfg, metrics, draws, f["chunks_done"][()], int(f.attrs["chunk_size"]), dict(f.attrs))


def merge_mc(paths, out_path) -> tuple[Path, bool]:
    """Join the files of several shards (same config) into the file one process would write."""
    parts = [read_mc(p) for p in paths]
    first = parts[0]
    for p, part in zip(paths, parts, strict=True):
        if to_json(part.cfg) != to_json(first.cfg) or part.chunk_size != first.chunk_size:
            raise ValueError(f"{p}: results of a different config or chunk size; cannot merge")
    cfg = first.cfg
    n = int(first.attrs["n_samples"])
    cs = first.chunk_size
    chunks = {}
    for part in parts:
        for c in np.flatnonzero(part.chunks_done):
            rows = slice(c * cs, min((c + 1) * cs, n))
            arrays = {f"draws/{k}": v[rows] for k, v in part.draws.items()}
            for var, ms in part.metrics.items():
                arrays.update({f"{var}/{k}": v[rows] for k, v in ms.items()})
            chunks[int(c)] = arrays
    draw_schema = {k: (v.shape[1:], v.dtype) for k, v in first.draws.items()}
    var0 = cfg["mc"]["observers"][0]
    metric_schema = {k: (v.shape[1:], v.dtype) for k, v in first.metrics[var0].items()}
    prov = {
        k: first.attrs[k]
        for k in first.attrs
        if k.endswith("_version") or k in ("git_commit", "devices", "xla_flags", "seed", "platform", "start_time")
    }
    prov["merged_from"] = ", ".join(str(p) for p in paths)
    return write_mc_file(out_path, cfg, prov, n, cs, draw_schema, metric_schema, chunks)


LABELS = {"ndo": "SMC + NDO", "none": "SMC alone"}
REPORT_METRICS = (
    "rms_total_late",
    "rms_z1_late",
    "max_z1_late",
    "settling_time",
    "peak_tau",
    "chattering",
    "rms_obs_error_late",
    "rms_base_error_late",
    "max_base_error_late",
)  # fmt: skip  (base: models with a pose)


def report_mc(path, out_dir=None, metric_names=REPORT_METRICS) -> list[str]:
    """Histograms (SMC + NDO and SMC alone overlaid) and percentile tables of a results file."""
    from mmjax.reports.histograms import robustness_histograms, write_percentile_tables
    from mmjax.analysis.statistics import FailureSpec, metric_units

    data = read_mc(path)
    model = get_model(data.cfg["model"]["name"])
    out = Path(out_dir) if out_dir is not None else Path(path).parent
    rows = np.repeat(data.chunks_done, data.chunk_size)[: len(data.chunks_done) * data.chunk_size]
    runs = {}
    for v, ms in data.metrics.items():
        n = len(ms["status"])
        runs[LABELS.get(v, v)] = {k: x[rows[:n]] for k, x in ms.items()}
    spec = FailureSpec.parse(data.cfg["mc"]["failure"], channels=model.channels)
    label = spec.metric if spec.channel is None else f"{spec.metric}[{spec.channel}]"
    units = metric_units(model.units, model.torque_units)
    names = [m for m in metric_names if m in next(iter(runs.values()))]
    figs = robustness_histograms(runs, out, names, channels=model.channels,
                                 thresholds={label: spec.threshold}, units=units)  # fmt: skip
    md, csv = write_percentile_tables(runs, out, names, channels=model.channels, units=units)
    return [str(p) for p in figs] + [str(md), str(csv)]


def summary_text(path) -> str:
    """Failure probabilities and key percentiles, printable."""
    lines = []
    with h5py.File(path, "r") as f:
        cfg = json.loads(f.attrs["config"])
        lines.append(f"{path}: {int(f.attrs['n_chunks_done'])}/{len(f['chunks_done'])} chunks, "
                     f"{f.attrs['n_samples']} samples{'' if f.attrs['complete'] else ' (INCOMPLETE)'}")  # fmt: skip
        for v in cfg["mc"]["observers"]:
            g = f[v]
            if "failure_k" not in g.attrs:
                continue
            st = g["stats/rms_total_late"][()]
            status = g["metrics/status"][()]
            lines.append(
                f"{LABELS.get(v, v):>10}: P({g.attrs['failure_spec']}) = {g.attrs['failure_p']:.4f} "
                f"[{g.attrs['failure_ci_low']:.4f}, {g.attrs['failure_ci_high']:.4f}] "
                f"({g.attrs['failure_k']}/{g.attrs['failure_n']}); rms_total_late p50 {st[2]:.3e} "
                f"p95 {st[4]:.3e} max {st[6]:.3e} (worst sample {int(g['worst/rms_total_late'][()])}); "
                f"diverged {int(np.sum(status == 1))}, non-finite {int(np.sum(status == 2))}, "
                f"saturated {int(np.sum(status == 3))}"
            )
    return "\n".join(lines)
