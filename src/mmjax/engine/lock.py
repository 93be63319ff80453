"""One run per output folder: a lock file that a second process is refused by, and a stale one is not.

``<folder>/.mmjax.lock`` holds the pid, host and start time of the process
writing the folder. It is created exclusively (``O_EXCL``); a lock whose
process is gone (same host, pid not alive) is stale and is taken over.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
from collections.abc import Iterator
from pathlib import Path

from mmjax.runtime import now

LOCK_NAME = ".mmjax.lock"


class FolderLocked(RuntimeError):
    """Another live process is writing the output folder."""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def _take(path: Path) -> bool:
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w") as f:
        json.dump({"pid": os.getpid(), "host": socket.gethostname(), "since": now()}, f)
    return True


@contextlib.contextmanager
def folder_lock(folder) -> Iterator[Path]:
    """Hold the lock of `folder` for the duration of the block; `FolderLocked` if a live process holds it."""
    path = Path(folder) / LOCK_NAME
    for _ in range(3):
        if _take(path):
            break
        try:
            owner = json.loads(path.read_text())
        except (OSError, ValueError):  # being written this very moment, or unreadable: look again
            owner = None
        if owner is not None:
            same_host = owner.get("host") == socket.gethostname()
            if not (same_host and not _alive(int(owner.get("pid", -1)))):
                raise FolderLocked(
                    f"{folder} is being written by process {owner.get('pid')} on {owner.get('host')} since "
                    f"{owner.get('since')}; wait for it to finish or stop it (a lock left on another host by a "
                    f"process that is gone: delete {path})"
                )
            with contextlib.suppress(FileNotFoundError):  # stale: its process is gone
                path.unlink()
    else:
        raise FolderLocked(f"{folder}: cannot take the lock {path}")
    try:
        yield path
    finally:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
