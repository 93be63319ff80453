"""Lock files: one run per output folder, one process per chunk; a stale lock is taken over.

A lock file (created exclusively, ``O_EXCL``) holds the pid, host and start
time of its owner, and for a chunk claim the owner's shard (rank/world).

- `folder_lock`: ``<folder>/.mmjax.lock``, held by a one-process run for its
  whole duration; a second live process is refused (`FolderLocked`).
- `claim` / `release`: a per-chunk claim in a shared journal folder (many
  processes, one run): a process runs a chunk only while it holds its claim.

A lock is stale, and taken over, when its owner is gone: same host and pid not
alive; on another host, a chunk claim of the same shard (that shard restarted
elsewhere) or one older than `claim_lease` seconds (``MMJAX_CLAIM_LEASE``,
default 1800; a folder lock of another host never goes stale by
age). Taking over a live claim by mistake costs only time: every
process writes the same bits of a chunk, atomically.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import time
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


def _take(path: Path, **extra) -> bool:
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w") as f:
        json.dump({"pid": os.getpid(), "host": socket.gethostname(), "since": now(), **extra}, f)
    return True


def owner(path) -> dict | None:
    """What a lock file says of its owner (pid, host, since[, shard], age in s); None if none (or being written)."""
    try:
        info = json.loads(Path(path).read_text())
        info["age"] = time.time() - Path(path).stat().st_mtime
        return info
    except (OSError, ValueError):
        return None


def claim_lease() -> float:
    """Seconds after which a claim of another host is stale (``MMJAX_CLAIM_LEASE``, default 1800)."""
    return float(os.environ.get("MMJAX_CLAIM_LEASE", 1800))


def is_stale(info: dict, shard: str | None = None, lease: float | None = None) -> bool:
    """Whether the owner `info` of a lock is gone (see the module docstring).

    shard: ours, as "rank/world" (a lock of that shard on another host is its previous run);
    lease: seconds after which a lock of another host is stale (None: never).
    """
    if info.get("host") == socket.gethostname():
        return not _alive(int(info.get("pid", -1)))
    same_shard = shard is not None and info.get("shard") == shard
    return same_shard or (lease is not None and info.get("age", 0.0) > lease)


def describe(info: dict | None) -> str:
    if info is None:
        return "an unknown process"
    shard = f" (shard {info['shard']})" if info.get("shard") else ""
    return f"process {info.get('pid')} on {info.get('host')}{shard} since {info.get('since')}"


def claim(path, shard: str | None = None, lease: float | None = None) -> bool:
    """Take the lock file `path` (or take over a stale one, `is_stale`); False if a live process holds it."""
    path = Path(path)
    for _ in range(3):
        if _take(path, **({"shard": shard} if shard else {})):
            return True
        info = owner(path)
        if info is not None and not is_stale(info, shard, lease):
            return False
        if info is not None:  # stale: its process is gone
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
        else:
            time.sleep(0.01)  # being written this very moment: look again
    return False


def release(path) -> None:
    """Give up a lock file taken with `claim`."""
    with contextlib.suppress(FileNotFoundError):
        Path(path).unlink()


@contextlib.contextmanager
def folder_lock(folder) -> Iterator[Path]:
    """Hold the lock of `folder` for the duration of the block; `FolderLocked` if a live process holds it."""
    path = Path(folder) / LOCK_NAME
    if not claim(path):
        info = owner(path)
        if info is None:
            raise FolderLocked(f"{folder}: cannot take the lock {path}")
        raise FolderLocked(
            f"{folder} is being written by process {info.get('pid')} on {info.get('host')} since "
            f"{info.get('since')}; wait for it to finish or stop it (a lock left on another host by a "
            f"process that is gone: delete {path})"
        )
    try:
        yield path
    finally:
        release(path)


def refuse_if_locked(folder) -> None:
    """`FolderLocked` if a live one-process run holds `folder` (a sharded run then waits for it)."""
    path = Path(folder) / LOCK_NAME
    info = owner(path)
    if info is not None and not is_stale(info):
        raise FolderLocked(
            f"{folder} is being written by {describe(info)} (a one-process run); wait for it to "
            f"finish or stop it (a lock left on another host by a process that is gone: delete "
            f"{path})"
        )
