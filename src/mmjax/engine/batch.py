"""The batch runner's loop: the chunks of a layout through the compiled chunk functions, journaled,
assembled atomically.

Monte Carlo runs, sweeps, tuning's validation and the box designs all go through here. A job
describes its batch as rows (samples, (point, sample) pairs, or box points) evaluated by a row
function (`mmjax.engine.rows`), lays them out in chunks (`mmjax.engine.chunks`), compiles the
function for the chunk shape (`mmjax.engine.compiled`), and the loop does the rest:

- **One chunk per device** (`run_call`): a call runs one chunk on each local device, in
  `ChunkLayout.pieces` calls when the chunk is large and the rows long.
- **Journal and assembly** (`run_journaled`): each finished chunk goes to the `ChunkJournal`; the
  results file is assembled from the journal in a ``finally`` (also after Ctrl-C) by the job's store
  writer, atomically (`assemble_journal`); `collect` keeps every row in memory instead.
- **Progress and rate** (`mmjax.engine.progress`): a bar on a terminal, log lines with rate and ETA
  otherwise; compile times logged; sample-steps per second returned (`RunStats`).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import jax
import numpy as np

from mmjax.engine.chunks import ChunkLayout
from mmjax.engine.compiled import CompiledChunk
from mmjax.engine.interrupts import interruptible, raise_if_interrupted
from mmjax.engine.journal import ChunkJournal
from mmjax.engine.progress import ProgressReport

log = logging.getLogger("mmjax")


def run_call(functions: dict[str, CompiledChunk], layout: ChunkLayout, group: Sequence[int], args_of: Callable):
    """One group (one chunk per device, in `layout.pieces` calls) through every variant:
    {c: {"<variant>/<metric>": rows, "draws/<name>": rows}} with each chunk's valid rows.

    Every variant draws the same samples, so each piece's draws are kept once (from the first variant)
    and every key gets exactly one part per piece, in piece order. `args_of(rows)` gives the functions'
    arguments: one tuple for every variant, or a dict {variant: tuple} (variants of their own parameters).
    """
    pieces: dict[int, dict[str, list]] = {c: {} for c in group}
    for p in range(layout.pieces):
        args = args_of(layout.call(group, p))
        parts = {}
        for i, (v, f) in enumerate(functions.items()):
            metrics, draws = jax.block_until_ready(f.fn(*(args[v] if isinstance(args, dict) else args)))
            parts.update({f"{v}/{k}": np.asarray(x) for k, x in metrics.items()})
            if i == 0:
                parts.update({f"draws/{k}": np.asarray(x) for k, x in draws.items()})
        for j, c in enumerate(group):
            lo = j * layout.piece_rows
            for k, x in parts.items():
                pieces[c].setdefault(k, []).append(x[lo : lo + layout.piece_rows])
    return {c: {k: np.concatenate(xs)[: layout.n_valid(c)] for k, xs in parts.items()} for c, parts in pieces.items()}


def group_of(arrays: dict, group: str) -> dict:
    """The entries of `arrays` keyed ``"<group>/<name>"`` (a variant's metrics, ``draws``), by ``name``."""
    prefix = f"{group}/"
    return {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}


def collect(functions: dict[str, CompiledChunk], layout: ChunkLayout, args_of: Callable) -> dict[str, np.ndarray]:
    """Every row of a layout, in memory (no journal): {"<variant>/<metric>": (n_rows, ...), "draws/...": ...}."""
    parts: dict[str, list] = {}
    for group in layout.groups(range(layout.n_chunks)):
        for _, arrays in sorted(run_call(functions, layout, group, args_of).items()):
            for k, x in arrays.items():
                parts.setdefault(k, []).append(x)
    return {k: np.concatenate(v) for k, v in parts.items()}


@dataclasses.dataclass
class Progress:
    """What the bar shows: `desc`, counted in units of `rows_per_unit` rows (e.g. points of a sweep)."""

    desc: str
    unit: str = "sample"
    rows_per_unit: int = 1
    enabled: bool | None = None  # None: only on a terminal


@dataclasses.dataclass
class RunStats:
    """What a journaled run did in this process: the results file, whether it is complete, chunks run,
    compile and run seconds, sample-steps/s, how often each variant's chunk function was traced, and
    `pending`: what is still missing when other processes of the run have chunks to finish."""

    path: Path | None = None
    complete: bool = False
    chunks_run: int = 0
    compile_seconds: float = 0.0
    run_seconds: float = 0.0
    sample_steps_per_second: float = 0.0
    traces: dict = dataclasses.field(default_factory=dict)
    pending: str = ""

    def text(self) -> str:
        return (
            f"compile {self.compile_seconds:.1f} s, run {self.run_seconds:.1f} s for {self.chunks_run} chunks "
            f"({self.sample_steps_per_second:.3g} sample-steps/s)"
        )


def run_journaled(
    journal: ChunkJournal,
    layout: ChunkLayout,
    compile_functions: Callable[[], dict[str, tuple[CompiledChunk, bool]]],
    args_of: Callable[[np.ndarray], tuple],
    assemble: Callable[[Mapping, tuple], tuple[Path, bool]],
    schema_of: Callable[[], tuple],
    n_steps: int,
    progress: Progress,
    shard: tuple[int, int] = (0, 1),
    max_chunks: int | None = None,
    stop: Callable[[int, dict], bool] | None = None,
) -> RunStats:
    """Run the chunks not yet in `journal` (those of this shard), then assemble the results file.

    compile_functions() -> {variant: (CompiledChunk, built now?)} is called only when there is
    work; args_of(rows) gives the arguments of padded row indices; assemble(chunks, schema) writes
    the results file from {c: arrays} (a mapping that reads each chunk when asked) atomically and
    returns (path, complete); schema_of() gives the row schema when nothing was compiled. The file
    is assembled also when interrupted (`assemble_journal`). Each chunk is run under its claim, so
    the shards of one run can share one journal. stop(c, arrays), if given, is called with each chunk
    just journaled, in increasing c within a call; once it returns True no further call is made (a
    sequential stopping rule, `mmjax.jobs.stopping`).
    """
    rank, world = shard
    tag = f"{rank}/{world}"
    done = journal.done()
    todo = [c for c in range(layout.n_chunks) if c % world == rank and c not in done]
    if max_chunks is not None:
        todo = todo[:max_chunks]
    functions, traces0, t_compile = {}, {}, 0.0
    if todo:
        log.info(
            f"{progress.desc}: compiling ({layout.chunk_size} rows per device, {layout.n_devices} device"
            f"{'s' if layout.n_devices > 1 else ''}) ..."
        )
        t, built = time.perf_counter(), False
        for v, (entry, new) in compile_functions().items():
            functions[v], built = entry, built or new
            traces0[v] = 0 if new else entry.traces
            log.info(
                f"{progress.desc}: {v} compiled in {entry.compile_seconds:.1f} s"
                if new
                else f"{progress.desc}: {v} already compiled in this process"
            )
        t_compile = time.perf_counter() - t if built else 0.0  # wall time: the variants compile side by side
        if len(done):
            log.info(f"{progress.desc}: resuming, {len(done)} of {layout.n_chunks} chunks already done")
    per = progress.rows_per_unit
    report = ProgressReport(
        progress.desc,
        layout.n_rows / per,
        progress.unit,
        initial=sum(layout.n_valid(c) for c in done if c < layout.n_chunks) / per,
        enabled=progress.enabled,
        rate_unit="sample-steps/s",
        rate_per_unit=per * n_steps * max(len(functions), 1),
    )
    t_run, n_run, n_calls = 0.0, 0, 0
    with interruptible():  # a Ctrl-C is acted on after the call in flight
        try:
            queue = list(todo)
            while queue:
                group = []
                while queue and len(group) < layout.n_devices:
                    c = queue.pop(0)
                    if journal.claim(c, tag):  # else done, or being run by a live process
                        group.append(c)
                if not group:
                    break
                t, stopped = time.perf_counter(), False
                try:
                    for c, arrays in sorted(run_call(functions, layout, group, args_of).items()):
                        journal.write(c, arrays)
                        stopped = stop is not None and (stop(c, arrays) or stopped)
                finally:
                    for c in group:
                        journal.release(c)
                t_run += time.perf_counter() - t
                n_run, n_calls = n_run + len(group), n_calls + 1
                report.update(sum(layout.n_valid(c) for c in group) / per, f"chunk {n_run}/{len(todo)}")
                raise_if_interrupted()  # a Ctrl-C during the call (see engine.interrupts)
                if stopped:
                    break
        finally:
            report.close()
            schema = (lambda: next(iter(functions.values())).schema) if functions else schema_of
            path, complete, pending = assemble_journal(journal, layout, assemble, schema, shard)
            if pending:
                log.info(f"{progress.desc}: this shard's chunks are done; {pending}")
    n_variants = max(len(functions), 1)
    rate = n_calls * layout.pieces * layout.call_rows * n_steps * n_variants / t_run if t_run > 0 else 0.0
    traces = {v: f.traces - traces0[v] for v, f in functions.items()}
    return RunStats(path, complete, n_run, t_compile, t_run, rate, traces, pending)


def assemble_journal(
    journal: ChunkJournal, layout: ChunkLayout, assemble: Callable, schema_of: Callable, shard: tuple[int, int] = (0, 1)
) -> tuple[Path | None, bool, str]:
    """Assemble the results file from the journal, once, under its assembly lock: (path, complete, pending).

    A complete journal is assembled unless the file already holds every chunk. An incomplete one is
    assembled too (a partial file, as a one-process run interrupted or a shard in its own folder
    leaves) unless other shards share the journal: then the process that finishes the last chunk
    assembles it, and `pending` says what is missing (path None unless an earlier file is there).
    """
    rank, world = shard
    with journal.assembly(f"{rank}/{world}"):
        done = {c for c in journal.done() if c < layout.n_chunks}
        complete = len(done) == layout.n_chunks
        marker = journal.assembled()
        if marker is not None and marker["path"].exists() and marker["chunks"] == len(done):
            return marker["path"], complete, ""
        others = {c for c in done | set(journal.claimed()) if c % world != rank}
        if not complete and world > 1 and others:
            missing = journal.missing_text(sorted(set(range(layout.n_chunks)) - done))
            path = marker["path"] if marker is not None and marker["path"].exists() else None
            return (
                path,
                False,
                (
                    f"{missing} are still to run in other processes; the one that finishes last "
                    f"writes the results file, or run `mmjax assemble {journal.root.parent}`"
                ),
            )
        path, complete = assemble(journal.chunks(layout.n_valid), schema_of())
        journal.mark_assembled(path, len(done))
        return path, complete, ""


def schema_by_tracing(fn: Callable, example_args: Sequence) -> tuple:
    """Row schema of a jitted row function without compiling it (`jax.eval_shape`)."""
    out = jax.eval_shape(fn, *example_args)
    return tuple({k: (v.shape[1:], np.dtype(v.dtype)) for k, v in part.items()} for part in out)
