"""The Monte Carlo job: thousands of perturbed plants and disturbances, chunked and resumable.

Sample i draws from ``fold_in(key(run.seed), i)`` (`mmjax.engine.sampling`);
the batch runner (`mmjax.engine.batch`) evaluates the samples in fixed
chunks for every observer variant of ``mc.observers``, journals them under
``mc.chunks/`` and assembles ``mc.h5`` (`mmjax.store.montecarlo`).
``shard = (rank, world)`` (or ``"auto"``: from Slurm, a Kubernetes indexed Job or
jax.distributed, `mmjax.engine.shards`) lets `world` processes split the chunks of
one run: into one shared folder (the process that finishes last writes
``mc.h5``, or `assemble_monte_carlo` does), or each into its own folder
(`mmjax.store.montecarlo.merge_mc` joins their files).
With ``mc.half_width`` or ``mc.target_cov`` the run stops after the first chunk (in chunk order) at which every
variant's P(failure) is known that closely (`mmjax.jobs.stopping`); ``mc.samples`` is then the most it runs, and
``mc.h5`` holds the samples up to that chunk and records the rule and where it stopped. Without either key the
run is what it was without them, bit for bit.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.config import Config, from_json
from mmjax.config.schema import ConfigError
from mmjax.domain.catalog import ChannelInfo
from mmjax.domain.specs import parse_failure
from mmjax.engine.batch import Progress, RunStats, assemble_journal, group_of, run_journaled, schema_by_tracing
from mmjax.engine.chunks import mc_layout
from mmjax.engine.compiled import chunk_request, compile_chunks
from mmjax.engine.journal import ChunkJournal, LazyChunks
from mmjax.engine.output import output_folder, run_folder
from mmjax.engine.rows import mc_arguments, recorded_rollout, row_function
from mmjax.engine.sampling import draw_samples
from mmjax.engine.shards import resolve_shard
from mmjax.engine.spec import RunSpec
from mmjax.jobs.repair import open_mc_journal
from mmjax.jobs.stopping import ChunkOrder, PrecisionRule, failure_masks
from mmjax.runtime import provenance
from mmjax.store.laws import require_registered
from mmjax.store.montecarlo import read_mc, write_mc_file


def run_monte_carlo(
    spec: RunSpec,
    out_dir=None,
    shard: tuple[int, int] | str = (0, 1),
    progress: bool | None = None,
    max_chunks: int | None = None,
    overwrite: bool = False,
) -> RunStats:
    """Run (or resume) a Monte Carlo job; returns what the runner did (``.path`` is ``mc.h5``).

    out_dir: output folder (default ``results/<run.name>``); shard: (rank, world), "RANK/WORLD" or
    "auto": this process runs the chunks c with c % world == rank (several shards may share one
    folder); max_chunks: stop after this many (trial runs, tests); overwrite: replace results of
    another config in that folder (else they are refused).
    """
    shard = resolve_shard(shard)
    cfg = spec.config
    if shard[1] > 1 and (cfg.mc.half_width is not None or cfg.mc.target_cov is not None):
        key = "mc.half_width" if cfg.mc.half_width is not None else "mc.target_cov"
        raise ConfigError(f"{key}: stopping early follows the chunks in order, in one process; not with --shard")
    with run_folder(output_folder(spec, out_dir), "mc.h5", cfg.json, overwrite, shared=shard[1] > 1) as out:
        return _run(spec, out, shard, progress, max_chunks, overwrite)


def _run(spec: RunSpec, out: Path, shard, progress, max_chunks, overwrite) -> RunStats:
    cfg = spec.config
    n = cfg.mc.samples
    layout = mc_layout(spec)
    journal = open_mc_journal(out / "mc.chunks", spec, layout, overwrite)
    spec.log_monitor("mc")
    prov = provenance(spec.seed)
    channels = ChannelInfo.of(spec.model)
    variants = [v.name for v in spec.variants]
    stopper = precision_stopper(spec, channels, variants)
    if stopper is not None and stopper.replay(journal, layout):
        max_chunks = 0  # a resumed run that had stopped: nothing to run

    def compile_functions():
        return compile_chunks({v: chunk_request(spec, v, layout.call_rows) for v in variants})

    def assemble(chunks, schema):
        if stopper is None:
            return write_mc_file(out / "mc.h5", cfg, prov, channels, n, layout.chunk_size, schema, chunks)
        return write_stopped(out / "mc.h5", spec, prov, channels, layout, schema, chunks, journal, stopper)

    def schema_of():
        return schema_of_journal(journal) or schema_by_tracing(
            row_function(spec, variants[0]), mc_arguments(spec, np.arange(layout.call_rows), variant=variants[0])
        )

    stats = run_journaled(
        journal,
        layout,
        compile_functions,
        lambda rows: {v: mc_arguments(spec, rows, variant=v) for v in variants},
        assemble,
        schema_of,
        spec.n_steps,
        Progress(f"mc {spec.name}", "sample", 1, progress),
        shard,
        max_chunks,
        stopper,
    )
    if stopper is not None and stopper.stopped_at is not None:
        stats.complete = True  # the file holds every sample up to where the rule stopped
    return stats


def precision_stopper(spec: RunSpec, channels: ChannelInfo, variants) -> ChunkOrder | None:
    """The stopping hook of ``mc.half_width`` / ``mc.target_cov`` over ``mc.failure`` (None: neither is set)."""
    mc = spec.config.mc
    if mc.half_width is None and mc.target_cov is None:
        return None
    failure = parse_failure(mc.failure, channels=channels.names)
    rule = PrecisionRule(variants, mc.confidence, mc.half_width, mc.target_cov)
    return ChunkOrder(failure_masks(failure, variants, channels.names), rule)


def write_stopped(path, spec: RunSpec, prov, channels, layout, schema, chunks, journal, stopper: ChunkOrder):
    """``mc.h5`` of a run with a stopping rule: the chunks up to where it stopped (all, if it has not), and the
    rule, whether it stopped and at which n (attributes ``stop_rule``, ``stopped_early``, ``stopped_at``,
    ``max_samples``)."""
    stopped = stopper.stopped_at is not None
    n = min((stopper.stopped_at + 1) * layout.chunk_size, layout.n_rows) if stopped else layout.n_rows
    attrs = {"stop_rule": stopper.rule.text, "stopped_early": stopped, "max_samples": layout.n_rows}
    if stopped:
        attrs["stopped_at"] = n
    kept = LazyChunks(journal, stopper.kept(chunks), layout.n_valid)
    return write_mc_file(path, spec.config, prov, channels, n, layout.chunk_size, schema, kept, attrs=attrs)


def schema_of_journal(journal: ChunkJournal) -> tuple | None:
    """The row schema ({metric: (shape, dtype)}, {draw: (shape, dtype)}) read from a chunk file; None if none."""
    done = sorted(journal.done())
    if not done:
        return None
    arrays = journal.read(done[0])
    variant = next(k.split("/", 1)[0] for k in arrays if not k.startswith("draws/"))
    schema = lambda group: {k: (v.shape[1:], v.dtype) for k, v in group_of(arrays, group).items()}  # noqa: E731
    return schema(variant), schema("draws")


def assemble_monte_carlo(folder, allow_partial: bool = False) -> RunStats:
    """Write ``<folder>/mc.h5`` from the journal ``<folder>/mc.chunks`` that (shards of) a run left there.

    No compile, no run: the config comes from the journal. A missing chunk is refused with one line
    naming it (and who claims it) unless `allow_partial`.
    """
    from mmjax.engine.spec import validate

    folder = Path(folder)
    meta = folder / "mc.chunks" / "meta.json"
    if not meta.exists():
        raise ValueError(f"{folder}: no Monte Carlo journal there ({meta} is missing)")
    spec = RunSpec.from_config(validate(from_json(json.loads(meta.read_text())["config"])))
    cfg = spec.config
    layout = mc_layout(spec)
    journal = open_mc_journal(folder / "mc.chunks", spec, layout)
    prov, channels = provenance(spec.seed), ChannelInfo.of(spec.model)
    stopper = precision_stopper(spec, channels, [v.name for v in spec.variants])
    if stopper is not None:
        stopper.replay(journal, layout)
    missing = sorted(set(range(layout.n_chunks)) - journal.done())
    if stopper is not None:
        missing = stopper.kept(missing)  # the chunks after where the rule stopped are not missing
    if missing and not allow_partial:
        raise ValueError(
            f"{folder}: {journal.missing_text(missing)} are not in the journal yet; rerun the "
            "shards that own them (or wait for them), or pass --allow-partial for a partial file"
        )

    def assemble(chunks, schema):
        if stopper is not None:
            return write_stopped(folder / "mc.h5", spec, prov, channels, layout, schema, chunks, journal, stopper)
        return write_mc_file(folder / "mc.h5", cfg, prov, channels, layout.n_rows, layout.chunk_size, schema, chunks)

    path, complete, _ = assemble_journal(journal, layout, assemble, lambda: schema_of_journal(journal))
    return RunStats(path, complete)


@dataclasses.dataclass
class Replay:
    """One sample of a Monte Carlo file run again with full trajectories.

    trajectory: signal -> (T, ...) arrays; metrics: recomputed; stored: the file's metrics of the sample.
    """

    sample: int
    variant: str
    config: Config
    channels: ChannelInfo
    trajectory: dict
    metrics: dict
    stored: dict


def replay_sample(path, sample: int, variant: str | None = None) -> Replay:
    """Re-simulate sample `sample` of ``mc.h5`` with full trajectories (the same draw, the same step)."""
    from mmjax.engine.spec import validate

    data = read_mc(path)
    require_registered(data.cfg, path, "replaying a sample")
    spec = RunSpec.from_config(validate(data.cfg))
    n = data.n_samples
    if not 0 <= sample < n:
        raise ValueError(f"--sample: must be in [0, {n}), got {sample}")
    variants = data.cfg.variant_names
    variant = variant or variants[0]
    if variant not in variants:
        raise ValueError(f"--variant: {variant!r} not in this run; allowed: {variants}")
    if not data.rows_done[sample]:
        raise ValueError(f"--sample: sample {sample} is not in {path} (its chunk has not run, or is in another shard)")

    def scenario_of(i):
        scenarios, _ = draw_samples(spec, i[None])
        return jax.tree.map(lambda x: x[0], scenarios)

    r = recorded_rollout(spec, variant, scenario_of)(jnp.int32(sample), spec.variant(variant).params)
    traj = {k: np.asarray(v) for k, v in r.trajectory.items()}
    metrics = {k: np.asarray(v) for k, v in r.metrics.items()}
    stored = {k: v[sample] for k, v in data.metrics[variant].items()}
    return Replay(sample, variant, data.cfg, data.channels, traj, metrics, stored)
