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

from mmjax.config import config_hash
from mmjax.store.files import atomic_file, write_bytes


class ConfigMismatch(RuntimeError):
    """The output folder holds results of a different config."""


class ChunkJournal:
    """Chunk files ``chunk_<c>.npz`` under `root`, for the config whose JSON is `config_json`."""

    def __init__(self, root, config_json: str):
        self.root = Path(root)
        self.config_json = config_json
        self.hash = config_hash(config_json)
        meta = self.root / "meta.json"
        if meta.exists():
            old = json.loads(meta.read_text())
            if old["config_hash"] != self.hash:
                raise ConfigMismatch(
                    f"{self.root.parent} holds results of a different config "
                    f"(hash {old['config_hash']}, this config {self.hash}); "
                    "nothing was changed there. Use another --out folder for this config."
                )
        else:
            self.root.mkdir(parents=True, exist_ok=True)
            payload = json.dumps({"config_hash": self.hash, "config": config_json}).encode()
            write_bytes(meta, payload)

    def path(self, c: int) -> Path:
        return self.root / f"chunk_{c:06d}.npz"

    def done(self) -> set[int]:
        return {int(p.stem.split("_")[1]) for p in self.root.glob("chunk_*.npz")}

    def write(self, c: int, arrays: dict[str, np.ndarray]):
        with atomic_file(self.path(c)) as tmp, open(tmp, "wb") as f:
            np.savez(f, **arrays)

    def read(self, c: int) -> dict[str, np.ndarray]:
        with np.load(self.path(c)) as z:
            return {k: z[k] for k in z.files}
