"""The chunk layout of a batch: rows in fixed chunks of ``chunk_size``, the last one padded, a group of
chunks (one per local device) run as one call or a few.

A run compiles once per observer variant whatever its size, since every call has the same shape.
The layout does not depend on the device count, so a run resumed on another machine puts every
chunk where it belongs (chunk c holds rows [c·chunk_size, (c+1)·chunk_size)).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import numpy as np

from mmjax.engine.spec import RunSpec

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


def mc_layout(spec: RunSpec) -> ChunkLayout:
    """The chunk layout of the Monte Carlo run of `spec` on this process's devices."""
    return layout_for(spec.config.mc.samples, spec.config.mc.chunk_size, spec.n_steps)
