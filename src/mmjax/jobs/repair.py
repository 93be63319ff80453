"""Rebuild the draws that mmjax 0.1.0 stored in the wrong rows (`mmjax repair FILE`), and in a journal on resume.

The draws are a pure function of the seed and the sample index (`mmjax.engine.sampling`), so they are
drawn again without a rollout. A file is changed only once it checks out: every row the fault left right
(and every wrong row, against the row the fault copied into it, `DrawsFault.source_rows`) must equal the
sampler's draw bit for bit, which also proves that this sampler reproduces that run's draws. The new file
replaces the old one atomically and records the repair (``draws_repaired``); its datasets are those a
fixed version writes. A journal of 0.1.0 (``mc.chunks/``) is repaired the same way, chunk file by chunk
file, when the journal is opened to resume into it (`open_mc_journal`, the one place a Monte Carlo journal
is opened; a journal of a fixed version is opened as it is).
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import jax
import numpy as np

from mmjax.engine.batch import group_of
from mmjax.engine.chunks import layout_record
from mmjax.engine.journal import ChunkJournal
from mmjax.engine.sampling import draw_samples
from mmjax.engine.spec import RunSpec, validate
from mmjax.runtime import VERSION, now
from mmjax.store.files import ResultsFileError, file_kind
from mmjax.store.montecarlo import DRAWS_FAULT_VERSIONS, DrawsFault, draws_fault, layout_fault, read_mc, rewrite_draws

log = logging.getLogger("mmjax")


@dataclasses.dataclass(frozen=True)
class Repair:
    """What `repair_file` did: the file, the samples whose draws changed, and the samples checked."""

    path: Path
    changed: int
    checked: int
    note: str

    def summary(self) -> str:
        return (
            f"{self.path}: draws rebuilt in {self.changed} of {self.checked} samples; the rows that were "
            "right are unchanged bit for bit. Rerun `mmjax report` on it to redraw its figures."
        )


def draws_function(spec: RunSpec):
    """jitted ``indices (B,) int32 -> draws {name: (B, ...)}``: the sampler's draws (no rollout)."""
    return jax.jit(lambda i: draw_samples(spec, i)[1])


def sampler_draws(f, rows: np.ndarray, block: int) -> dict[str, np.ndarray]:
    """The draws {name: (len(rows), ...)} of sample indices `rows` by `f` (`draws_function`), `block` at a time
    (one compiled shape; the last block padded)."""
    parts: dict[str, list] = {}
    for lo in range(0, len(rows), block):
        part = rows[lo : lo + block]
        padded = np.concatenate([part, np.full(block - len(part), part[-1])]).astype(np.int32)
        for k, v in f(padded).items():
            parts.setdefault(k, []).append(np.asarray(v)[: len(part)])
    return {k: np.concatenate(v) for k, v in parts.items()}


def repair_file(path) -> Repair:
    """Rebuild the ``draws/*`` of a Monte Carlo file that the stored-draws fault of mmjax 0.1.0 affects, in place.

    Refused, with the file unchanged: a file of another kind, one the fault does not affect, and one whose
    stored draws do not match the sampler where the fault predicts them (another sampler, or another fault).
    """
    path = Path(path)
    if file_kind(path) != "mmjax.mc":
        raise ResultsFileError(
            f"{path}: is a {file_kind(path)} file; only Monte Carlo files (mc.h5) had the "
            "stored-draws fault, nothing to repair"
        )
    data = read_mc(path, allow_draws_fault=True)
    fault = draws_fault(data.attrs)
    if fault is None:
        raise ValueError(
            f"{path}: its draws are stored in their rows (not written with the stored-draws fault "
            "of mmjax 0.1.0, or already repaired); nothing was changed"
        )
    spec = RunSpec.from_config(validate(data.cfg))
    done = np.flatnonzero(data.rows_done)
    want = sampler_draws(draws_function(spec), done, fault.chunk_size)
    source = fault.source_rows(data.n_samples)[done]
    position = np.searchsorted(done, source)  # the source rows are rows of the same (done) chunk
    check_pattern(path, fault, data.draws, want, done, position)
    draws = {}
    for k, stored in data.draws.items():
        fixed = stored.copy()
        fixed[done] = want[k].astype(stored.dtype)
        draws[k] = fixed
    changed = int(np.sum(source != done))
    note = (
        f"{now()}: draws/* rebuilt from the sampler by mmjax {VERSION} in {changed} of {len(done)} samples "
        f"({fault.text()})"
    )
    rewrite_draws(path, draws, note)
    return Repair(path, changed, len(done), note)


