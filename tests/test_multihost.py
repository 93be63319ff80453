"""Many processes, one run: shards sharing one journal folder through per-chunk claims, one killed and
restarted, the file written by the last to finish and bitwise equal to a one-process run; `--shard auto`
from Slurm, Kubernetes and jax.distributed environments; stale claims taken over; `mmjax assemble`."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from results_files import equal_files

import mmjax
from mmjax.cli import main
from mmjax.config.loading import to_toml
from mmjax.engine.lock import claim
from mmjax.engine.shards import ShardError, shard_from_environment
from mmjax.store.montecarlo import read_mc

RAW = {
    "run": {"name": "multi", "seed": 3},
    "simulation": {"horizon": 1.0, "transient": 0.5},
    "mc": {"samples": 192, "chunk_size": 16, "observers": ["ndo"]},  # 12 chunks, 4 per shard
    "uncertainty": {"params": {"m1": {"dist": "uniform", "rel": 0.3}}},
}
TOML = to_toml(RAW)  # the same config as the CLI reads it
SCHEDULER_VARS = (
    "MMJAX_SHARD_RANK",
    "MMJAX_SHARD_WORLD",
    "JAX_PROCESS_ID",
    "JAX_NUM_PROCESSES",
    "SLURM_PROCID",
    "SLURM_NTASKS",
    "SLURM_ARRAY_TASK_ID",
    "SLURM_ARRAY_TASK_COUNT",
    "SLURM_ARRAY_TASK_MIN",
    "JOB_COMPLETION_INDEX",
    "JOB_COMPLETIONS",
)


def _env(**scheduler):
    env = {k: v for k, v in os.environ.items() if k not in SCHEDULER_VARS}
    return {**env, **{k: str(v) for k, v in scheduler.items()}}


def _shard(rank, cwd):
    """`mmjax mc --shard auto` as rank `rank` of 3, each told so by another scheduler's variables."""
    env = [
        _env(SLURM_ARRAY_TASK_ID=7, SLURM_ARRAY_TASK_MIN=7, SLURM_ARRAY_TASK_COUNT=3),
        _env(JOB_COMPLETION_INDEX=1, MMJAX_SHARD_WORLD=3),
        _env(JAX_PROCESS_ID=2, JAX_NUM_PROCESSES=3),
    ][rank]
    return subprocess.Popen(
        [sys.executable, "-m", "mmjax.cli", "mc", "c.toml", "--out", "shared", "--shard", "auto"],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.parametrize(
    "env, shard",
    [
        ({"SLURM_ARRAY_TASK_ID": "5", "SLURM_ARRAY_TASK_MIN": "1", "SLURM_ARRAY_TASK_COUNT": "8"}, (4, 8)),
        ({"SLURM_PROCID": "3", "SLURM_NTASKS": "4"}, (3, 4)),
        ({"SLURM_ARRAY_TASK_ID": "1", "SLURM_ARRAY_TASK_COUNT": "2", "SLURM_PROCID": "3", "SLURM_NTASKS": "4"}, (7, 8)),
        ({"SLURM_PROCID": "0", "SLURM_NTASKS": "1", "JOB_COMPLETION_INDEX": "2", "JOB_COMPLETIONS": "5"}, (2, 5)),
        ({"JAX_PROCESS_ID": "1", "JAX_NUM_PROCESSES": "2", "SLURM_PROCID": "0", "SLURM_NTASKS": "4"}, (1, 2)),
        ({"MMJAX_SHARD_RANK": "0", "MMJAX_SHARD_WORLD": "1", "SLURM_PROCID": "2", "SLURM_NTASKS": "4"}, (0, 1)),
    ],
)
def test_shard_auto_reads_the_scheduler(env, shard):
    assert shard_from_environment(env, use_jax=False)[0] == shard


def test_shard_auto_without_a_scheduler_is_one_line(tmp_path, capsys):
    with pytest.raises(ShardError, match="JOB_COMPLETION_INDEX is set .* set MMJAX_SHARD_WORLD"):
        shard_from_environment({"JOB_COMPLETION_INDEX": "0"}, use_jax=False)
    (tmp_path / "c.toml").write_text(TOML)
    saved = {k: os.environ.pop(k) for k in SCHEDULER_VARS if k in os.environ}
    try:
        assert main(["mc", str(tmp_path / "c.toml"), "--out", str(tmp_path), "--shard", "auto"]) == 2
    finally:
        os.environ.update(saved)
    err = capsys.readouterr().err
    assert "--shard auto: no rank and world in the environment" in err and len(err.strip().splitlines()) == 1


def test_stale_claims_are_taken_over_live_ones_are_not(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    path = tmp_path / "claim_000001.json"
    path.write_text(json.dumps({"pid": dead.pid, "host": os.uname().nodename, "since": "x"}))
    assert claim(path, "0/3")  # its process is gone
    assert json.loads(path.read_text())["pid"] == os.getpid()
    assert not claim(path, "1/3")  # held by a live process (this one)
    path.write_text(json.dumps({"pid": 1, "host": "elsewhere", "since": "x", "shard": "1/3"}))
    assert not claim(path, "2/3", lease=3600)  # another host's, still within its lease
    assert claim(path, "1/3", lease=3600)  # the same shard restarted on another host: its old claim
    path.write_text(json.dumps({"pid": 1, "host": "elsewhere", "since": "x", "shard": "1/3"}))
    assert claim(path, "2/3", lease=0.0)  # older than the lease


def test_three_processes_one_killed_and_restarted_equal_one_process(tmp_path):
    ref = mmjax.monte_carlo(RAW, out=tmp_path / "ref", progress=False, report=False)  # also fills the cache
    (tmp_path / "c.toml").write_text(TOML)
    journal = tmp_path / "shared" / "mc.chunks"
    procs = [_shard(r, tmp_path) for r in range(3)]
    deadline = time.time() + 120
    while time.time() < deadline and not any(int(p.stem[6:]) % 3 == 1 for p in journal.glob("chunk_*.npz")):
        assert procs[1].poll() is None, procs[1].communicate()
        time.sleep(0.005)
    procs[1].send_signal(signal.SIGKILL)  # rank 1, just after its first chunk
    procs[1].wait()
    errs = []
    for p in (procs[0], procs[2]):
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, err[-3000:]
        errs.append(err)
    missing = sorted(set(range(1, 12, 3)) - {int(p.stem[6:]) for p in journal.glob("chunk_*.npz")})
    assert len(missing) < 4, missing  # killed after its first chunk
    if not missing:  # the kill came after its last chunk (a loaded machine): as if it had come before
        (journal / "chunk_000010.npz").unlink()
        missing = [10]
    shared = tmp_path / "shared" / "mc.h5"
    assert not shared.exists() or not read_mc(shared).complete  # nobody could write the whole file yet
    if not shared.exists():  # no shard wrote a partial file: each left it to the last and said so
        assert all("still to run in other processes" in e for e in errs), errs[0][-2000:]
    assert main(["assemble", str(tmp_path / "shared")]) == 2  # a missing chunk is named
    # the killed process's claim of a chunk it never finished is stale: planted here if the kill left none
    (journal / f"claim_{missing[-1]:06d}.json").write_text(
        json.dumps({"pid": procs[1].pid, "host": os.uname().nodename, "since": "x", "shard": "1/3"})
    )
    restarted = _shard(1, tmp_path)
    out, err = restarted.communicate(timeout=120)
    assert restarted.returncode == 0, err[-3000:]
    assert "samples" in out and "still to run" not in out
    assert not list(journal.glob("claim_*.json"))
    final = read_mc(tmp_path / "shared" / "mc.h5")
    assert final.complete
    equal_files(tmp_path / "shared" / "mc.h5", ref.path)
    # a second assembly finds the file complete and leaves it as it is; a forced one writes the same data
    before = (tmp_path / "shared" / "mc.h5").stat().st_mtime_ns
    assert mmjax.assemble(tmp_path / "shared", report=False).complete
    assert (tmp_path / "shared" / "mc.h5").stat().st_mtime_ns == before
    (journal / "assembled.json").unlink()
    mmjax.assemble(tmp_path / "shared", report=False)
    equal_files(tmp_path / "shared" / "mc.h5", ref.path)
