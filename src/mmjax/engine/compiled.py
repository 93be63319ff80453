"""The compiled chunk functions: row functions compiled once per structure key for the chunk shape, kept in
a small in-process cache, and the Monte Carlo chunk functions of a run spec.

Sweeps of the same structure in one process share their compilation; the traced program is kept
on disk too (`mmjax.engine.programs`), so another process of the same structure (a rerun, a shard
worker) neither traces nor compiles it.
"""

from __future__ import annotations

import dataclasses
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import jax
import numpy as np

from mmjax.engine.chunks import mc_layout
from mmjax.engine.programs import lower_cached
from mmjax.engine.rows import mc_arguments, row_program, row_shardings
from mmjax.engine.spec import RunSpec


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
        entry.schema = tuple(
            {k: (v.shape[1:], np.dtype(v.dtype)) for k, v in part.items()} for part in lowered.out_info
        )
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


# ----------------------------------------------------------------------------- Monte Carlo chunk functions


def structure_key(spec: RunSpec, variant: str) -> tuple:
    """What a compiled Monte Carlo chunk depends on: the config but its name and ``[mc]`` (sample count, chunk
    size and failure spec do not enter the row function; the call's rows are in the compile key's shapes,
    the observer is `variant`), the monitor of ``mc.requirement`` (which does enter it), and the model and law
    objects (a model or a law registered again, or passed as a value, under the same name is another one)."""
    laws = spec.variant(variant)
    key = "mc", variant, spec.config.key_without("mc", "verify"), spec.model, laws.controller, laws.observer
    return (*key, spec.monitor())


def chunk_request(spec: RunSpec, variant: str, chunk_rows: int | None = None) -> tuple:
    """What `compile_chunk` needs for one observer variant's chunk function: (key, build, example args)."""
    layout = mc_layout(spec)
    rows = np.arange(chunk_rows or layout.call_rows)
    return (
        structure_key(spec, variant),
        lambda on_trace: row_program(spec, variant, on_trace=on_trace),
        mc_arguments(spec, rows, variant=variant),
    )


def chunk_function(spec: RunSpec, variant: str, chunk_rows: int | None = None) -> tuple[CompiledChunk, bool]:
    """The compiled chunk function of one observer variant: ``f(samples, seed, gains, scales)``."""
    return compile_chunk(*chunk_request(spec, variant, chunk_rows))
