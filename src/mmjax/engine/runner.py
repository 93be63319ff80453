"""The one batch runner: rows in fixed chunks, sharded over the local devices, journaled, assembled atomically.

Monte Carlo runs, sweeps and tuning's validation all go through here. A job
describes its batch as rows (samples, or (point, sample) pairs) evaluated by
`row_function` — draw the sample, roll it out, keep its metrics and draws —
and the runner does the rest:

- **Fixed chunks** (`ChunkLayout`): ``chunk_size`` rows each, the last one
  padded, so a run compiles once per observer variant whatever its size. The
  layout does not depend on the device count, so a run resumed on another
  machine puts every chunk where it belongs.
- **One chunk per device** (`sharded_jit`): a call runs one chunk on each local
  device (the row axis split over them), so every device runs the same
  program of ``chunk_size`` rows whatever the device count, and a sample's
  result is bitwise the same on 1, 2 or 16 devices.
- **Compiled once** (`compile_chunk`): per structure key, in a small cache, so
  sweeps of the same structure in one process share their compilation; the
  traced program is kept on disk too (`mmjax.engine.programs`), so another
  process of the same structure (a rerun, a shard worker) neither traces nor
  compiles it.
- **Journal and assembly** (`run_journaled`): each finished chunk goes to the
  `ChunkJournal`; the results file is assembled from the journal in a
  ``finally`` (also after Ctrl-C) by the job's store writer, atomically.
- **One run per folder** (`run_folder`): the output folder checked writable, locked for the run,
  results of another config there refused unless ``overwrite``.
- **Progress and rate** (`mmjax.engine.progress`): a bar on a terminal, log lines with rate and ETA
  otherwise; compile times logged; sample-steps per second returned.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jax
import numpy as np

from mmjax.core.rollout import rollout
from mmjax.engine.interrupts import interruptible, raise_if_interrupted
from mmjax.engine.journal import ChunkJournal
from mmjax.engine.lock import folder_lock, refuse_if_locked
from mmjax.engine.programs import lower_cached
from mmjax.engine.progress import ProgressReport
from mmjax.engine.sampling import UncertaintyScales, sampler
from mmjax.engine.spec import RunSpec
from mmjax.store.files import prepare_output, refuse_other_config

log = logging.getLogger("mmjax")

# vmap axes of a row function's arguments (samples, seeds, gains, scales): a Monte Carlo
# run has per-row samples and shares the seed, gains and scales
MC_AXES = (0, None, None, None)


# ----------------------------------------------------------------------------- row functions


def row_function(spec: RunSpec, variant: str, in_axes=MC_AXES, on_trace: Callable[[], None] | None = None):
    """Sharded, jitted ``f(samples, seeds, gains, scales) -> (metrics, draws)``, vmapped over rows
    (`row_program`, jitted by `sharded_jit`)."""
    return sharded_jit(*row_program(spec, variant, in_axes, on_trace))


def row_program(spec: RunSpec, variant: str, in_axes=MC_AXES, on_trace: Callable[[], None] | None = None):
    """``(f, in_axes)``: the row function ``f(samples, seeds, gains, scales) -> (metrics, draws)``, not jitted.

    Row r draws sample ``samples[r]`` from ``fold_in(key(seeds[r]), samples[r])`` with the
    uncertainty scaled by ``scales[r]`` and runs it with ``gains[r]`` under observer `variant`.
    `in_axes` says which arguments are per row (0) and which are shared (None), leaf by leaf:
    what all rows share stays unbatched, so XLA computes it once per step for the whole chunk.
    `on_trace` runs each time JAX traces the function (a Python side effect: trace time only).
    """
    system = spec.system(variant=variant)

    def one(sample, seed, gains, scales):
        scenario, draws = sampler(spec, scales, seed)(sample)
        return rollout(system, scenario, gains).metrics, draws

    def run(samples, seeds, gains, scales):
        if on_trace is not None:
            on_trace()
        return jax.vmap(one, in_axes=in_axes)(samples, seeds, gains, scales)

    return run, in_axes


def mc_arguments(spec: RunSpec, samples: np.ndarray, gains=None, variant: str | None = None) -> tuple:
    """Arguments of a Monte Carlo row function for sample indices `samples` (B,): law parameters `gains`,
    else those of `variant`, else the configured ones."""
    if gains is None:
        gains = spec.params if variant is None else spec.variant(variant).params
    return (jax.numpy.asarray(samples, jax.numpy.int32), np.int64(spec.seed), gains, UncertaintyScales())


def sharded_jit(fn: Callable, in_axes) -> Callable:
    """`jax.jit` with the row axis (in_axes 0) split over the local devices, shared (None) leaves replicated."""
    return jax.jit(fn, **row_shardings(in_axes))


def row_shardings(in_axes) -> dict:
    """``{in_shardings, out_shardings}`` of a row function on the local devices (`in_axes` a tree prefix of
    its arguments: rows split over the devices where 0, replicated where None); {} on one device."""
    devices = jax.local_devices()
    if len(devices) == 1:
        return {}
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.array(devices), ("row",))
    by_row, shared = NamedSharding(mesh, PartitionSpec("row")), NamedSharding(mesh, PartitionSpec())
    shardings = jax.tree.map(lambda a: shared if a is None else by_row, in_axes, is_leaf=lambda a: a is None)
    return {"in_shardings": shardings, "out_shardings": by_row}


# ----------------------------------------------------------------------------- chunks

PIECE_ROWS = 128  # rows per device in one call (see ChunkLayout)
PIECE_MIN_STEPS = 1000  # at 0.1 s (100 steps) pieces ran 20 % slower, at 4 s 3–7 % faster


@dataclasses.dataclass(frozen=True)
class ChunkLayout:
    """n_rows rows in chunks of chunk_size (the results file's layout, a journal entry each); a group
    of n_devices chunks, one per device, runs as `pieces` calls of `call_rows` rows (PIECE_ROWS per
    device when chunk_size is a larger multiple of it and rows run at least PIECE_MIN_STEPS steps:
    the step's intermediates of 128 rows stay in cache, 10–20 % faster than 256 at once in
    benchmarks/bench_mc.py; at short horizons the calls' fixed costs would outweigh it)."""

    n_rows: int
    chunk_size: int
    n_devices: int = 1
    n_steps: int = 0  # time steps per row: in pieces only from PIECE_MIN_STEPS on (0: never)

    @property
    def pieces(self) -> int:
        whole = self.chunk_size % PIECE_ROWS == 0 and self.chunk_size > PIECE_ROWS
        return self.chunk_size // PIECE_ROWS if whole and self.n_steps >= PIECE_MIN_STEPS else 1

    @property
    def piece_rows(self) -> int:
        """Rows of one chunk in one call."""
        return self.chunk_size // self.pieces

    @property
    def n_chunks(self) -> int:
        return -(-self.n_rows // self.chunk_size)

    @property
    def call_rows(self) -> int:
        """Rows of one call (the compiled function's batch): a piece of each device's chunk."""
        return self.piece_rows * self.n_devices

    def n_valid(self, c: int) -> int:
        """Rows of chunk c that hold results (the last chunk may be short)."""
        return min(self.chunk_size, self.n_rows - c * self.chunk_size)

    def rows(self, c: int) -> np.ndarray:
        """(chunk_size,) row indices of chunk c; padding repeats its last row."""
        last = c * self.chunk_size + self.n_valid(c) - 1
        return np.minimum(c * self.chunk_size + np.arange(self.chunk_size), last).astype(np.int64)

    def groups(self, chunks: Sequence[int]) -> list[list[int]]:
        """`chunks` in calls of n_devices (the last call may hold fewer)."""
        chunks = list(chunks)
        return [chunks[i : i + self.n_devices] for i in range(0, len(chunks), self.n_devices)]

    def call(self, group: Sequence[int], piece: int = 0) -> np.ndarray:
        """(call_rows,) row indices of call `piece` of a group: that piece of each of the group's chunks,
        one per device, the last chunk repeated to fill."""
        filled = list(group) + [group[-1]] * (self.n_devices - len(group))
        lo = piece * self.piece_rows
        return np.concatenate([self.rows(c)[lo : lo + self.piece_rows] for c in filled])


def layout_record(layout: ChunkLayout) -> dict:
    """What a journal records of the layout: rows and chunk size (chunk c holds rows [c·size, (c+1)·size))."""
    return {"rows": layout.n_rows, "chunk_size": layout.chunk_size, "chunks": layout.n_chunks}


def layout_for(n_rows: int, chunk_size: int, n_steps: int = 0) -> ChunkLayout:
    """The layout of `n_rows` in chunks of `chunk_size` on this process's local devices (rows of
    `n_steps` time steps each; 0: one call per group of chunks)."""
    size = min(chunk_size, n_rows) if n_rows else chunk_size
    return ChunkLayout(n_rows, size, jax.local_device_count(), n_steps)


# ----------------------------------------------------------------------------- compiled chunk functions


@dataclasses.dataclass
class CompiledChunk:
    """A row function compiled for the chunk shape (`fn` takes the chunk's arguments; any other shape
    or structure is an error, never a retrace).

    traces: how many times JAX traced it (0 when its traced program came from the program cache,
    `mmjax.engine.programs`); compile_seconds: its lowering and compilation; schema: ({metric:
    (shape, dtype)}, {draw: (shape, dtype)}) of one row.
    """

    fn: Callable
    traces: int = 0
    compile_seconds: float = 0.0
    schema: tuple = ()


_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 8


def compile_chunk(
    key, build: Callable[[Callable[[], None]], Callable], example_args: tuple
) -> tuple[CompiledChunk, bool]:
    """The compiled function of structure `key`, from the cache or built now: (entry, built now?).

    build(on_trace) returns ``(f, in_axes)``, the row function and its axes (`row_program`); it is
    sharded over the local devices (`row_shardings`), lowered and compiled for `example_args`.
    """
    return compile_chunks({None: (key, build, example_args)})[None]


def compile_chunks(requests: dict) -> dict:
    """`compile_chunk` of several functions {name: (key, build, example_args)}: {name: (entry, built now?)}.

    Those not in the cache are traced and lowered one after the other (Python), then compiled
    at the same time in threads (XLA releases the GIL: the observer variants of a run compile
    side by side on two cores). The program cache (`mmjax.engine.programs`, keyed by `key`) makes
    a trace that any earlier process did a load, and the persistent compilation cache
    (`mmjax.runtime`) does the same for the compile.
    """
    out, todo = {}, {}
    for name, (key, build, example_args) in requests.items():
        full = (key, jax.local_device_count(), tuple(np.shape(a) for a in jax.tree.leaves(example_args)))
        if full in _CACHE:
            _CACHE.move_to_end(full)
            out[name] = (_CACHE[full], False)
            continue
        entry = CompiledChunk(fn=None)
        t = time.perf_counter()
        fn, in_axes = build(_counter(entry))
        program = "chunk" if name is None else f"chunk-{name}"  # the program file's prefix
        lowered = lower_cached(fn, example_args, full, program, **row_shardings(in_axes))
        entry.compile_seconds = time.perf_counter() - t
        entry.schema = tuple({k: (v.shape[1:], np.dtype(v.dtype)) for k, v in part.items()}
                             for part in lowered.out_info)  # fmt: skip
        todo[name] = (full, entry, lowered)

    def finish(item):
        full, entry, lowered = item
        t = time.perf_counter()
        entry.fn = lowered.compile()
        return time.perf_counter() - t

    if todo:
        with ThreadPoolExecutor(max_workers=len(todo)) as pool:
            for (name, (full, entry, _)), seconds in zip(todo.items(), pool.map(finish, todo.values()), strict=True):
                entry.compile_seconds += seconds
                _CACHE[full] = entry
                out[name] = (entry, True)
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return {name: out[name] for name in requests}


def _counter(entry: CompiledChunk) -> Callable[[], None]:
    def on_trace():
        entry.traces += 1

    return on_trace


# ----------------------------------------------------------------------------- running


def output_folder(spec: RunSpec, out_dir=None) -> Path:
    """``out_dir``, or ``results/<run.name>``."""
    return Path(out_dir) if out_dir is not None else Path("results") / spec.name


@contextlib.contextmanager
def run_folder(folder, results_file: str, config_json: str, overwrite: bool = False,
               shared: bool = False) -> Iterator[Path]:  # fmt: skip
    """The output folder of one run, checked before anything compiles and held for the run.

    It must be writable; a results file `results_file` of another config there is refused
    unless `overwrite`. A one-process run holds the folder (`folder_lock`: no other live
    process may write it); a `shared` one (a shard of a multi-process run) only checks that no
    one-process run holds it, and shares it with the other shards through per-chunk claims.
    """
    folder = prepare_output(folder)
    if shared:
        if overwrite:
            raise ValueError(f"--overwrite: not with --shard ({folder} is shared by the shards, which would delete "
                             "each other's chunks); empty the folder first, or use another --out")  # fmt: skip
        refuse_if_locked(folder)
        refuse_other_config(folder / results_file, config_json)
        yield folder
        return
    with folder_lock(folder):
        refuse_other_config(folder / results_file, config_json, overwrite)
        yield folder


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
        return (f"compile {self.compile_seconds:.1f} s, run {self.run_seconds:.1f} s for {self.chunks_run} chunks "
                f"({self.sample_steps_per_second:.3g} sample-steps/s)")  # fmt: skip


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
) -> RunStats:
    """Run the chunks not yet in `journal` (those of this shard), then assemble the results file.

    compile_functions() -> {variant: (CompiledChunk, built now?)} is called only when there is
    work; args_of(rows) gives the arguments of padded row indices; assemble(chunks, schema) writes
    the results file from {c: arrays} (a mapping that reads each chunk when asked) atomically and
    returns (path, complete); schema_of() gives the row schema when nothing was compiled. The file
    is assembled also when interrupted (`assemble_journal`). Each chunk is run under its claim, so
    the shards of one run can share one journal.
    """
    rank, world = shard
    tag = f"{rank}/{world}"
    done = journal.done()
    todo = [c for c in range(layout.n_chunks) if c % world == rank and c not in done]
    if max_chunks is not None:
        todo = todo[:max_chunks]
    functions, traces0, t_compile = {}, {}, 0.0
    if todo:
        log.info(f"{progress.desc}: compiling ({layout.chunk_size} rows per device, {layout.n_devices} device"
                 f"{'s' if layout.n_devices > 1 else ''}) ...")  # fmt: skip
        t, built = time.perf_counter(), False
        for v, (entry, new) in compile_functions().items():
            functions[v], built = entry, built or new
            traces0[v] = 0 if new else entry.traces
            log.info(f"{progress.desc}: {v} compiled in {entry.compile_seconds:.1f} s" if new else
                     f"{progress.desc}: {v} already compiled in this process")  # fmt: skip
        t_compile = time.perf_counter() - t if built else 0.0  # wall time: the variants compile side by side
        if len(done):
            log.info(f"{progress.desc}: resuming, {len(done)} of {layout.n_chunks} chunks already done")
    per = progress.rows_per_unit
    report = ProgressReport(progress.desc, layout.n_rows / per, progress.unit,
                            initial=sum(layout.n_valid(c) for c in done if c < layout.n_chunks) / per,
                            enabled=progress.enabled, rate_unit="sample-steps/s",
                            rate_per_unit=per * n_steps * max(len(functions), 1))  # fmt: skip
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
                t = time.perf_counter()
                try:
                    for c, arrays in run_call(functions, layout, group, args_of).items():
                        journal.write(c, arrays)
                finally:
                    for c in group:
                        journal.release(c)
                t_run += time.perf_counter() - t
                n_run, n_calls = n_run + len(group), n_calls + 1
                report.update(sum(layout.n_valid(c) for c in group) / per, f"chunk {n_run}/{len(todo)}")
                raise_if_interrupted()  # a Ctrl-C during the call (see engine.interrupts)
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


def assemble_journal(journal: ChunkJournal, layout: ChunkLayout, assemble: Callable, schema_of: Callable,
                     shard: tuple[int, int] = (0, 1)) -> tuple[Path | None, bool, str]:  # fmt: skip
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
            return path, False, (f"{missing} are still to run in other processes; the one that finishes last "
                                 f"writes the results file, or run `mmjax assemble {journal.root.parent}`")  # fmt: skip
        path, complete = assemble(journal.chunks(layout.n_valid), schema_of())
        journal.mark_assembled(path, len(done))
        return path, complete, ""


def schema_by_tracing(fn: Callable, example_args: Sequence) -> tuple:
    """Row schema of a jitted row function without compiling it (`jax.eval_shape`)."""
    out = jax.eval_shape(fn, *example_args)
    return tuple({k: (v.shape[1:], np.dtype(v.dtype)) for k, v in part.items()} for part in out)
