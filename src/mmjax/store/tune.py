"""Tuning results: ``tune.h5``, the tuned gains as TOML, the loss-curve figure and the default-vs-tuned report.

Layout of ``tune.h5`` (plain h5py, written to a temporary name and renamed):

    attrs: kind="mmjax.tune", config (JSON), config_hash, provenance, channels, tuned (gain names),
           mode, train_switching, eval_switching, train/validation sizes, timings (s)
    /step (S,)                               dimension scale of the optimizer steps (0 = start)
    /history/<x> (S,)                        loss, objective, peak_penalty, grad_norm, accepted, step_scale
    /history/gains/<g> (S, n)                every gain after every step
    /history/val_step, val_loss, val_objective (C,)   validation loss curve
    /gains/default/<g>, /gains/tuned/<g> (n,)
    /train_samples (B,), /val_samples (N,)   sample indices (draws: mmjax.mc.draw_samples)
    /validation/<run>/metrics/<m> (N[, n])   run = default | tuned, configured law and horizon
    /validation/<run>/stats/<m> (7[, n])     mean, std, p50, p90, p95, p99, max
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import h5py
import numpy as np

from mmjax.config.validation import from_json, to_json
from mmjax.core.gains import GAIN_NAMES
from mmjax.store.simulation import unit_for
from mmjax.engine.journal import config_hash
from mmjax.core.metrics import METRIC_INFO
from mmjax.core.models import get_model
from mmjax.provenance import now
from mmjax.store.montecarlo import STATISTICS, _stats

HISTORY_KEYS = ("loss", "objective", "peak_penalty", "grad_norm", "accepted", "step_scale")
GAIN_UNITS = {"c1": "1/s", "k": "1/s", "h": "1/s", "eta": "qdd", "phi": "qd", "L0": "M/s"}
RUNS = ("default", "tuned")
# the base position errors exist for models with a pose only (report_tune keeps the metrics present)
REPORT_METRICS = ("rms_total_late", "rms_z1_late", "peak_tau", "rms_tau", "chattering", "settling_time",
                  "rms_obs_error_late", "rms_base_error_late", "max_base_error_late")  # fmt: skip


def write_tune_file(path, cfg, prov, problem, gains0, outcome, train_idx, val_idx, validation, seconds) -> Path:
    """Write ``tune.h5`` atomically; returns its path."""
    path = Path(path)
    model = get_model(cfg["model"]["name"])
    h = outcome.history
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(tmp, "w") as f:
        cj = to_json(cfg)
        f.attrs.update(prov)
        f.attrs.update({
            "kind": "mmjax.tune", "config": cj, "config_hash": config_hash(cj), "channels": list(model.channels),
            "tuned": list(problem.param.names), "per_channel": problem.param.per_channel, "mode": problem.mode,
            "train_switching": problem.system.switching, "eval_switching": cfg["controller"]["switching"],
            "stability": "kept by reparameterization: h (c1 + k) > 1/4 for every parameter value",
            "n_train": len(train_idx), "n_val": len(val_idx), "end_time": now(),
        })  # fmt: skip
        for k, v in seconds.items():
            f.attrs[f"seconds_{k}"] = float(v)
        step = f.create_dataset("step", data=np.arange(len(h.loss)))
        step.make_scale("step")
        channel = f.create_dataset("channel", data=np.array(model.channels, dtype="S"))
        channel.make_scale("channel")
        for k in HISTORY_KEYS:
            ds = f.create_dataset(f"history/{k}", data=getattr(h, k) if k != "step_scale" else h.step_scale)
            ds.dims[0].attach_scale(step)
        for g in GAIN_NAMES:
            ds = f.create_dataset(f"history/gains/{g}", data=h.gains[g])
            ds.dims[0].attach_scale(step)
            ds.dims[1].attach_scale(channel)
            ds.attrs["units"] = GAIN_UNITS[g]
            f.create_dataset(f"gains/default/{g}", data=np.asarray(getattr(gains0, g)))
            f.create_dataset(f"gains/tuned/{g}", data=np.asarray(getattr(outcome.gains, g)))
        for k in ("val_step", "val_loss", "val_objective"):
            f.create_dataset(f"history/{k}", data=getattr(h, k))
        f["history/loss"].attrs["description"] = "training loss (objective / objective at the start + peak penalty)"
        f["history/val_loss"].attrs["description"] = "the same loss on the validation-curve samples"
        f.create_dataset("train_samples", data=np.asarray(train_idx))
        f.create_dataset("val_samples", data=np.asarray(val_idx))
        for run, metrics in validation.items():
            for name, x in metrics.items():
                ds = f.create_dataset(f"validation/{run}/metrics/{name}", data=x, compression="gzip", shuffle=True)
                unit, desc = METRIC_INFO[name]
                ds.attrs.update({"units": unit_for(unit, model), "description": desc})
                if name not in ("status", "fail_time"):
                    s = f.create_dataset(f"validation/{run}/stats/{name}", data=_stats(x))
                    s.attrs["statistics"] = list(STATISTICS)
    os.replace(tmp, path)
    return path


@dataclasses.dataclass
class TuneData:
    """A ``tune.h5`` read back."""

    cfg: dict
    attrs: dict
    history: dict
    gains: dict  # run -> name -> (n,)
    validation: dict  # run -> metric -> (N, ...)
    stats: dict  # run -> metric -> (7, ...)


def read_tune(path) -> TuneData:
    with h5py.File(path, "r") as f:
        if f.attrs.get("kind") != "mmjax.tune":
            raise ValueError(f"{path}: not an mmjax tuning results file")
        hist = {k: f[f"history/{k}"][()] for k in f["history"] if k != "gains"}
        hist["gains"] = {g: f[f"history/gains/{g}"][()] for g in f["history/gains"]}
        gains = {r: {g: f[f"gains/{r}/{g}"][()] for g in f[f"gains/{r}"]} for r in f["gains"]}
        val = {r: {m: f[f"validation/{r}/metrics/{m}"][()] for m in f[f"validation/{r}/metrics"]}
               for r in f["validation"]}  # fmt: skip
        stats = {r: {m: f[f"validation/{r}/stats/{m}"][()] for m in f[f"validation/{r}/stats"]}
                 for r in f["validation"]}  # fmt: skip
        return TuneData(from_json(f.attrs["config"]), dict(f.attrs), hist, gains, val, stats)


# --------------------------------------------------------------------------- TOML


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} as TOML")


def to_toml(cfg: dict, header: str = "") -> str:
    """A config dict (tables of numbers, strings, booleans, lists and sub-tables) as TOML text.

    None values are left out (TOML has no null). tomllib reads TOML but does not write it; the
    subset needed here is small enough not to add a dependency for it.
    """
    lines = [f"# {x}" for x in header.splitlines()] if header else []

    def table(name, d):
        scalars = {k: v for k, v in d.items() if not isinstance(v, dict) and v is not None}
        subs = {k: v for k, v in d.items() if isinstance(v, dict)}
        if name and (scalars or not subs):
            lines.extend(["", f"[{name}]"])
        for k, v in scalars.items():
            lines.append(f"{k} = {_toml_value(v)}")
        for k, v in subs.items():
            table(f"{name}.{k}" if name else k, v)

    table("", cfg)
    return "\n".join(lines).lstrip("\n") + "\n"


def _gain_lists(gains) -> dict:
    return {g: [float(x) for x in np.asarray(getattr(gains, g) if not isinstance(gains, dict) else gains[g])]
            for g in GAIN_NAMES}  # fmt: skip


def write_tuned_toml(out_dir, cfg: dict, gains, results_path) -> tuple[Path, Path]:
    """``tuned_gains.toml`` ([controller] + [observer] with L0) and ``tuned_config.toml`` (the whole
    config, [tune] left out, with the tuned gains; run.name gets ``_tuned``). Returns both paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    g = _gain_lists(gains)
    controller = {"switching": cfg["controller"]["switching"], **{k: g[k] for k in ("c1", "k", "h", "eta", "phi")}}
    observer = {"kind": cfg["observer"]["kind"], "L0": g["L0"]}
    header = (f"Gains tuned by `mmjax tune` (results: {results_path}).\n"
              f"Use: mmjax simulate --config {out / 'tuned_gains.toml'}, or merge these two sections into a "
              "Monte Carlo config\n"
              "(tuned_config.toml beside this file is that config, ready for mmjax mc).")  # fmt: skip
    gains_path = out / "tuned_gains.toml"
    gains_path.write_text(to_toml({"controller": controller, "observer": observer}, header), encoding="utf-8")
    full = {k: v for k, v in cfg.items() if k != "tune"}
    full["run"] = {**full["run"], "name": f"{cfg['run']['name']}_tuned"}
    full["controller"] = {**full["controller"], **controller}
    full["observer"] = {**full["observer"], **observer}
    config_path = out / "tuned_config.toml"
    config_path.write_text(
        to_toml(full, f"The config of {results_path} with the tuned gains (resolved; [tune] left out)."),
        encoding="utf-8",
    )
    return gains_path, config_path


