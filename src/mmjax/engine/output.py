"""The output folder of a run: ``results/<run.name>`` by default, checked writable, locked for the run,
results of another config there refused unless ``overwrite``."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

from mmjax.engine.lock import folder_lock, refuse_if_locked
from mmjax.engine.spec import RunSpec
from mmjax.store.files import prepare_output, refuse_other_config


def output_folder(spec: RunSpec, out_dir=None) -> Path:
    """``out_dir``, or ``results/<run.name>``."""
    return Path(out_dir) if out_dir is not None else Path("results") / spec.name


@contextlib.contextmanager
def run_folder(
    folder, results_file: str, config_json: str, overwrite: bool = False, shared: bool = False
) -> Iterator[Path]:
    """The output folder of one run, checked before anything compiles and held for the run.

    It must be writable; a results file `results_file` of another config there is refused
    unless `overwrite`. A one-process run holds the folder (`folder_lock`: no other live
    process may write it); a `shared` one (a shard of a multi-process run) only checks that no
    one-process run holds it, and shares it with the other shards through per-chunk claims.
    """
    folder = prepare_output(folder)
    if shared:
        if overwrite:
            raise ValueError(
                f"--overwrite: not with --shard ({folder} is shared by the shards, which would delete "
                "each other's chunks); empty the folder first, or use another --out"
            )
        refuse_if_locked(folder)
        refuse_other_config(folder / results_file, config_json)
        yield folder
        return
    with folder_lock(folder):
        refuse_other_config(folder / results_file, config_json, overwrite)
        yield folder
