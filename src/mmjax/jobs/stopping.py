"""Sequential stopping of a chunked run: the failures of each chunk fed to a rule in chunk order (0, 1, 2, ...),
whatever order the chunks finish in, so that where a run stops is a function of its sample stream alone (not of
the device count, nor of a resume).

`ChunkOrder` is the hook `mmjax.engine.batch.run_journaled` calls after each journaled chunk; `replay` feeds it the
chunks a journal already holds (a resumed run stops where the uninterrupted one did). `failure_masks` gives each
chunk's per-variant failure mask of a spec (`mmjax.analysis.failure.failure_mask`, what ``mc.h5``'s P(failure)
counts). `PrecisionRule` is ``mc.half_width`` / ``mc.target_cov`` (`mmjax.analysis.sequential.precise_enough`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from mmjax.analysis.failure import failure_mask
from mmjax.analysis.sequential import precise_enough
from mmjax.domain.specs import Failure
from mmjax.engine.batch import group_of
from mmjax.engine.chunks import ChunkLayout
from mmjax.engine.journal import ChunkJournal


def failure_masks(spec: Failure, variants: Sequence[str], channels: Sequence[str]) -> Callable[[dict], dict]:
    """chunk arrays {"<variant>/<metric>": rows} -> {variant: (rows,) bool failure mask of `spec`}."""
    return lambda arrays: {v: failure_mask(spec, group_of(arrays, v), channels) for v in variants}


class ChunkOrder:
    """The hook ``stop(c, arrays) -> bool``: `summarize(arrays)` of each chunk, handed to `rule(c, summary)` in
    chunk order from chunk 0; True (and `stopped_at` = c) from the first chunk after which `rule` says stop."""

    def __init__(self, summarize: Callable[[dict], object], rule: Callable[[int, object], bool]):
        self.summarize, self.rule = summarize, rule
        self.pending: dict[int, object] = {}
        self.next = 0
        self.stopped_at: int | None = None

    def __call__(self, c: int, arrays: dict) -> bool:
        if self.stopped_at is not None:
            return True
        if c >= self.next:
            self.pending[c] = self.summarize(arrays)
        while self.next in self.pending:
            done = self.next
            self.next += 1
            if self.rule(done, self.pending.pop(done)):
                self.stopped_at = done
                self.pending.clear()
                return True
        return False

    def replay(self, journal: ChunkJournal, layout: ChunkLayout) -> bool:
        """Feed the chunks `journal` holds, in order, up to the first one missing; whether the rule has stopped."""
        done = journal.done()
        c = 0
        while self.stopped_at is None and c in done and c < layout.n_chunks:
            self(c, journal.read(c, layout.n_valid(c)))
            c += 1
        return self.stopped_at is not None

    def kept(self, chunks: Sequence[int]) -> list[int]:
        """The chunks of `chunks` the results hold: all, or those up to where the rule stopped."""
        return sorted(c for c in chunks if self.stopped_at is None or c <= self.stopped_at)


class PrecisionRule:
    """``mc.half_width`` / ``mc.target_cov``: stop once every variant's k failures in n samples are
    `precise_enough` at `confidence`; `n` and `k` {variant: count} so far."""

    def __init__(self, variants: Sequence[str], confidence: float, half_width=None, target_cov=None):
        self.confidence, self.half_width, self.target_cov = confidence, half_width, target_cov
        self.n = dict.fromkeys(variants, 0)
        self.k = dict.fromkeys(variants, 0)

    @property
    def text(self) -> str:
        parts = [f"half_width < {self.half_width:g}"] if self.half_width is not None else []
        parts += [f"target_cov < {self.target_cov:g}"] if self.target_cov is not None else []
        return " and ".join(parts) + f" (Clopper–Pearson at {self.confidence:g}), every variant"

    def __call__(self, c: int, masks: dict) -> bool:
        for v, m in masks.items():
            self.n[v] += int(m.size)
            self.k[v] += int(np.sum(m))
        return all(
            precise_enough(self.k[v], self.n[v], self.confidence, self.half_width, self.target_cov) for v in self.n
        )
