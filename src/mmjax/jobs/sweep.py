"""The sweep job: a design over gains and uncertainty scales, each point a Monte Carlo batch.

All (point, sample) pairs of a sweep are laid out point-major, row r being
sample r % N of point r // N, and run by the batch runner in fixed chunks of
``mc.chunk_size`` rows. Gains and uncertainty scales are traced inputs (per
row: the uncertainty scales, the seeds and the gains that vary between
points; once: the gains all points share), so one compiled function serves
every chunk of every sweep of the same structure, whatever its points or its
size: one compilation per observer variant.

Sample i of point p draws from ``fold_in(key(seed_p), i)`` with
``seed_p = run.seed`` for every point (common random numbers, the default:
differences between points are not sampling noise) or, with
``sweep.common_random_numbers = false``, a per-point seed derived from
``fold_in(key(run.seed), p)``. A point whose gains and scales equal the
config's gives exactly the per-sample metrics of the Monte Carlo job.

Chunks go to ``sweep.chunks/``; ``sweep.h5`` is assembled from them
(`mmjax.store.sweep`): interrupted runs resume, a changed config is refused.
"""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.config import ConfigError
from mmjax.config.design import SweepDesign, make_design
from mmjax.config.design import point_tables as design_tables
from mmjax.domain.catalog import SCALE_NAMES, ChannelInfo
from mmjax.engine.batch import Progress, RunStats, run_journaled, schema_by_tracing
from mmjax.engine.chunks import ChunkLayout, layout_for, layout_record
from mmjax.engine.compiled import compile_chunk, compile_chunks
from mmjax.engine.journal import ChunkJournal
from mmjax.engine.output import output_folder, run_folder
from mmjax.engine.rows import row_function, row_program
from mmjax.engine.sampling import UncertaintyScales
from mmjax.engine.spec import RunSpec
from mmjax.runtime import provenance
from mmjax.store.sweep import PointTables, write_sweep_file


def point_tables(spec: RunSpec, axes, values: np.ndarray) -> PointTables:
    """What each design point runs with (`mmjax.config.design.point_tables` on the spec's law values)."""
    gains, scales, margin = design_tables(
        spec.law_values, spec.law_params, spec.law_context, axes, values, spec.controller.margin
    )
    base = {k: np.asarray(v) for k, v in spec.params.items()}
    return PointTables(
        gains, scales, margin, base, {p.name: p.unit for p in spec.law_params}, spec.controller.condition
    )


def point_seeds(seed: int, n_points: int, common: bool) -> np.ndarray:
    """(P,) int64 seeds: `seed` everywhere (common random numbers) or one derived per point."""
    if common:
        return np.full(n_points, seed, np.int64)
    root = jax.random.key(seed)
    derive = jax.vmap(lambda p: jax.random.randint(jax.random.fold_in(root, p), (), 0, 2**31 - 1, jnp.int64))
    return np.asarray(derive(jnp.arange(n_points)), np.int64)


@dataclasses.dataclass
class SweepPlan:
    """Everything static about a sweep: the run spec, the design, its per-point tables and seeds, the rows."""

    spec: RunSpec
    design: SweepDesign
    tables: PointTables
    seeds: np.ndarray
    layout: ChunkLayout

    @property
    def n_points(self) -> int:
        return self.design.n_points

    @property
    def n_samples(self) -> int:
        return self.spec.config.mc.samples

    @property
    def batched(self) -> frozenset:
        """The gains that differ between points: only these are per-row inputs.

        Gains every point shares stay unbatched, so XLA computes what depends
        on them once per step for the whole chunk, as in a Monte Carlo run
        (per-row gains cost ~10 % of the throughput); which gains vary is part
        of the structure. Uncertainty scales and seeds are always per row (they
        only enter the draws: no measurable cost).
        """
        g = self.tables.gains
        return frozenset(name for name in g if np.any(g[name] != g[name][:1]))

    @property
    def in_axes(self):
        """vmap axes of the row arguments: 0 per row, None for the gains all points share."""
        return (0, 0, {g: 0 if g in self.batched else None for g in self.tables.gains}, 0)

    def arguments(self, rows: np.ndarray) -> tuple:
        """(samples (B,), seeds (B,), law parameters, UncertaintyScales (B,)) of rows `rows`."""
        point, sample = np.divmod(rows, self.n_samples)
        g = self.tables.gains
        gains = {k: jnp.asarray(g[k][point] if k in self.batched else g[k][0]) for k in g}
        scales = UncertaintyScales(**{s: jnp.asarray(self.tables.scales[s][point]) for s in SCALE_NAMES})
        return (jnp.asarray(sample, jnp.int32), jnp.asarray(self.seeds[point], jnp.int64), gains, scales)

    def journal_json(self) -> str:
        """What the chunk journal belongs to: the config and the design points it resolves to."""
        return json.dumps(
            {"config": self.spec.config.json, "design": self.design.values.tolist(), "seeds": self.seeds.tolist()}
        )

    def structure_key(self, variant: str) -> tuple:
        """What a compiled chunk depends on: the config but the design, names and counts, which gains
        vary between points, and the model object; and the monitor of ``mc.requirement``."""
        return (
            "sweep",
            self.spec.config.key_without("sweep", "mc"),
            variant,
            self.layout.chunk_size,
            tuple(sorted(self.batched)),
            self.spec.model,
            self.spec.monitor(),
        )


