"""A journal of finished chunks: one small file per chunk, each written atomically.

The journal is what makes Monte Carlo runs interruption-safe: a chunk file
exists only once it is complete (written to a temporary name, fsynced, then
renamed), so killing the process at any moment loses at most the chunk in
flight and never leaves a half-written file behind. ``meta.json`` records the
config the chunks belong to; a journal never accepts chunks of another config.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mmjax.config import config_hash, differences
from mmjax.store.files import ConfigMismatch, atomic_file, write_bytes


class ChunkJournal:
    """Chunk files ``chunk_<c>.npz`` under `root`, for the config whose JSON is `config_json` and the
    chunk layout `layout` (rows, chunk size: the row ranges of every chunk).

    A journal of another config or layout is refused (naming what differs) unless `overwrite`,
    which empties it first.
    """

    def __init__(self, root, config_json: str, layout: dict, overwrite: bool = False):
        self.root = Path(root)
        self.config_json = config_json
        self.hash = config_hash(config_json)
        self.layout = dict(layout)
        meta = self.root / "meta.json"
        if meta.exists() and overwrite:
            for p in self.root.glob("chunk_*.npz"):
                p.unlink()
            meta.unlink()
        if meta.exists():
            old = json.loads(meta.read_text())
            if old["config_hash"] != self.hash:
                changed = ", ".join(differences(old["config"], config_json))
                raise ConfigMismatch(
                    f"{self.root.parent} holds results of a different config (differs in {changed}); "
                    "nothing was changed there. Use another --out folder, or --overwrite to start over."
                )
            if old.get("layout") != self.layout:
                raise ConfigMismatch(
                    f"{self.root.parent}: its chunks were laid out as {old.get('layout')}, this run as "
                    f"{self.layout}; nothing was changed there. Use another --out folder, or --overwrite."
                )
        else:
            self.root.mkdir(parents=True, exist_ok=True)
            payload = json.dumps({"config_hash": self.hash, "config": config_json, "layout": self.layout}).encode()
            write_bytes(meta, payload)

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
            raise ConfigMismatch(f"{self.path(c)}: holds {len(next(iter(arrays.values())))} rows, the layout says "
                                 f"{rows}; nothing was changed. Use another --out folder, or --overwrite.")  # fmt: skip
        return arrays
