"""Which share of a run this process takes: ``--shard RANK/WORLD``, or ``auto`` from the scheduler.

Process `rank` of `world` runs the chunks c with ``c % world == rank``. With
``auto`` the rank and world come from the environment the job runs in, the
first found of:

- mmjax's own ``MMJAX_SHARD_RANK`` / ``MMJAX_SHARD_WORLD`` (any launcher);
- JAX multi-process: ``jax.distributed.initialize()`` already called
  (``jax.process_index()`` / ``jax.process_count()``), or ``JAX_PROCESS_ID`` /
  ``JAX_NUM_PROCESSES``;
- Slurm: an array job (``SLURM_ARRAY_TASK_ID`` − ``SLURM_ARRAY_TASK_MIN`` of
  ``SLURM_ARRAY_TASK_COUNT``) and/or the tasks of ``srun`` (``SLURM_PROCID`` of
  ``SLURM_NTASKS``); both at once give rank = task·ntasks + procid;
- a Kubernetes indexed Job: ``JOB_COMPLETION_INDEX`` of ``MMJAX_SHARD_WORLD``
  (set it to the Job's ``completions``) or ``JOB_COMPLETIONS``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

AUTO = "auto"


class ShardError(ValueError):
    """A shard that cannot be resolved; the message names the argument or variable."""


def _int(env: Mapping, name: str) -> int:
    try:
        return int(env[name])
    except ValueError:
        raise ShardError(f"--shard auto: {name}={env[name]!r} is not an integer") from None


def _jax_distributed() -> tuple[int, int] | None:
    import jax

    if not jax.distributed.is_initialized():
        return None
    return jax.process_index(), jax.process_count()


def shard_from_environment(env: Mapping | None = None, use_jax: bool = True) -> tuple[tuple[int, int], str]:
    """(rank, world) and where they came from; `ShardError` naming what was looked for if none is set."""
    env = os.environ if env is None else env
    if "MMJAX_SHARD_RANK" in env:
        return (_int(env, "MMJAX_SHARD_RANK"), _int(env, "MMJAX_SHARD_WORLD")), "MMJAX_SHARD_RANK/WORLD"
    found = _jax_distributed() if use_jax else None
    if found is not None:
        return found, "jax.distributed"
    if "JAX_PROCESS_ID" in env and "JAX_NUM_PROCESSES" in env:
        return (_int(env, "JAX_PROCESS_ID"), _int(env, "JAX_NUM_PROCESSES")), "JAX_PROCESS_ID/JAX_NUM_PROCESSES"
    array = "SLURM_ARRAY_TASK_ID" in env and "SLURM_ARRAY_TASK_COUNT" in env
    tasks = "SLURM_PROCID" in env and int(env.get("SLURM_NTASKS", "1") or 1) > 1
    if array or tasks:
        a_rank, a_world = (
            (
                _int(env, "SLURM_ARRAY_TASK_ID") - int(env.get("SLURM_ARRAY_TASK_MIN", 0)),
                _int(env, "SLURM_ARRAY_TASK_COUNT"),
            )
            if array
            else (0, 1)
        )
        t_rank, t_world = (_int(env, "SLURM_PROCID"), _int(env, "SLURM_NTASKS")) if tasks else (0, 1)
        return (a_rank * t_world + t_rank, a_world * t_world), "Slurm"
    if "JOB_COMPLETION_INDEX" in env:
        world = next((n for n in ("MMJAX_SHARD_WORLD", "JOB_COMPLETIONS") if n in env), None)
        if world is None:
            raise ShardError(
                "--shard auto: JOB_COMPLETION_INDEX is set (a Kubernetes indexed Job) but not the "
                "world size: set MMJAX_SHARD_WORLD to the Job's completions"
            )
        return (_int(env, "JOB_COMPLETION_INDEX"), _int(env, world)), "Kubernetes indexed Job"
    raise ShardError(
        "--shard auto: no rank and world in the environment (looked for MMJAX_SHARD_RANK/WORLD, "
        "jax.distributed, JAX_PROCESS_ID/JAX_NUM_PROCESSES, SLURM_ARRAY_TASK_ID/COUNT, "
        "SLURM_PROCID/NTASKS, JOB_COMPLETION_INDEX); give --shard RANK/WORLD"
    )


def resolve_shard(shard) -> tuple[int, int]:
    """(rank, world) of `shard`: a (rank, world) pair, "RANK/WORLD", or "auto"; `ShardError` if invalid."""
    if shard == AUTO:
        shard, _ = shard_from_environment()
    elif isinstance(shard, str):
        try:
            shard = tuple(int(x) for x in shard.split("/"))
        except ValueError:
            raise ShardError(f"--shard: expected RANK/WORLD such as 0/4, or auto; got {shard!r}") from None
    try:
        rank, world = (int(x) for x in shard)
    except (TypeError, ValueError):
        raise ShardError(f"--shard: expected (rank, world), RANK/WORLD or auto; got {shard!r}") from None
    if world < 1 or not 0 <= rank < world:
        raise ShardError(f"--shard: rank must be in [0, world), got {rank}/{world}")
    return rank, world