def make_sweep_plan(spec: RunSpec) -> SweepPlan:
    """From the run spec of a config with a ``[sweep]`` section."""
    cfg = spec.config
    if cfg.sweep is None:
        raise ConfigError(
            "sweep: this config has no [sweep] section (a sweep needs [[sweep.axes]]; see sweeps/sweep_*.toml)"
        )
    design = make_design(cfg.sweep, spec.model.channels, spec.law_params)
    tables = point_tables(spec, design.axes, design.values)
    seeds = point_seeds(spec.seed, design.n_points, cfg.sweep.common_random_numbers)
    layout = layout_for(design.n_points * cfg.mc.samples, cfg.mc.chunk_size)
    return SweepPlan(spec, design, tables, seeds, layout)


def chunk_request(plan: SweepPlan, variant: str) -> tuple:
    """What `compile_chunk` needs for one variant's chunk function: (key, build, example args)."""
    return (
        plan.structure_key(variant),
        lambda on_trace: row_program(plan.spec, variant, plan.in_axes, on_trace),
        plan.arguments(plan.layout.call([0])),
    )


def chunk_function(plan: SweepPlan, variant: str):
    """The compiled chunk function of one variant, shared by sweeps of the same structure: (entry, built now?)."""
    return compile_chunk(*chunk_request(plan, variant))


def run_sweep(
    plan: SweepPlan, out_dir=None, progress: bool | None = None, max_chunks: int | None = None, overwrite: bool = False
) -> RunStats:
    """Run (or resume) a sweep; returns what the runner did (``.path`` is ``sweep.h5``).

    out_dir: output folder (default ``results/<run.name>``): ``sweep.h5`` and the journal
    ``sweep.chunks/``; max_chunks: stop after this many chunks (trial runs, tests); overwrite:
    replace results of another config in that folder (else they are refused).
    """
    spec = plan.spec
    with run_folder(output_folder(spec, out_dir), "sweep.h5", spec.config.json, overwrite) as out:
        journal = ChunkJournal(out / "sweep.chunks", plan.journal_json(), layout_record(plan.layout), overwrite)
        prov = provenance(spec.seed)
        channels = ChannelInfo.of(spec.model)
        variants = [v.name for v in spec.variants]

        def assemble(chunks, schema):
            return write_sweep_file(
                out / "sweep.h5",
                spec.config,
                prov,
                channels,
                plan.design,
                plan.tables,
                plan.n_samples,
                plan.layout.chunk_size,
                schema,
                chunks,
            )

        def schema_of():
            fn = row_function(spec, variants[0], plan.in_axes)
            return schema_by_tracing(fn, plan.arguments(plan.layout.call([0])))

        return run_journaled(
            journal,
            plan.layout,
            lambda: compile_chunks({v: chunk_request(plan, v) for v in variants}),
            plan.arguments,
            assemble,
            schema_of,
            spec.n_steps,
            Progress(f"sweep {spec.name}", "point", plan.n_samples, progress),
            max_chunks=max_chunks,
        )
