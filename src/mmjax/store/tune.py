"""Tuning results: ``tune.h5``, the tuned gains as TOML, the loss-curve figure and the default-vs-tuned report.

Layout of ``tune.h5`` (h5py, written to a temporary name and renamed; every axis a named dimension,
see `mmjax.store.files.put`, so xarray opens it):

    attrs: kind="mmjax.tune", schema_version, config (JSON), config_hash, provenance, channels, tuned (gain names),
           mode, train_law, eval_law (e.g. "smc(tanh)"; files before 0.2: train_switching, eval_switching),
           stability, train/validation sizes, timings (s)
    /step (S,), /channel (n,), /statistic (7,)   dimension scales (coordinates)
    /history/<x> (S,)                        loss, objective, peak_penalty, grad_norm, accepted, step_scale
    /history/gains/<g> (S[, n])              every parameter of the controller and observer after every step
    /history/val_step (C,)                   dimension scale: steps of the validation curve
    /history/val_loss, val_objective (C,)    validation loss curve
    /gains/default/<g>, /gains/tuned/<g> ([n])  (attrs: section, the config section it belongs to)
    /train_samples (B,), /val_samples (N,)   sample indices, dimension scales
                                             (draws: mmjax.engine.sampling.draw_samples)
    /validation/<run>/metrics/<m> (N[, n])   run = default | tuned, configured law and horizon
    /validation/<run>/stats/<m> (7[, n])     mean, std, p50, p90, p95, p99, max
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from mmjax.analysis.statistics import batch_statistics
from mmjax.config import Config, to_toml
from mmjax.domain.catalog import (
    METRIC_INFO,
    NOT_SUMMARIZED,
    STATISTICS,
    ChannelInfo,
    metric_dims,
)
from mmjax.domain.params import Param
from mmjax.runtime import now
from mmjax.store.files import (
    atomic_h5,
    dimension_scale,
    open_results,
    put,
    read_channels,
    read_config,
    write_bytes,
    write_header,
)

KIND = "mmjax.tune"
HISTORY_KEYS = ("loss", "objective", "peak_penalty", "grad_norm", "accepted", "step_scale")
HISTORY_INFO = {
    "loss": "training loss (objective / objective at the start + peak penalty)",
    "objective": "training objective (before normalization by its start value)",
    "peak_penalty": "penalty on peak control input",
    "grad_norm": "norm of the loss gradient",
    "accepted": "the step was accepted (not divergent)",
    "step_scale": "step-size factor (halved after a rejected step)",
    "val_loss": "the same loss on the validation-curve samples",
    "val_objective": "the objective on the validation-curve samples",
}
RUNS = ("default", "tuned")


def write_tune_file(
    path,
    cfg,
    prov,
    channels: ChannelInfo,
    attrs: dict,
    history,
    gains0,
    gains,
    train_idx,
    val_idx,
    validation,
    seconds,
    params: tuple[Param, ...],
) -> Path:
    """Write ``tune.h5`` atomically; returns its path.

    attrs: what was tuned and how (tuned, per_channel, mode, train_law, eval_law, stability); history:
    the `TuneHistory`; gains0, gains: default and tuned parameters (name -> value); validation: run ->
    metrics (N, ...); params: the declared parameters of the controller and observer (what is stored).
    """
    h = history
    with atomic_h5(path) as f:
        write_header(f, KIND, cfg, prov, channels, n_train=len(train_idx), n_val=len(val_idx), end_time=now(), **attrs)
        for k, v in seconds.items():
            f.attrs[f"seconds_{k}"] = float(v)
        dimension_scale(f, "step", np.arange(len(h.loss)), "optimizer step (0 = start)")
        dimension_scale(f, "channel", channels.names, "channel (joint or base coordinate)")
        dimension_scale(f, "statistic", STATISTICS, "statistic over the validation samples")
        dimension_scale(f, "history/val_step", h.val_step, "step of each validation-curve point")
        dimension_scale(f, "train_samples", np.asarray(train_idx), "sample index of each training sample")
        dimension_scale(f, "val_samples", np.asarray(val_idx), "sample index of each validation sample")
        for k in HISTORY_KEYS:
            put(f, f"history/{k}", getattr(h, k), description=HISTORY_INFO[k], dims=("step",))
        for p in params:
            g, unit, dims = p.name, channels.dataset_units(p.unit), ("channel",) if p.per_channel else ()
            put(f, f"history/gains/{g}", h.gains[g], unit, f"{g} after each step: {p.doc}", dims=("step", *dims))
            for run, gs in (("default", gains0), ("tuned", gains)):
                put(f, f"gains/{run}/{g}", np.asarray(gs[g]), unit, f"{run} {g}: {p.doc}", dims=dims)
        for k in ("val_loss", "val_objective"):
            put(f, f"history/{k}", getattr(h, k), description=HISTORY_INFO[k], dims=("val_step",))
        for run, metrics in validation.items():
            for name, x in metrics.items():
                unit, desc = METRIC_INFO[name]
                put(
                    f,
                    f"validation/{run}/metrics/{name}",
                    x,
                    channels.dataset_units(unit),
                    desc,
                    dims=("val_samples", *metric_dims(name)),
                )
                if name not in NOT_SUMMARIZED:
                    put(
                        f,
                        f"validation/{run}/stats/{name}",
                        batch_statistics(x),
                        channels.dataset_units(unit),
                        f"statistics of: {desc}",
                        dims=("statistic", *metric_dims(name)),
                        statistics=list(STATISTICS),
                    )
    return Path(path)


@dataclasses.dataclass
class TuneData:
    """A ``tune.h5`` read back."""

    cfg: Config
    channels: ChannelInfo
    attrs: dict
    history: dict
    gains: dict  # run -> name -> (n,)
    validation: dict  # run -> metric -> (N, ...)
    stats: dict  # run -> metric -> (7, ...)


def read_tune(path) -> TuneData:
    with open_results(path, KIND) as f:
        hist = {k: f[f"history/{k}"][()] for k in f["history"] if k != "gains"}
        hist["gains"] = {g: f[f"history/gains/{g}"][()] for g in f["history/gains"]}
        gains = {r: {g: f[f"gains/{r}/{g}"][()] for g in f[f"gains/{r}"]} for r in f["gains"]}
        val = {
            r: {m: f[f"validation/{r}/metrics/{m}"][()] for m in f[f"validation/{r}/metrics"]} for r in f["validation"]
        }
        stats = {
            r: {m: f[f"validation/{r}/stats/{m}"][()] for m in f[f"validation/{r}/stats"]} for r in f["validation"]
        }
        return TuneData(read_config(f.attrs), read_channels(f.attrs), dict(f.attrs), hist, gains, val, stats)


# --------------------------------------------------------------------------- TOML


def _config_value(x):
    """A parameter value as the config writes it: a list of floats per channel, or a float."""
    a = np.asarray(x, np.float64)
    return [float(v) for v in a] if a.ndim else float(a)


def write_tuned_toml(
    out_dir, cfg: Config, gains, results_path, controller_params: tuple[Param, ...], observer_params: tuple[Param, ...]
) -> tuple[Path, Path]:
    """``tuned_gains.toml`` ([controller] + [observer] with every parameter of the law and observer, e.g.
    SMC's c1, k, h, eta, phi and the NDO's L0) and ``tuned_config.toml`` (the whole config, [tune] left
    out, with the tuned values; run.name gets ``_tuned``). Returns both paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = Config.of(cfg).to_dict()  # the plain tables, to write as TOML

    def keep(section, params):
        return {k: v for k, v in cfg[section].items() if k not in {p.name for p in params} and k != "allow_unstable"}

    controller = {
        **keep("controller", controller_params),
        **{p.name: _config_value(gains[p.name]) for p in controller_params},
    }
    observer = {
        **keep("observer", observer_params),
        **{p.name: _config_value(gains[p.name]) for p in observer_params if p.tunable},
    }
    header = (
        f"Gains tuned by `mmjax tune` (results: {results_path}).\n"
        f"Use: mmjax simulate --config {out / 'tuned_gains.toml'}, or merge these two sections into a "
        "Monte Carlo config\n"
        "(tuned_config.toml beside this file is that config, ready for mmjax mc)."
    )
    gains_path = out / "tuned_gains.toml"
    write_bytes(gains_path, to_toml({"controller": controller, "observer": observer}, header).encode())
    full = {k: v for k, v in cfg.items() if k != "tune"}
    full["run"] = {**full["run"], "name": f"{cfg['run']['name']}_tuned"}
    full["controller"] = {**full["controller"], **controller}
    full["observer"] = {**full["observer"], **observer}
    config_path = out / "tuned_config.toml"
    header = f"The config of {results_path} with the tuned gains (resolved; [tune] left out)."
    write_bytes(config_path, to_toml(full, header).encode())
    return gains_path, config_path
