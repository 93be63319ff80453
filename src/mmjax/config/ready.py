"""The ready configs shipped with mmjax (``mmjax/sweeps/*.toml``, package data; ``sweeps/`` in a checkout).

A config argument names a TOML file; where no such file exists, a ready config's name (with or without
``.toml``, or as ``sweeps/<name>.toml`` from outside a checkout) stands for the packaged file, so
``mmjax mc mc_paper_mass20_payload_multisine`` runs from any folder of an installed mmjax.
"""

from __future__ import annotations

import importlib.resources
import os
from pathlib import Path

from mmjax.config.loading import ConfigFileError


def ready_folder() -> Path:
    """The folder of the packaged ready configs."""
    return Path(str(importlib.resources.files("mmjax") / "sweeps"))


def ready_configs() -> dict[str, Path]:
    """{name: path} of the ready configs (name: the file name without ``.toml``)."""
    return {p.stem: p for p in sorted(ready_folder().glob("*.toml"))}


def config_path(path: str | os.PathLike) -> Path:
    """`path` if it exists, else the packaged ready config it names; a missing file that names none is
    refused (`ConfigFileError` listing the ready configs)."""
    path = Path(path)
    if path.exists():
        return path
    name = path.name[: -len(".toml")] if path.name.endswith(".toml") else path.name
    bare = path.parent in (Path("."), Path("sweeps"))  # "NAME", "NAME.toml" or "sweeps/NAME.toml"
    ready = ready_configs()
    if bare and name in ready:
        return ready[name]
    raise ConfigFileError(f"{path}: no such config file; the ready configs are {', '.join(ready)}")
