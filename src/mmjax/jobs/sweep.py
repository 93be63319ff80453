"""The sweep job: a design over gains and uncertainty scales, each point a Monte Carlo batch.

All (point, sample) pairs of a sweep are laid out point-major, row r being
sample r % N of point r // N, and cut into fixed-size chunks of
``mc.chunk_size`` rows (the last one padded). Gains and uncertainty scales
are traced inputs (per row: the uncertainty scales, the seeds and the gains
that vary between points; once: the gains all points share), so one
compiled function serves every chunk of every sweep of the same structure,
whatever its points or its size: one compilation per observer variant for
the whole sweep.

Sample i of point p draws from ``fold_in(key(seed_p), i)`` with
``seed_p = run.seed`` for every point (common random numbers, the default:
differences between points are not sampling noise) or, with
``sweep.common_random_numbers = false``, a per-point seed derived from
``fold_in(key(run.seed), p)``. A point whose gains and scales equal the
config's gives exactly the per-sample metrics of ``mmjax mc``.

Chunks go to a `mmjax.journal.ChunkJournal` (``sweep.chunks/``) and the
results file ``sweep.h5`` is assembled from it atomically
(`mmjax.sweep_results`): interrupted runs resume, a changed config is refused.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.engine.build import build_system
from mmjax.config.validation import apply_overrides, to_json, validate
from mmjax.core.gains import GAIN_NAMES, Gains
from mmjax.engine.journal import ChunkJournal
from mmjax.jobs.montecarlo import McPlan, draw_samples, make_plan
from mmjax.provenance import provenance
from mmjax.core.rollout import rollout
from mmjax.jobs.sweep_design import SweepDesign, make_design, point_tables, stability_margin
from mmjax.uncertainty import SCALE_NAMES, UncertaintyScales


@dataclasses.dataclass
class SweepPlan:
    """Everything static about a sweep: the Monte Carlo plan, the design and its per-point tables.

    gains[name]: (P, n) gains of every point; scales[name]: (P,) uncertainty scales;
    seeds: (P,) int64 sample seeds; margin: (P,) min over channels of h (c1 + k) − 1/4.
    """

    cfg: dict
    mc: McPlan
    design: SweepDesign
    gains: dict
    scales: dict
    seeds: np.ndarray
    margin: np.ndarray

    @property
    def n_points(self) -> int:
        return self.design.n_points

    @property
    def n_samples(self) -> int:
        return self.mc.n_samples

    @property
    def chunk_size(self) -> int:
        return self.mc.chunk_size

    @property
    def n_rows(self) -> int:
        return self.n_points * self.n_samples

    @property
    def n_chunks(self) -> int:
        return -(-self.n_rows // self.chunk_size)

    @property
    def batched(self) -> frozenset:
        """The gains that differ between points: only these are per-row inputs.

        Gains every point shares stay unbatched, so XLA computes what depends
        on them once per step for the whole chunk, as in a Monte Carlo run
        (per-row gains cost ~10 % of the throughput); which gains vary is part
        of the structure. Uncertainty scales and seeds are always per row (they
        only enter the draws: no measurable cost).
        """
        return frozenset(g for g in GAIN_NAMES if np.any(self.gains[g] != self.gains[g][:1]))

    @property
    def stable(self) -> np.ndarray:
        """(P,) bool: h (c1 + k) > 1/4 on every channel."""
        return self.margin > 0

    def chunk_rows(self, c: int) -> int:
        return min(self.chunk_size, self.n_rows - c * self.chunk_size)

    def chunk_args(self, c: int):
        """(sample indices (B,), seeds (B,), Gains (B, n), UncertaintyScales (B,)) of chunk c.

        Padding rows repeat the last row; their results are dropped.
        """
        rows = np.minimum(c * self.chunk_size + np.arange(self.chunk_size), self.n_rows - 1)
        return rows_args(self, rows)


def rows_args(plan: SweepPlan, rows: np.ndarray):
    """Chunk arguments of rows `rows`: per-row samples, seeds, scales and varying gains; shared gains once."""
    point, sample = np.divmod(rows, plan.n_samples)
    varying = plan.batched
    gains = Gains(**{g: jnp.asarray(plan.gains[g][point] if g in varying else plan.gains[g][0]) for g in GAIN_NAMES})
    scales = UncertaintyScales(**{s: jnp.asarray(plan.scales[s][point]) for s in SCALE_NAMES})
    return (jnp.asarray(sample, jnp.int32), jnp.asarray(plan.seeds[point], jnp.int64), gains, scales)


def in_axes(plan: SweepPlan):
    """vmap axes of the chunk arguments: 0 for per-row arrays, None for the gains all points share."""
    return (0, 0, Gains(**{g: 0 if g in plan.batched else None for g in GAIN_NAMES}), 0)


def point_seeds(seed: int, n_points: int, common: bool) -> np.ndarray:
    """(P,) int64 seeds: `seed` everywhere (common random numbers) or one derived per point."""
    if common:
        return np.full(n_points, seed, np.int64)
    root = jax.random.key(seed)
    derive = jax.vmap(lambda p: jax.random.randint(jax.random.fold_in(root, p), (), 0, 2**31 - 1, jnp.int64))
    return np.asarray(derive(jnp.arange(n_points)), np.int64)


def make_sweep_plan(cfg: dict) -> SweepPlan:
    """From a validated config with a ``[sweep]`` section."""
    if not cfg.get("sweep"):
        raise ValueError("this config has no [sweep] section (see sweeps/*.toml and `mmjax.sweep_design`)")
    mc = make_plan(cfg)
    design = make_design(cfg)
    gains, scales = point_tables(cfg, design.axes, design.values)
    seeds = point_seeds(cfg["run"]["seed"], design.n_points, cfg["sweep"]["common_random_numbers"])
    return SweepPlan(cfg, mc, design, gains, scales, seeds, stability_margin(gains))


def sweep_chunk_function(plan: SweepPlan, variant: str, on_trace: Callable[[], None] | None = None):
    """jitted ``f(samples, seeds, gains, scales) -> (metrics, draws)``, vmapped over the rows.

    Every argument is traced (samples, seeds, uncertainty scales and the gains
    that vary between points come per row, the shared gains once, see
    `SweepPlan.batched`), so the compiled function depends only on the config's
    structure, which gains vary and the chunk size: never on the points. `on_trace` is called each time JAX traces
    the function (a Python side effect: it runs at trace time only), which
    lets a test count traces.
    """
    system = build_system(plan.cfg, observer=variant)
    mc = plan.mc

    def one(i, seed, gains, scales):
        scenarios, draws = draw_samples(mc, i[None], scales, seed)
        scenario, draws = jax.tree.map(lambda x: x[0], (scenarios, draws))
        return rollout(system, scenario, gains).metrics, draws

    def run(samples, seeds, gains, scales):
        if on_trace is not None:
            on_trace()
        return jax.vmap(one, in_axes=axes)(samples, seeds, gains, scales)

    axes = in_axes(plan)
    devices = jax.local_devices()
    if len(devices) > 1:
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        mesh = Mesh(np.array(devices), ("row",))
        by_row, shared = NamedSharding(mesh, PartitionSpec("row")), NamedSharding(mesh, PartitionSpec())
        shardings = jax.tree.map(lambda a: shared if a is None else by_row, axes, is_leaf=lambda a: a is None)
        return jax.jit(run, in_shardings=shardings, out_shardings=by_row)
    return jax.jit(run)


def _structure_key(plan: SweepPlan, variant: str) -> tuple:
    """What a compiled chunk function depends on: the config but the sweep design, names and counts,
    and which gains vary between points."""
    cfg = {**plan.cfg, "sweep": None, "run": {"seed": plan.cfg["run"]["seed"]}, "mc": None}
    return to_json(cfg), variant, plan.chunk_size, tuple(sorted(plan.batched)), jax.local_device_count()


@dataclasses.dataclass
class ChunkFunction:
    """A jitted chunk function (see `sweep_chunk_function`) and what it cost.

    traces: how many times JAX has traced `fn` (counted by a Python side effect
    at trace time: a retrace after the first chunk would show here);
    compile_seconds: time of its ahead-of-time lowering and compilation, which
    fills the jit cache that every chunk call then hits.
    """

    fn: Callable
    traces: int = 0
    compile_seconds: float = 0.0
    schema: tuple = ()  # ({metric: (shape, dtype)}, {draw: (shape, dtype)}) of one row


class _ChunkFunctions:
    """The last few chunk functions, by structure: sweeps of the same structure share one compilation."""

    def __init__(self, size: int = 8):
        self.size = size
        self.items: OrderedDict = OrderedDict()

    def get(self, key):
        if key in self.items:
            self.items.move_to_end(key)
        return self.items.get(key)

    def put(self, key, value):
        self.items[key] = value
        while len(self.items) > self.size:
            self.items.popitem(last=False)


_CHUNK_FUNCTIONS = _ChunkFunctions()


def compiled_chunk_function(plan: SweepPlan, variant: str) -> tuple[ChunkFunction, bool]:
    """The chunk function of one observer variant, compiled for the chunk shape; (function, new?).

    A sweep of the same structure (the same config but for the [sweep] design,
    the run name and the sample count, with the same gains varying between
    points) gets the function already compiled: no tracing, no compilation.
    """
    key = _structure_key(plan, variant)
    hit = _CHUNK_FUNCTIONS.get(key)
    if hit is not None:
        return hit, False
    entry = ChunkFunction(fn=None)

    def on_trace():
        entry.traces += 1

    entry.fn = sweep_chunk_function(plan, variant, on_trace)
    t = time.perf_counter()
    lowered = entry.fn.lower(*plan.chunk_args(0))
    lowered.compile()  # fills the jit cache: the chunk calls neither trace nor compile
    entry.compile_seconds = time.perf_counter() - t
    entry.schema = tuple({k: (v.shape[1:], np.dtype(v.dtype)) for k, v in part.items()} for part in lowered.out_info)
    _CHUNK_FUNCTIONS.put(key, entry)
    return entry, True


@dataclasses.dataclass
class SweepResult:
    path: Path
    complete: bool
    chunks_run: int
    compile_seconds: float
    run_seconds: float
    sample_steps_per_second: float
    traces: dict  # variant -> times its chunk function was traced during this run (1 if compiled here, else 0)
    figures: list


def resolve_sweep_config(raw: dict, samples: int | None = None, overrides=None) -> dict:
    """Apply ``--set`` overrides and ``--samples`` (samples per point), validate."""
    raw = apply_overrides(raw, overrides)
    if samples is not None:
        raw.setdefault("mc", {})["samples"] = samples
    cfg = validate(raw)
    if not cfg["sweep"]:
        from mmjax.config.validation import ConfigError

        raise ConfigError("sweep: this config has no [sweep] section (a sweep needs [[sweep.axes]]; "
                          "see sweeps/sweep_*.toml)")  # fmt: skip
    return cfg


def journal_json(plan: SweepPlan) -> str:
    """What the chunk journal belongs to: the config and the design points it resolves to."""
    design = plan.design.values.tolist()
    return json.dumps({"config": to_json(plan.cfg), "design": design, "seeds": plan.seeds.tolist()})


def run_sweep(
    cfg: dict,
    out_dir=None,
    progress: bool | None = None,
    report: bool = True,
    max_chunks: int | None = None,
) -> SweepResult:
    """Run (or resume) a sweep.

    Args:
        cfg: validated config with a ``[sweep]`` section (see `resolve_sweep_config`).
        out_dir: output folder (default ``results/<run.name>``): ``sweep.h5``, the
            journal ``sweep.chunks/`` and the report figures.
        progress: progress bar over points and chunks (None: only on a terminal).
        report: draw heatmaps and line plots when the sweep is complete.
        max_chunks: stop after this many chunks (trial runs, tests).
    """
    from tqdm import tqdm

    from mmjax.store.sweep import assemble_sweep_file

    out = Path(out_dir) if out_dir is not None else Path("results") / cfg["run"]["name"]
    plan = make_sweep_plan(cfg)
    journal = ChunkJournal(out / "sweep.chunks", journal_json(plan))
    prov = provenance(plan.mc.seed)
    variants = cfg["mc"]["observers"]
    todo = [c for c in range(plan.n_chunks) if c not in journal.done()]
    if max_chunks is not None:
        todo = todo[:max_chunks]

    fns, traces0, t_compile = {}, {}, 0.0
    if todo:
        for v in variants:
            fns[v], new = compiled_chunk_function(plan, v)
            traces0[v] = 0 if new else fns[v].traces
            t_compile += fns[v].compile_seconds if new else 0.0
    n = plan.n_samples
    bar = tqdm(
        total=plan.n_points,
        initial=sum(plan.chunk_rows(c) for c in journal.done() if c < plan.n_chunks) / n,
        desc=f"sweep {cfg['run']['name']}",
        unit="point",
        bar_format="{l_bar}{bar}| {n:.1f}/{total} points [{elapsed}<{remaining}]{postfix}",
        disable=(not sys.stderr.isatty()) if progress is None else not progress,
    )
    t_run = 0.0
    try:
        for j, c in enumerate(todo):
            t = time.perf_counter()
            args = plan.chunk_args(c)
            rows = plan.chunk_rows(c)
            arrays = {}
            for v in variants:
                metrics, draws = jax.block_until_ready(fns[v].fn(*args))
                arrays.update({f"{v}/{k}": np.asarray(x)[:rows] for k, x in metrics.items()})
            arrays.update({f"draws/{k}": np.asarray(x)[:rows] for k, x in draws.items()})
            journal.write(c, arrays)
            t_run += time.perf_counter() - t
            bar.set_postfix_str(f"chunk {j + 1}/{len(todo)}")
            bar.update(rows / n)
    finally:
        bar.close()
        # assemble what is there, also when interrupted (Ctrl-C): the file is replaced atomically
        schema = next(iter(fns.values())).schema if fns else None
        path, complete = assemble_sweep_file(out / "sweep.h5", plan, journal, prov, schema)
    n_steps = round(cfg["simulation"]["horizon"] / cfg["simulation"]["dt"])
    padded = len(todo) * plan.chunk_size  # padded rows count, as in `mmjax.mc`
    rate = padded * n_steps * len(variants) / t_run if t_run > 0 else 0.0
    traces = {v: fns[v].traces - traces0[v] if v in fns else 0 for v in variants}
    figures = []
    if report and complete:
        from mmjax.reports.sweep import report_sweep

        figures = report_sweep(path, out)
    return SweepResult(path, complete, len(todo), t_compile, t_run, rate, traces, figures)


def run_sweep_from_raw(raw: dict, samples=None, overrides=None, **kw) -> SweepResult:
    return run_sweep(resolve_sweep_config(raw, samples, overrides), **kw)
