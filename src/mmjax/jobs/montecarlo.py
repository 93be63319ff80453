"""The Monte Carlo job: thousands of perturbed plants and disturbances, chunked, resumable.

A run of N samples is cut into fixed-size chunks (the last one padded), so
it compiles exactly once per observer variant, whatever N. Each chunk is
`vmap`ped over samples (sharded over the local devices when there are
several), its per-sample metrics and draws are written to the chunk journal
(`mmjax.journal`), and the results file ``mc.h5`` is assembled from the
journal atomically. Rerunning the same command resumes; ``--shard R/W``
lets W processes split the chunks and `merge` joins their files.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.engine.build import build_gains, build_scenario, build_system
from mmjax.config.validation import apply_overrides, to_json, validate
from mmjax.engine.journal import ChunkJournal
from mmjax.core.models import get_model
from mmjax.provenance import provenance
from mmjax.core.rollout import Scenario, rollout
from mmjax.uncertainty import UncertaintyScales, sample_scenario


@dataclasses.dataclass
class McPlan:
    """Everything static about a Monte Carlo run."""

    cfg: dict
    model: object
    base: Scenario
    gains: object
    n_samples: int
    chunk_size: int
    seed: int

    @property
    def n_chunks(self) -> int:
        return -(-self.n_samples // self.chunk_size)

    def chunk_indices(self, c: int) -> np.ndarray:
        return (c * self.chunk_size + np.arange(self.chunk_size)).astype(np.int32)

    def chunk_rows(self, c: int) -> int:
        return min(self.chunk_size, self.n_samples - c * self.chunk_size)


def make_plan(cfg: dict) -> McPlan:
    """From a validated config; the chunk size is rounded up to a multiple of the device count."""
    n_dev = jax.local_device_count()
    chunk = cfg["mc"]["chunk_size"]
    chunk = -(-chunk // n_dev) * n_dev
    return McPlan(
        cfg=cfg,
        model=get_model(cfg["model"]["name"]),
        base=build_scenario(cfg),
        gains=build_gains(cfg),
        n_samples=cfg["mc"]["samples"],
        chunk_size=chunk,
        seed=cfg["run"]["seed"],
    )


def _sampler(plan: McPlan, scales=None, seed=None):
    """``one(i) -> (scenario, draws)`` for sample index i: fold_in(key(seed), i)."""
    root = jax.random.key(plan.seed if seed is None else seed)
    tau_max = jnp.asarray(plan.cfg["simulation"]["tau_max"], jnp.float64)

    def one(i):
        key = jax.random.fold_in(root, i)
        return sample_scenario(plan.cfg["uncertainty"], plan.base, plan.model, tau_max, key, scales)

    return one


def draw_samples(plan: McPlan, indices, scales: UncertaintyScales | None = None, seed=None):
    """Scenarios and draws of samples `indices` (int32 (B,)), every leaf batched.

    scales: traced uncertainty multipliers (default all 1); seed: traced or static
    seed (default the run's), e.g. for fresh samples per sweep point.
    """
    return jax.vmap(_sampler(plan, scales, seed))(indices)


def batch_metrics(plan: McPlan, system, indices, gains, scales=None, seed=None):
    """Per-sample metrics and draws of samples `indices` (int32 (B,)).

    Each sample is drawn inside the vmapped function, so what all samples share
    (nominal model, reference, the configured disturbance) stays unbatched and
    is computed once per time step for the whole batch, not once per sample.
    """
    one = _sampler(plan, scales, seed)

    def run(i):
        scenario, draws = one(i)
        return rollout(system, scenario, gains).metrics, draws

    return jax.vmap(run)(indices)


def chunk_function(plan: McPlan, variant: str):
    """jitted ``f(indices, gains) -> (metrics, draws)`` for one observer variant.

    Gains are an argument (traced), so the same compiled function serves any
    gains; with several local devices the sample axis is sharded across them.
    """
    system = build_system(plan.cfg, observer=variant)

    def run(indices, gains):
        return batch_metrics(plan, system, indices, gains)

    devices = jax.local_devices()
    if len(devices) > 1:
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        mesh = Mesh(np.array(devices), ("sample",))
        by_sample = NamedSharding(mesh, PartitionSpec("sample"))
        replicated = NamedSharding(mesh, PartitionSpec())
        return jax.jit(run, in_shardings=(by_sample, replicated), out_shardings=by_sample)
    return jax.jit(run)


@dataclasses.dataclass
class McResult:
    path: Path
    complete: bool
    chunks_run: int
    compile_seconds: float
    run_seconds: float
    sample_steps_per_second: float
    figures: list


def resolve_mc_config(raw: dict, samples: int | None = None, overrides=None) -> dict:
    raw = apply_overrides(raw, overrides)
    if samples is not None:
        raw.setdefault("mc", {})["samples"] = samples
    return validate(raw)


def run_mc(
    cfg: dict,
    out_dir=None,
    shard: tuple[int, int] = (0, 1),
    progress: bool | None = None,
    report: bool = True,
    max_chunks: int | None = None,
) -> McResult:
    """Run (or resume) a Monte Carlo job.

    Args:
        cfg: validated config (see `resolve_mc_config`).
        out_dir: output folder (default ``results/<run.name>``); holds ``mc.h5``,
            the chunk journal ``mc.chunks/`` and the report figures.
        shard: (rank, world): this process runs the chunks c with c % world == rank.
        progress: progress bar (None: only on a terminal).
        report: draw histograms and tables when the run is complete.
        max_chunks: stop after this many chunks (for tests and trial runs).
    """
    from tqdm import tqdm

    from mmjax.store.montecarlo import assemble_mc_file

    out = Path(out_dir) if out_dir is not None else Path("results") / cfg["run"]["name"]
    rank, world = shard
    if not (0 <= rank < world):
        raise ValueError(f"--shard: rank must be in [0, world), got {rank}/{world}")
    plan = make_plan(cfg)
    config_json = to_json(cfg)
    journal = ChunkJournal(out / "mc.chunks", config_json)
    prov = provenance(plan.seed)
    variants = cfg["mc"]["observers"]
    todo = [c for c in range(plan.n_chunks) if c % world == rank and c not in journal.done()]
    if max_chunks is not None:
        todo = todo[:max_chunks]

    t_compile = 0.0
    fns = {}
    if todo:
        probe = jnp.asarray(plan.chunk_indices(0))
        for v in variants:
            t = time.perf_counter()
            fns[v] = chunk_function(plan, v).lower(probe, plan.gains).compile()
            t_compile += time.perf_counter() - t
    t_run = 0.0
    bar = tqdm(
        todo,
        desc=f"mc {cfg['run']['name']}",
        unit="chunk",
        disable=(not sys.stderr.isatty()) if progress is None else not progress,
    )
    try:
        for c in bar:
            t = time.perf_counter()
            idx = jnp.asarray(plan.chunk_indices(c))
            rows = plan.chunk_rows(c)
            arrays = {}
            for v in variants:
                metrics, draws = jax.block_until_ready(fns[v](idx, plan.gains))
                arrays.update({f"{v}/{k}": np.asarray(x)[:rows] for k, x in metrics.items()})
            arrays.update({f"draws/{k}": np.asarray(x)[:rows] for k, x in draws.items()})
            journal.write(c, arrays)
            t_run += time.perf_counter() - t
    finally:
        bar.close()
        # assemble what is there, also when interrupted (Ctrl-C): the file is replaced atomically
        path, complete = assemble_mc_file(out / "mc.h5", plan, journal, prov)
    n_steps = round(cfg["simulation"]["horizon"] / cfg["simulation"]["dt"])
    rate = len(todo) * plan.chunk_size * n_steps * len(variants) / t_run if t_run > 0 else 0.0
    figures = []
    if report and complete:
        from mmjax.store.montecarlo import report_mc

        figures = report_mc(path, out)
    return McResult(path, complete, len(todo), t_compile, t_run, rate, figures)


def run_mc_from_raw(raw: dict, samples=None, overrides=None, **kw) -> McResult:
    return run_mc(resolve_mc_config(raw, samples, overrides), **kw)


def replay_sample(path, sample: int, variant: str | None = None, out_dir=None, figures: bool = True):
    """Re-simulate sample `sample` of a results file with full trajectories.

    Returns (trajectory dict, metrics dict, stored metrics dict, figure paths);
    the recomputed metrics equal the stored ones (same draw, same compiled step).
    """
    from mmjax.store.montecarlo import read_mc

    data = read_mc(path)
    cfg = data.cfg
    n = int(data.attrs["n_samples"])
    if not 0 <= sample < n:
        raise ValueError(f"--sample: must be in [0, {n}), got {sample}")
    variant = variant or cfg["mc"]["observers"][0]
    if variant not in cfg["mc"]["observers"]:
        raise ValueError(f"--variant: {variant!r} not in this run; allowed: {cfg['mc']['observers']}")
    plan = make_plan(cfg)
    system = build_system(cfg, observer=variant)
    every = cfg["output"]["record_every"]

    def run(i, gains):
        scenarios, _ = draw_samples(plan, i[None])
        s = jax.tree.map(lambda x: x[0], scenarios)
        return rollout(system, s, gains, record_every=every)

    r = jax.jit(run)(jnp.int32(sample), plan.gains)
    traj = {k: np.asarray(v) for k, v in r.trajectory.items()}
    metrics = {k: np.asarray(v) for k, v in r.metrics.items()}
    stored = {k: v[sample] for k, v in data.metrics[variant].items()}
    figs = []
    if figures:
        from mmjax.reports.simulation import simulation_figures

        out = Path(out_dir) if out_dir is not None else Path(path).parent / f"replay_{variant}_{sample}"
        out.mkdir(parents=True, exist_ok=True)
        figs = simulation_figures({variant: traj}, plan.model, out)
    return traj, metrics, stored, figs