def check_pattern(where, fault: DrawsFault, stored: dict, want: dict, rows: np.ndarray, position: np.ndarray) -> None:
    """Refuse (nothing changed) unless stored draws of `rows` equal the sampler's draws `want` (of `rows`) at
    the rows the fault copied into them (`position`: index into `rows` of each row's source)."""
    if set(stored) != set(want):
        raise ValueError(
            f"{where}: stores the draws {sorted(stored)}, this version's sampler gives {sorted(want)}; "
            "nothing was changed"
        )
    for k, w in want.items():
        expected = w[position].astype(stored[k].dtype)
        if not np.array_equal(stored[k][rows], expected, equal_nan=True):
            bad = int(np.sum(np.any((stored[k][rows] != expected).reshape(len(rows), -1), axis=1)))
            raise ValueError(
                f"{where}: draws/{k} differs from the sampler's draws in {bad} samples where the "
                f"fault predicts them ({fault.text()}); not written by "
                "this sampler, so it cannot be repaired; nothing was changed"
            )


def repair_journal(journal: ChunkJournal, spec: RunSpec, rows_of, chunk_size: int) -> int:
    """Rebuild the draws of a 0.1.0 journal's chunk files before a run resumes into it; the chunks repaired.

    rows_of(c): the (padded) sample indices of chunk c. A journal of a fixed version, or of a layout the
    fault did not touch, is left as it is. Each chunk file is checked (`check_pattern`) and replaced
    atomically; the journal then records the repair, and its results file is assembled again.
    """
    if journal.written_by not in DRAWS_FAULT_VERSIONS or journal.draws_repaired:
        return 0
    fault = layout_fault(chunk_size, len(spec.variants), spec.n_steps)
    done = sorted(journal.done())
    if fault is None or not done:
        return 0
    f = draws_function(spec)  # compiled once for every chunk
    for c in done:
        arrays = journal.read(c)
        n_valid = len(next(iter(arrays.values())))
        rows = np.asarray(rows_of(c))[:n_valid]
        stored = group_of(arrays, "draws")
        want = sampler_draws(f, rows, chunk_size)
        source = fault.source_rows(chunk_size)[:n_valid]  # chunk-local: chunk 0's pattern
        check_pattern(journal.path(c), fault, stored, want, np.arange(n_valid), source)
        arrays.update({f"draws/{k}": want[k].astype(v.dtype) for k, v in stored.items()})
        journal.write(c, arrays)
    journal.mark_draws_repaired(f"{now()}: draws of {len(done)} chunks rebuilt by mmjax {VERSION}")
    log.info(
        f"{journal.root}: rebuilt the draws of {len(done)} chunks written by mmjax 0.1.0 (its stored-draws "
        "fault); resuming"
    )
    return len(done)


def open_mc_journal(root, spec: RunSpec, layout, overwrite: bool = False) -> ChunkJournal:
    """The Monte Carlo journal at `root` of `spec` laid out as `layout` (`mmjax.engine.chunks.mc_layout`); one that
    mmjax 0.1.0 started has its chunks' draws rebuilt first (`repair_journal`)."""
    journal = ChunkJournal(root, spec.config.json, layout_record(layout), overwrite)
    if journal.written_by in DRAWS_FAULT_VERSIONS:
        repair_journal(journal, spec, layout.rows, layout.chunk_size)
    return journal
