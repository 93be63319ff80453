"""The Monte Carlo job: thousands of perturbed plants and disturbances, chunked and resumable.

Sample i draws from ``fold_in(key(run.seed), i)`` (`mmjax.engine.sampling`);
the batch runner (`mmjax.engine.runner`) evaluates the samples in fixed
chunks for every observer variant of ``mc.observers``, journals them under
``mc.chunks/`` and assembles ``mc.h5`` (`mmjax.store.montecarlo`).
``shard = (rank, world)`` lets `world` processes split the chunks of one run;
`mmjax.store.montecarlo.merge_mc` joins their files.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.config import to_json
from mmjax.core.rollout import rollout
from mmjax.domain.catalog import ChannelInfo
from mmjax.engine.journal import ChunkJournal
from mmjax.engine.runner import (
    CompiledChunk,
    Progress,
    RunStats,
    compile_chunk,
    layout_for,
    layout_record,
    mc_arguments,
    output_folder,
    row_function,
    run_folder,
    run_journaled,
    schema_by_tracing,
)
from mmjax.engine.sampling import draw_samples
from mmjax.engine.spec import RunSpec
from mmjax.runtime import provenance
from mmjax.store.montecarlo import read_mc, write_mc_file


def structure_key(spec: RunSpec, variant: str) -> tuple:
    """What a compiled Monte Carlo chunk depends on: the config but its name and sample count, and the
    model object (a model registered again under the same name is another model)."""
    cfg = {**spec.config, "run": {"seed": spec.seed}, "mc": {**spec.config["mc"], "samples": None}}
    return "mc", variant, to_json(cfg), spec.model


def chunk_function(spec: RunSpec, variant: str, chunk_rows: int | None = None) -> tuple[CompiledChunk, bool]:
    """The compiled chunk function of one observer variant: ``f(samples, seed, gains, scales)``."""
    layout = layout_for(spec.config["mc"]["samples"], spec.config["mc"]["chunk_size"])
    rows = np.arange(chunk_rows or layout.call_rows)
    return compile_chunk(
        structure_key(spec, variant),
        lambda on_trace: row_function(spec, variant, on_trace=on_trace),
        mc_arguments(spec, rows),
    )


def run_monte_carlo(
    spec: RunSpec,
    out_dir=None,
    shard: tuple[int, int] = (0, 1),
    progress: bool | None = None,
    max_chunks: int | None = None,
    overwrite: bool = False,
) -> RunStats:
    """Run (or resume) a Monte Carlo job; returns what the runner did (``.path`` is ``mc.h5``).

    out_dir: output folder (default ``results/<run.name>``); shard: (rank, world), this process
    runs the chunks c with c % world == rank; max_chunks: stop after this many (trial runs, tests);
    overwrite: replace results of another config in that folder (else they are refused).
    """
    rank, world = shard
    if not (0 <= rank < world):
        raise ValueError(f"--shard: rank must be in [0, world), got {rank}/{world}")
    cfg = spec.config
    with run_folder(output_folder(spec, out_dir), "mc.h5", to_json(cfg), overwrite) as out:
        return _run(spec, out, shard, progress, max_chunks, overwrite)


def _run(spec: RunSpec, out: Path, shard, progress, max_chunks, overwrite) -> RunStats:
    cfg = spec.config
    n = cfg["mc"]["samples"]
    layout = layout_for(n, cfg["mc"]["chunk_size"])
    journal = ChunkJournal(out / "mc.chunks", to_json(cfg), layout_record(layout), overwrite)
    prov = provenance(spec.seed)
    channels = ChannelInfo.of(spec.model)
    variants = [str(v) for v in spec.variants]

    def compile_functions():
        return {v: chunk_function(spec, v, layout.call_rows) for v in variants}

    def assemble(chunks, schema):
        return write_mc_file(out / "mc.h5", cfg, prov, channels, n, layout.chunk_size, schema, chunks)

    def schema_of():
        fn = row_function(spec, variants[0])
        return schema_by_tracing(fn, mc_arguments(spec, np.arange(layout.call_rows)))

    return run_journaled(
        journal, layout, compile_functions, lambda rows: mc_arguments(spec, rows), assemble, schema_of,
        spec.n_steps, Progress(f"mc {spec.name}", "sample", 1, progress), shard, max_chunks,
    )  # fmt: skip


@dataclasses.dataclass
class Replay:
    """One sample of a Monte Carlo file run again with full trajectories.

    trajectory: signal -> (T, ...) arrays; metrics: recomputed; stored: the file's metrics of the sample.
    """

    sample: int
    variant: str
    config: dict
    channels: ChannelInfo
    trajectory: dict
    metrics: dict
    stored: dict


def replay_sample(path, sample: int, variant: str | None = None) -> Replay:
    """Re-simulate sample `sample` of ``mc.h5`` with full trajectories (the same draw, the same step)."""
    from mmjax.engine.spec import validate

    data = read_mc(path)
    spec = RunSpec.from_config(validate(data.cfg))
    n = data.n_samples
    if not 0 <= sample < n:
        raise ValueError(f"--sample: must be in [0, {n}), got {sample}")
    variants = data.cfg["mc"]["observers"]
    variant = variant or variants[0]
    if variant not in variants:
        raise ValueError(f"--variant: {variant!r} not in this run; allowed: {variants}")
    if not data.rows_done[sample]:
        raise ValueError(f"--sample: sample {sample} is not in {path} (its chunk has not run, or is in another shard)")
    system = spec.system(observer=variant)

    def run(i, gains):
        scenarios, _ = draw_samples(spec, i[None])
        return rollout(system, jax.tree.map(lambda x: x[0], scenarios), gains, record_every=spec.record_every)

    r = jax.jit(run)(jnp.int32(sample), spec.gains)
    traj = {k: np.asarray(v) for k, v in r.trajectory.items()}
    metrics = {k: np.asarray(v) for k, v in r.metrics.items()}
    stored = {k: v[sample] for k, v in data.metrics[variant].items()}
    return Replay(sample, variant, data.cfg, data.channels, traj, metrics, stored)
