"""The ``tune`` job: disjoint training and validation samples, training, validation of default and tuned gains.

Training samples are [0, train_samples), validation samples [val_offset,
val_offset + val_samples), both drawn as a Monte Carlo run draws them; the
gains are trained by `mmjax.search.tuning` (the optimizer state checkpointed
to the journal ``tune.chunks/`` after every jitted call); the default and the
tuned gains are evaluated on the validation samples with the configured
switching law and horizon through the batch runner, and the results go to
``tune.h5`` and two TOML files (`mmjax.store.tune`).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.config.section_types import TuneSection
from mmjax.domain.catalog import ChannelInfo
from mmjax.engine.batch import collect, group_of
from mmjax.engine.chunks import layout_for
from mmjax.engine.compiled import chunk_function
from mmjax.engine.journal import ChunkJournal
from mmjax.engine.output import output_folder, run_folder
from mmjax.engine.progress import ProgressReport
from mmjax.engine.rows import mc_arguments
from mmjax.engine.sampling import SharedBatch, draw_samples
from mmjax.engine.spec import RunSpec
from mmjax.runtime import provenance
from mmjax.search.tuning.loss import Problem, make_problem
from mmjax.search.tuning.training import Checkpoint, TuneOutcome, tune_gains
from mmjax.store.tune import write_tune_file, write_tuned_toml

log = logging.getLogger("mmjax")


def sample_indices(tune: TuneSection) -> tuple[np.ndarray, np.ndarray]:
    """Training indices [0, train_samples) and validation indices [val_offset, val_offset + val_samples)."""
    train = np.arange(tune.train_samples, dtype=np.int32)
    val = (tune.val_offset + np.arange(tune.val_samples)).astype(np.int32)
    return train, val


def validation_metrics(spec: RunSpec, gains: dict, indices: np.ndarray, variant: str) -> dict:
    """Full Monte Carlo metrics (configured law and horizon) of samples `indices`, through the batch runner."""
    layout = layout_for(len(indices), spec.config.mc.chunk_size)
    functions = {variant: chunk_function(spec, variant, layout.call_rows)[0]}
    rows = collect(functions, layout, lambda r: mc_arguments(spec, indices[r], gains))
    return group_of(rows, variant)


def _save_checkpoint(journal: ChunkJournal, cp: Checkpoint) -> None:
    """The training state as one journal entry (chunk 0, replaced atomically after every call)."""
    arrays = {f"state/{i:04d}": x for i, x in enumerate(cp.state_leaves)}
    for key in cp.hists[0]:
        if key == "theta":
            for g in cp.hists[0]["theta"]:
                arrays[f"hist/theta/{g}"] = np.concatenate([h["theta"][g] for h in cp.hists])
        else:
            arrays[f"hist/{key}"] = np.concatenate([h[key] for h in cp.hists])
    for name, x in zip(("steps", "loss", "objective"), cp.val, strict=True):
        arrays[f"val/{name}"] = np.asarray(x, np.float64)
    arrays["done"], arrays["t_run"] = np.asarray(cp.done), np.asarray(cp.t_run)
    journal.write(0, arrays)


def _load_checkpoint(journal: ChunkJournal, steps_per_call: int) -> Checkpoint | None:
    if 0 not in journal.done():
        return None
    z = journal.read(0)
    done = int(z["done"])
    leaves = [z[k] for k in sorted(k for k in z if k.startswith("state/"))]
    keys = sorted({k.split("/")[1] for k in z if k.startswith("hist/") and not k.startswith("hist/theta/")})
    thetas = sorted(k.split("/")[2] for k in z if k.startswith("hist/theta/"))
    hists = []
    for lo in range(0, done, steps_per_call):
        part = {k: z[f"hist/{k}"][lo : lo + steps_per_call] for k in keys}
        part["theta"] = {g: z[f"hist/theta/{g}"][lo : lo + steps_per_call] for g in thetas}
        hists.append(part)
    val = (z["val/steps"].astype(np.int64).tolist(), z["val/loss"].tolist(), z["val/objective"].tolist())
    return Checkpoint(done, leaves, hists, val, float(z["t_run"]))


@dataclasses.dataclass
class TuneRun:
    """What the tune job did: the results files, the outcome, the validation metrics, timings (s)."""

    path: Path
    gains_toml: Path
    config_toml: Path
    default: dict
    tuned: dict
    outcome: TuneOutcome
    seconds: dict


def run_tune(spec: RunSpec, out_dir=None, progress: bool | None = None, overwrite: bool = False) -> TuneRun:
    """The ``tune`` job.

    Trains on samples [0, train_samples), draws the validation loss curve from the first
    val_curve_samples validation samples, evaluates the default and the tuned gains on the
    validation samples [val_offset, val_offset + val_samples) with the configured switching
    law and horizon, and writes (in ``out_dir``, default ``results/<run.name>``): ``tune.h5``,
    ``tuned_gains.toml`` ([controller] + [observer] snippet) and ``tuned_config.toml`` (the whole
    config with the tuned gains, for the Monte Carlo and simulate jobs).
    """
    problem = make_problem(spec)  # refused before anything compiles
    with run_folder(output_folder(spec, out_dir), "tune.h5", spec.config.json, overwrite) as out:
        return _tune(spec, problem, out, progress, overwrite)


def _tune(spec: RunSpec, problem: Problem, out: Path, progress, overwrite: bool) -> TuneRun:
    cfg = spec.config
    tune = cfg.tune
    prov = provenance(spec.seed)
    train_idx, val_idx = sample_indices(tune)
    draw = jax.jit(lambda i: draw_samples(spec, i)[0])
    # what all samples share (reference, configured disturbance, ...) is computed once per step
    train = SharedBatch.of(draw(jnp.asarray(train_idx)))
    curve = SharedBatch.of(draw(jnp.asarray(val_idx[: tune.val_curve_samples])))
    bar = ProgressReport(f"tune {spec.name}", tune.steps, "step", enabled=progress, every=5.0)

    def report_progress(step, loss, vloss):
        bar.update(step - bar.done, f"loss {loss:.4g}, validation {vloss:.4g}")

    # the optimizer state is checkpointed after every jitted call: a killed run resumes where it stopped
    journal = ChunkJournal(
        out / "tune.chunks", cfg.json, {"steps": tune.steps, "steps_per_call": tune.steps_per_call}, overwrite
    )
    resume = _load_checkpoint(journal, tune.steps_per_call)
    if resume is not None:
        log.info(f"tune {spec.name}: resuming after step {resume.done} of {tune.steps}")
    t0 = time.perf_counter()
    outcome = tune_gains(
        problem,
        tune,
        spec.params,
        train,
        curve,
        progress=report_progress,
        resume=resume,
        checkpoint=lambda cp: _save_checkpoint(journal, cp),
    )
    bar.close()
    t_train = time.perf_counter() - t0
    t0 = time.perf_counter()
    default = validation_metrics(spec, spec.params, val_idx, spec.observer.name)
    tuned = validation_metrics(spec, outcome.gains, val_idx, spec.observer.name)
    t_val = time.perf_counter() - t0
    h = outcome.history
    seconds = dict(
        train=t_train - h.compile_seconds, compile=h.compile_seconds, per_step=h.seconds_per_step, validation=t_val
    )
    attrs = dict(
        tuned=list(problem.param.names),
        per_channel=problem.param.per_channel,
        mode=problem.mode,
        train_law=problem.system.controller.label,
        eval_law=spec.controller.label,
    )
    validation = {"default": default, "tuned": tuned}
    stability = (
        ""
        if spec.controller.margin is None
        else f"kept by reparameterization: {spec.controller.condition} for every parameter value"
    )
    declared = spec.controller.params + spec.observer.params
    attrs["stability"] = stability
    path = write_tune_file(
        out / "tune.h5",
        cfg,
        prov,
        ChannelInfo.of(spec.model),
        attrs,
        h,
        spec.params,
        outcome.gains,
        train_idx,
        val_idx,
        validation,
        seconds,
        declared,
    )
    gains_toml, config_toml = write_tuned_toml(
        out, cfg, outcome.gains, path, spec.controller.params, spec.observer.params
    )
    return TuneRun(path, gains_toml, config_toml, default, tuned, outcome, seconds)
