"""A journal of finished chunks: one small file per chunk, each written atomically; shared by many processes.

The journal is what makes Monte Carlo runs interruption-safe: a chunk file
exists only once it is complete (written to a temporary name, fsynced, then
renamed), so killing the process at any moment loses at most the chunk in
flight and never leaves a half-written file behind. ``meta.json`` records the
config the chunks belong to (created exclusively: the first process of a run
writes it, every later one checks it); a journal never accepts chunks of
another config.

Many processes (the shards of one run, on one host or many sharing a file
system) can fill one journal: a process runs a chunk only while it holds that
chunk's claim (``claim_<c>.json``, `mmjax.engine.lock.claim`), and the results
file is assembled under the ``assembly.lock`` claim, so it is written once
every chunk is there. `ChunkJournal.chunks` reads the chunk files lazily, one
at a time, so assembly holds one chunk in memory, not the run.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import time
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np

from mmjax.config import config_hash, differences
from mmjax.engine.lock import claim, claim_lease, describe, owner, release
from mmjax.engine.spec import current_config_json
from mmjax.runtime import VERSION, jax_text, jax_versions, same_jax
from mmjax.store.files import ConfigMismatch, atomic_file, temporary_path, write_bytes

ASSEMBLED = "assembled.json"
log = logging.getLogger("mmjax")


class ChunkJournal:
    """Chunk files ``chunk_<c>.npz`` under `root`, for the config whose JSON is `config_json` and the
    chunk layout `layout` (rows, chunk size: the row ranges of every chunk).

    A journal of another config or layout, or one whose chunks another jax or jaxlib made (``meta.json``
    records both), is refused (naming what differs) unless `overwrite`, which empties it first.
    """

    def __init__(self, root, config_json: str, layout: dict, overwrite: bool = False):
        self.root = Path(root)
        self.config_json = config_json
        self.hash = config_hash(config_json)
        self.layout = dict(layout)
        meta = self.root / "meta.json"
        if meta.exists() and overwrite:
            for p in [*self.root.glob("chunk_*.npz"), *self.root.glob("claim_*.json"), self.root / ASSEMBLED]:
                p.unlink(missing_ok=True)
            meta.unlink()
        if not meta.exists():
            self.root.mkdir(parents=True, exist_ok=True)
            payload = {
                "config_hash": self.hash,
                "config": config_json,
                "layout": self.layout,
                "mmjax_version": VERSION,
                **jax_versions(),
            }
            _create_once(meta, json.dumps(payload).encode())
        self.meta = json.loads(meta.read_text())
        self.check(self.meta)

    @property
    def written_by(self) -> str:
        """The mmjax version that started the journal (journals of 0.1.0 do not record it)."""
        return str(self.meta.get("mmjax_version", "0.1.0"))

    @property
    def draws_repaired(self) -> str:
        """What `mark_draws_repaired` recorded ("" if nothing)."""
        return str(self.meta.get("draws_repaired", ""))

    def mark_draws_repaired(self, note: str) -> None:
        """Record in ``meta.json`` that the chunks' draws were rebuilt (`mmjax.jobs.repair`), and drop the
        assembly marker: the results file is written again from the repaired chunks."""
        self.meta = {**self.meta, "draws_repaired": note}
        write_bytes(self.root / "meta.json", json.dumps(self.meta).encode())
        (self.root / ASSEMBLED).unlink(missing_ok=True)

    def check(self, old: dict) -> None:
        """Refuse a journal of another config, layout or JAX version (`ConfigMismatch` naming what differs)."""
        if old["config_hash"] != self.hash and config_hash(current_config_json(old["config"])) != self.hash:
            changed = ", ".join(differences(old["config"], self.config_json))
            raise ConfigMismatch(
                f"{self.root.parent} holds results of a different config (differs in {changed}); "
                "nothing was changed there. Use another --out folder, or --overwrite to start over."
            )
        if old.get("layout") != self.layout:
            raise ConfigMismatch(
                f"{self.root.parent}: its chunks were laid out as {old.get('layout')}, this run as "
                f"{self.layout}; nothing was changed there. Use another --out folder, or --overwrite."
            )
        if not same_jax(old, jax_versions()):
            raise ConfigMismatch(
                f"{self.root.parent}: its chunks were made by {jax_text(old)}, this process runs "
                f"{jax_text(jax_versions())}; chunks of two JAX versions are not joined (their numbers differ in "
                "the last digits), nothing was changed there. Run it with the same JAX, or use another --out "
                "folder, or --overwrite."
            )

    def path(self, c: int) -> Path:
        return self.root / f"chunk_{c:06d}.npz"

    def done(self) -> set[int]:
        return {int(p.stem.split("_")[1]) for p in self.root.glob("chunk_*.npz")}

    def write(self, c: int, arrays: dict[str, np.ndarray]):
        with atomic_file(self.path(c)) as tmp, open(tmp, "wb") as f:
            np.savez(f, **arrays)

    def read(self, c: int, rows: int | None = None) -> dict[str, np.ndarray]:
        """The arrays of chunk c; `rows`: how many rows each must have (a chunk of another layout is refused)."""
        with np.load(self.path(c)) as z:
            arrays = {k: z[k] for k in z.files}
        if rows is not None and any(len(v) != rows for v in arrays.values()):
            raise ConfigMismatch(
                f"{self.path(c)}: holds {len(next(iter(arrays.values())))} rows, the layout says "
                f"{rows}; nothing was changed. Use another --out folder, or --overwrite."
            )
        return arrays

    def chunks(self, rows_of) -> LazyChunks:
        """The finished chunks as a mapping {c: arrays} read from disk on access; rows_of(c): rows of chunk c."""
        return LazyChunks(self, sorted(c for c in self.done() if c < self.layout.get("chunks", 1 << 62)), rows_of)

    # ------------------------------------------------------------------------- claims (many processes)

    def claim_path(self, c: int) -> Path:
        return self.root / f"claim_{c:06d}.json"

    def claim(self, c: int, shard: str) -> bool:
        """Take chunk c for this process (False: a live process runs it, or it is done)."""
        if self.path(c).exists() or not claim(self.claim_path(c), shard, claim_lease()):
            return False
        if self.path(c).exists():  # finished by another process between the two looks
            release(self.claim_path(c))
            return False
        return True

    def release(self, c: int) -> None:
        release(self.claim_path(c))

    def claimed(self) -> dict[int, dict]:
        """{c: owner} of the chunks being run now (or left claimed by a process that is gone)."""
        out = {}
        for p in self.root.glob("claim_*.json"):
            info = owner(p)
            if info is not None:
                out[int(p.stem.split("_")[1])] = info
        return out

    def missing_text(self, missing: list[int]) -> str:
        """One line naming the missing chunks (the first few) and who runs them."""
        claimed = self.claimed()
        running = [c for c in missing if c in claimed]
        text = f"chunks {missing[:8]}{' ...' if len(missing) > 8 else ''} ({len(missing)} of {self.layout['chunks']})"
        if running:
            text += f"; chunk {running[0]} is claimed by {describe(claimed[running[0]])}"
        return text

    def assembled(self) -> dict | None:
        """What the last assembly wrote: {"path": results file, "chunks": how many chunks it holds}; None if none."""
        try:
            info = json.loads((self.root / ASSEMBLED).read_text())
        except (OSError, ValueError):
            return None
        return {"path": self.root.parent / info["file"], "chunks": int(info["chunks"])}

    def mark_assembled(self, path: Path, n_chunks: int) -> None:
        """Record that the results file `path` (beside the journal) was written from `n_chunks` chunks."""
        write_bytes(self.root / ASSEMBLED, json.dumps({"file": Path(path).name, "chunks": n_chunks}).encode())

    @contextlib.contextmanager
    def assembly(self, shard: str, poll: float = 0.2) -> Iterator[None]:
        """Hold the journal's assembly lock (waiting while a live process holds it)."""
        path = self.root / "assembly.lock"
        waited = False
        while not claim(path, shard, claim_lease()):
            if not waited:
                log.info(f"{self.root}: waiting while {describe(owner(path))} writes the results file")
                waited = True
            time.sleep(poll)
        try:
            yield
        finally:
            release(path)


class LazyChunks(Mapping):
    """{c: arrays} of a journal's finished chunks, each read from its file when asked for (not kept)."""

    def __init__(self, journal: ChunkJournal, chunks: list[int], rows_of):
        self.journal, self.keys_, self.rows_of = journal, chunks, rows_of

    def __getitem__(self, c: int) -> dict[str, np.ndarray]:
        if c not in self.keys_:
            raise KeyError(c)
        return self.journal.read(c, self.rows_of(c))

    def __iter__(self):
        return iter(self.keys_)

    def __len__(self) -> int:
        return len(self.keys_)


def _create_once(path: Path, payload: bytes) -> None:
    """Write `path` unless it exists, atomically and exclusively (of processes starting at once, one writes it)."""
    tmp = temporary_path(path)
    try:
        tmp.write_bytes(payload)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        try:
            os.link(tmp, path)
        except FileExistsError:
            pass
        except OSError:  # a file system without hard links: atomic, not exclusive
            os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
