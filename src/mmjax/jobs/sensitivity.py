"""The sensitivity job: which sampled quantity drives which metric.

From a Monte Carlo file (`sensitivity_from_mc`): Pearson, Spearman, PRCC and SRC of every metric
against every drawn quantity, with bootstrap intervals (`mmjax.analysis.sensitivity.correlations`).

From a config (`run_sensitivity`):

1. SALib's Saltelli design over the uncertainty box (`mmjax.engine.box.UncertaintyBox`), run with
   explicit draws through the batch runner (chunks journaled under ``sensitivity.chunks/``, resumable);
2. first-order and total Sobol indices of each ``sensitivity.metrics`` target with intervals, and the
   correlations on the design's A and B rows (quasi-random points of the box);
3. exact local sensitivities: ∂target/∂p of every target of ``sensitivity.gradient_metrics`` with
   respect to every physical parameter of the true plant (and the payload), for the first
   ``gradient_samples`` design points, in one batched forward-mode pass (``jax.jacfwd`` under
   ``vmap``), with the search's smoothing of ``sign`` (as tuning; `mmjax.search.local_gradients`).

With ``[uncertainty.correlation]`` the inputs are dependent and Sobol indices (which assume
independent inputs) are refused, with the reason logged and kept in the file (``sobol_refused``):
the design is then 2·``base_samples`` samples of the dependent distribution (the Monte Carlo
sampler's, samples 0, 1, ...), and the correlations and gradients are computed over them.

Both write ``sensitivity.h5`` atomically (`mmjax.store.sensitivity`).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.analysis.sensitivity import correlations, draw_columns, metric_columns, sobol_design, sobol_indices
from mmjax.domain.catalog import PER_CHANNEL_METRICS, ChannelInfo
from mmjax.engine.batch import Progress, RunStats, group_of, run_journaled, schema_by_tracing
from mmjax.engine.box import UncertaintyBox, point_function, point_program
from mmjax.engine.chunks import layout_for, layout_record
from mmjax.engine.compiled import compile_chunk
from mmjax.engine.dependence import dependent_names
from mmjax.engine.journal import ChunkJournal
from mmjax.engine.output import output_folder, run_folder
from mmjax.engine.sampling import draw_samples
from mmjax.engine.spec import RunSpec, validate
from mmjax.runtime import provenance
from mmjax.search.local_gradients import gradient_function, gradient_parameters
from mmjax.search.worst_case import Target
from mmjax.store.files import rows_from_chunks
from mmjax.store.laws import read_laws, registered
from mmjax.store.montecarlo import read_mc
from mmjax.store.sensitivity import write_sensitivity_file

log = logging.getLogger("mmjax")


def sobol_refusal(dependent, rows: int) -> str:
    """Why a config with ``[uncertainty.correlation]`` gets no Sobol indices, and what it gets instead."""
    return (
        f"sensitivity: no Sobol indices: uncertainty.correlation makes {', '.join(dependent)} dependent, and "
        f"Sobol indices assume independent inputs; giving the correlations (Pearson, Spearman, PRCC, SRC) "
        f"and gradients over {rows} samples of the dependent distribution instead"
    )


def expand_targets(texts, channels, failure: str) -> list[Target]:
    """Targets of target strings, a per-channel metric without a channel expanded to one per channel."""
    out = []
    for t in texts:
        if t in PER_CHANNEL_METRICS:
            out += [Target.of(f"{t}[{c}]", channels, failure) for c in channels]
        else:
            out.append(Target.of(t, channels, failure))
    return out


def _outputs(metrics: dict, channels, targets) -> tuple[list[str], np.ndarray]:
    """Every metric column, and each target not already one of them."""
    names, Y = metric_columns(metrics, channels)
    extra = [t for t in targets if t.text not in names]
    if extra:
        names += [t.text for t in extra]
        Y = np.concatenate([Y, np.stack([np.asarray(t.value(metrics), np.float64) for t in extra], 1)], 1)
    return names, Y


@dataclasses.dataclass
class SensitivityRun:
    """The results file, whether it is complete, and what the runner did (design rows) and seconds."""

    path: Path
    complete: bool
    stats: RunStats
    seconds: dict


def run_sensitivity(
    spec: RunSpec, out_dir=None, progress: bool | None = None, overwrite: bool = False, max_chunks: int | None = None
) -> SensitivityRun:
    """Sobol design through the batch runner, Sobol indices, correlations and local gradients -> sensitivity.h5."""
    section = spec.config.sensitivity
    channels = ChannelInfo.of(spec.model)
    failure = spec.config.mc.failure
    targets = expand_targets(section.metrics, channels.names, failure)
    grad_targets = expand_targets(section.gradient_metrics, channels.names, failure)
    box = UncertaintyBox.of(spec)
    if box.d == 0:
        raise ValueError("sensitivity: the [uncertainty] box is a point; give uncertainty ranges")
    with run_folder(output_folder(spec, out_dir), "sensitivity.h5", spec.config.json, overwrite) as out:
        return _run(spec, section, targets, grad_targets, box, channels, out, progress, overwrite, max_chunks)


def _run(spec, section, targets, grad_targets, box, channels, out, progress, overwrite, max_chunks):
    cfg = spec.config
    N, d = section.base_samples, box.d
    dependent = dependent_names(cfg.uncertainty)
    if dependent:  # Sobol indices need independent inputs: sample the dependent distribution instead
        log.warning(sobol_refusal(dependent, 2 * N))
        indices = jnp.arange(2 * N, dtype=jnp.int32)
        design = box.points_of(jax.device_get(jax.jit(lambda i: draw_samples(spec, i)[1])(indices)))
    else:
        design = sobol_design(box.names, box.lo, box.hi, N, spec.seed)
    layout = layout_for(len(design), cfg.mc.chunk_size)
    journal = ChunkJournal(out / "sensitivity.chunks", cfg.json, layout_record(layout), overwrite)
    variant = spec.observer.name
    gains = spec.params
    key = ("box", variant, cfg.json, spec.model, box.names)
    example = (design[layout.call([0])], gains)

    def compile_functions():
        return {variant: compile_chunk(key, lambda on_trace: point_program(spec, box, variant, on_trace), example)}

    result: dict = {}

    def assemble(chunks, schema):
        data, done = rows_from_chunks(
            len(design), layout.chunk_size, layout.n_chunks, schema[1], schema[0], [variant], chunks
        )
        result["metrics"] = group_of(data, f"{variant}/metrics")  # keys "<variant>/metrics/<name>"
        return out / "sensitivity.h5", bool(done.all())

    def schema_of():
        return schema_by_tracing(point_function(spec, box, variant), example)

    stats = run_journaled(
        journal,
        layout,
        compile_functions,
        lambda r: (design[r], gains),
        assemble,
        schema_of,
        spec.n_steps,
        Progress(f"sensitivity {spec.name}", "point", 1, progress),
        (0, 1),
        max_chunks,
    )
    path = out / "sensitivity.h5"
    if not stats.complete:
        log.info(f"sensitivity {spec.name}: {stats.chunks_run} chunks run, not complete; rerun to resume")
        return SensitivityRun(path, False, stats, {})
    metrics = result["metrics"]
    t0 = time.perf_counter()
    sobol = {}
    for t in targets if not dependent else ():
        sobol[t.text] = sobol_indices(
            box.names,
            box.lo,
            box.hi,
            np.asarray(t.value(metrics), np.float64),
            section.resamples,
            section.confidence,
            spec.seed,
        )
    # the A and B rows of every block of the design (SALib's layout without second order: A, AB_1..AB_d, B)
    block = np.arange(len(design)) % (d + 2)
    rows = (block == 0) | (block == d + 1) if not dependent else np.ones(len(design), bool)
    out_names, Y = _outputs({k: v[rows] for k, v in metrics.items()}, channels.names, targets)
    corr = correlations(design[rows], Y, box.names, out_names, section.resamples, section.confidence, spec.seed)
    t_analysis = time.perf_counter() - t0
    grads = None
    t_grad = 0.0
    G = min(section.gradient_samples, N)
    if G:
        fn, _ = gradient_function(spec, box, grad_targets, section)
        t = time.perf_counter()
        points = design[:G] if dependent else design[: G * (d + 2) : d + 2]  # the first rows / A rows
        at, values, jac = jax.device_get(fn(jnp.asarray(points)))
        t_grad = time.perf_counter() - t
        grads = dict(
            parameters=gradient_parameters(spec, box),
            targets=[t.text for t in grad_targets],
            at=at,
            values=values,
            jacobian=jac,
        )
    seconds = {
        "analysis": t_analysis,
        "gradients": t_grad,
        "design": stats.run_seconds,
        "design_compile": stats.compile_seconds,
    }
    if dependent:
        design_attrs = {"dependent_samples": len(design), "sobol_refused": sobol_refusal(dependent, len(design))}
    else:
        design_attrs = {"design_rows": len(design)}
    write_sensitivity_file(
        path,
        cfg,
        provenance(spec.seed),
        channels,
        source="config",
        corr=corr,
        data=(design[rows], Y),
        sobol=sobol,
        box=box,
        design=(design, metrics),
        gradients=grads,
        seconds=seconds,
        attrs=dict(base_samples=N, main_target=targets[0].text, **design_attrs),
    )
    return SensitivityRun(path, True, stats, seconds)


def sensitivity_from_mc(mc_path, out_dir=None, overwrite: bool = False, variant: str | None = None) -> SensitivityRun:
    """Correlations (Pearson, Spearman, PRCC, SRC with bootstrap intervals) of a Monte Carlo file's metrics
    against its draws -> ``sensitivity.h5`` (next to the Monte Carlo file unless `out_dir`)."""
    data = read_mc(mc_path)
    cfg = data.cfg  # as its run resolved it; validated again (newer keys at their defaults) where its laws are here
    if registered(cfg) or cfg.sensitivity is None:
        cfg = RunSpec.from_config(validate(cfg)).config
    seed = cfg.run.seed
    section = cfg.sensitivity
    variant = variant or cfg.variant_names[0]
    if variant not in data.metrics:
        raise ValueError(f"--variant: {variant!r} not in {mc_path}; allowed: {list(data.metrics)}")
    rows = data.rows_done
    if not rows.any():
        raise ValueError(f"{mc_path}: no finished samples to analyse")
    names, X = draw_columns({k: v[rows] for k, v in data.draws.items()})
    if not names:
        raise ValueError(f"{mc_path}: no sampled quantity varies; nothing to analyse")
    targets = expand_targets(section.metrics, data.channels.names, cfg.mc.failure)
    out_names, Y = _outputs({k: v[rows] for k, v in data.metrics[variant].items()}, data.channels.names, targets)
    folder = Path(out_dir) if out_dir is not None else Path(mc_path).parent
    t0 = time.perf_counter()
    with run_folder(folder, "sensitivity.h5", cfg.json, overwrite) as out:
        corr = correlations(X, Y, names, out_names, section.resamples, section.confidence, seed)
        seconds = {"analysis": time.perf_counter() - t0}
        path = write_sensitivity_file(
            out / "sensitivity.h5",
            cfg,
            provenance(seed),
            data.channels,
            source=str(mc_path),
            corr=corr,
            data=(X, Y),
            seconds=seconds,
            attrs=dict(variant=variant, main_target=targets[0].text),
            laws=read_laws(data.attrs),
        )
    return SensitivityRun(path, True, RunStats(path, True), seconds)


__all__ = ["SensitivityRun", "expand_targets", "run_sensitivity", "sensitivity_from_mc", "sobol_refusal"]
