"""Provenance recorded in every results file: versions, git commit, devices, times."""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
from pathlib import Path


def _git_commit() -> str:
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        if out.returncode == 0:
            dirty = subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                cwd=here, capture_output=True, text=True, timeout=5,
            ).stdout.strip()  # fmt: skip
            return out.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return "unknown"


def now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def provenance(seed: int | None = None) -> dict:
    """Versions of mmjax, jax, jaxlib, numpy, optax, h5py, python; git commit; devices."""
    import h5py
    import jax
    import jaxlib
    import numpy
    import optax

    import mmjax

    return {
        "mmjax_version": mmjax.__version__,
        "jax_version": jax.__version__,
        "jaxlib_version": jaxlib.__version__,
        "numpy_version": numpy.__version__,
        "optax_version": optax.__version__,
        "h5py_version": h5py.__version__,
        "python_version": platform.python_version(),
        "platform": platform.platform(),
        "git_commit": _git_commit(),
        "devices": ", ".join(str(d) for d in jax.devices()),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "seed": -1 if seed is None else int(seed),
        "start_time": now(),
    }