# --------------------------------------------------------------------------- figures and tables


def loss_curve_figure(data: TuneData, out_path) -> Path:
    """Training and validation loss per optimizer step (log y), and every tuned gain relative to its start."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h = data.history
    tuned = list(data.attrs["tuned"])
    channels = list(data.attrs["channels"])
    fig, (ax, axg) = plt.subplots(1, 2, figsize=(11, 4))
    steps = np.arange(len(h["loss"]))
    ax.semilogy(steps, h["loss"], color="C0", lw=1.2, label="training loss")
    ax.semilogy(h["val_step"], h["val_loss"], "o-", color="C3", ms=3, lw=1, label="validation loss")
    rej = np.flatnonzero(~h["accepted"].astype(bool))
    if rej.size:
        ax.plot(rej, h["loss"][rej], "x", color="k", ms=4, label=f"rejected steps ({rej.size})")
    if np.any(h["peak_penalty"] > 0):
        ax.semilogy(steps, np.where(h["peak_penalty"] > 0, h["peak_penalty"], np.nan), color="C2", lw=0.8,
                    alpha=0.7, label="peak-torque penalty (in the loss; gaps: 0)")  # fmt: skip
    ax.set_xlabel("optimizer step")
    ax.set_ylabel("loss (1 = default gains)")
    ax.set_title(f"loss: {data.cfg['tune']['reduce']} over the batch, mode {data.attrs['mode']}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    styles = ["-", "--", ":", "-."]
    for i, g in enumerate(tuned):
        x = h["gains"][g]
        for j in range(x.shape[1]):
            axg.semilogy(steps, x[:, j] / x[0, j], styles[j % 4], color=f"C{i}", lw=1.2,
                         label=f"{g}[{channels[j]}]")  # fmt: skip
    axg.set_xlabel("optimizer step")
    axg.set_ylabel("gain / default gain")
    axg.set_title("tuned gains")
    axg.grid(True, which="both", alpha=0.3)
    axg.legend(fontsize=7, ncol=max(1, len(tuned) // 2))
    fig.tight_layout()
    out_path = Path(out_path)
    fig.savefig(out_path, dpi=130)
    plt.close(fig)
    return out_path


def report_tune(path, out_dir=None, metric_names=REPORT_METRICS) -> list[str]:
    """Loss curve, histograms (default and tuned overlaid) and percentile tables of a ``tune.h5``."""
    from mmjax.reports.histograms import robustness_histograms, write_percentile_tables
    from mmjax.analysis.statistics import metric_units

    data = read_tune(path)
    model = get_model(data.cfg["model"]["name"])
    out = Path(out_dir) if out_dir is not None else Path(path).parent
    out.mkdir(parents=True, exist_ok=True)
    figs = [loss_curve_figure(data, out / "loss_curve.png")]
    runs = {r: data.validation[r] for r in RUNS}
    units = metric_units(model.units, model.torque_units)
    names = [m for m in metric_names if m in runs["default"]]
    figs += robustness_histograms(runs, out, names, channels=model.channels, units=units)
    md, csv = write_percentile_tables(runs, out, names, channels=model.channels, units=units)
    return [str(p) for p in figs] + [str(md), str(csv)]


def comparison(data: TuneData) -> dict:
    """Validation p50 / p95 of rms_total_late and of peak_tau (per channel), default and tuned, and the changes."""
    i50, i95 = STATISTICS.index("p50"), STATISTICS.index("p95")
    out = {}
    for m in ("rms_total_late", "peak_tau"):
        d, t = data.stats["default"][m], data.stats["tuned"][m]
        out[m] = {"default_p50": d[i50], "default_p95": d[i95], "tuned_p50": t[i50], "tuned_p95": t[i95],
                  "change_p95": t[i95] / d[i95] - 1.0}  # fmt: skip
    return out


def summary_text(path) -> str:
    """Default vs tuned on the validation set, printable (markdown table)."""
    data = read_tune(path)
    channels = list(data.attrs["channels"])
    c = comparison(data)
    lines = [f"{path}: tuned {', '.join(data.attrs['tuned'])} ({data.attrs['mode']} mode, "
             f"{len(data.history['loss'])} steps, training law {data.attrs['train_switching']}); validation on "
             f"{data.attrs['n_val']} held-out samples with the {data.attrs['eval_switching']} law", "",
             "| metric | default p50 | default p95 | tuned p50 | tuned p95 | p95 change |",
             "|---|---:|---:|---:|---:|---:|"]  # fmt: skip

    def row(name, k=None):
        e = c[name]
        sel = (lambda x: x) if k is None else (lambda x: x[k])
        lines.append(f"| {name if k is None else f'{name}[{channels[k]}]'} | {sel(e['default_p50']):.4g} | "
                     f"{sel(e['default_p95']):.4g} | {sel(e['tuned_p50']):.4g} | {sel(e['tuned_p95']):.4g} | "
                     f"{100 * sel(e['change_p95']):+.1f} % |")  # fmt: skip

    row("rms_total_late")
    for k in range(len(channels)):
        row("peak_tau", k)
    lines.append("")
    lines.append("| gain | " + " | ".join(f"default[{ch}]" for ch in channels) + " | "
                 + " | ".join(f"tuned[{ch}]" for ch in channels) + " |")  # fmt: skip
    lines.append("|---|" + "---:|" * (2 * len(channels)))
    for g in GAIN_NAMES:
        d, t = data.gains["default"][g], data.gains["tuned"][g]
        lines.append(f"| {g} | " + " | ".join(f"{x:.4g}" for x in d) + " | " + " | ".join(f"{x:.4g}" for x in t)
                     + " |")  # fmt: skip
    s = {k[8:]: data.attrs[k] for k in data.attrs if k.startswith("seconds_")}
    lines.append("")
    lines.append(f"time: compile {s.get('compile', 0):.1f} s, training {s.get('train', 0):.1f} s "
                 f"({s.get('per_step', 0):.3f} s per step), validation {s.get('validation', 0):.1f} s")  # fmt: skip
    return "\n".join(lines)
