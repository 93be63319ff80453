"""Nothing a user types breaks it, nothing written is lost: input errors as one line with an exit code,
one run per folder, no silent overwrite, merge that cannot lose or double data, honest statistics of
failed samples, progress without a terminal, and runs killed at random moments that resume bitwise."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time

import h5py
import numpy as np
import pytest
from results_files import equal_files

import mmjax
from mmjax.cli import main
from mmjax.domain.choices import Status
from mmjax.engine.interrupts import interruptible, raise_if_interrupted
from mmjax.engine.lock import LOCK_NAME, FolderLocked, folder_lock
from mmjax.store.files import ConfigMismatch
from mmjax.store.montecarlo import merge_mc, read_mc

RAW = {
    "run": {"name": "rel", "seed": 11},
    "simulation": {"horizon": 0.1, "transient": 0.05},
    "mc": {"samples": 40, "chunk_size": 8, "observers": ["ndo"]},
    "uncertainty": {"params": {"m1": {"dist": "uniform", "rel": 0.3}}},
}
TOML = textwrap.dedent(
    """
    [run]
    name = "rel"
    seed = 11
    [simulation]
    horizon = 0.1
    transient = 0.05
    [mc]
    samples = 40
    chunk_size = 8
    observers = ["ndo"]
    [uncertainty.params]
    m1 = { dist = "uniform", rel = 0.3 }
    """
)


# `mmjax` with Python's own SIGINT handler, as in a terminal (a suite started in the background inherits SIGINT
# ignored; a preexec_fn would fork the multithreaded test process)
CLI = (
    "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "from mmjax.cli import main; sys.exit(main())"
)


def _cli(*args, cwd, env=None):
    return subprocess.Popen(
        [sys.executable, "-c", CLI, *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    return mmjax.monte_carlo(RAW, out=out, progress=False, report=False)


# ----------------------------------------------------------------------------- errors: one line, an exit code


@pytest.mark.parametrize(
    "argv, code, message",
    [
        (["simulate", "--set", "=5"], 2, "--set '=5': expected section.key=value with a non-empty section"),
        (["simulate", "--set", "horizon=2"], 2, "horizon: unknown section; allowed: .* simulation.horizon\\?"),
        (["simulate", "--set", "simulation.dt=20"], 2, "simulation.dt: the step dt = 20 s is longer than the horizon"),
        (["simulate", "--set", "simulation.horizon=1.0005"], 2, "must be a whole number of steps dt = 0.001 s"),
        (["report", "{tmp}"], 3, "is a folder, not a results file"),
        (["report", "{tmp}/nothing.h5"], 3, "no such results file"),
        (["report", "{tmp}/text.h5"], 3, "not a readable HDF5 results file"),
        (["report", "{tmp}/other.h5"], 3, "not an mmjax results file"),
        (["mc", "{tmp}/binary.toml"], 3, "binary.toml: not a TOML text file"),
        (["simulate", "--out", "{tmp}/text.h5"], 2, "is a file, not a folder"),
        (["--plugin", "no_such_module_xyz", "simulate"], 2, "--plugin no_such_module_xyz: cannot import it"),
    ],
)
def test_user_errors_are_one_line_with_an_exit_code(tmp_path, capsys, argv, code, message):
    (tmp_path / "text.h5").write_text("not hdf5")
    (tmp_path / "binary.toml").write_bytes(b"\xff\xfe\x00\x01binary")
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["x"] = 1
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(argv) == code
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    import re

    assert re.search(message, err), err


def test_tune_without_a_tune_section_and_replay_outside_a_shard(tmp_path, capsys):
    (tmp_path / "c.toml").write_text(TOML)
    assert main(["tune", str(tmp_path / "c.toml"), "--out", str(tmp_path / "t")]) == 2
    assert "tune: this config has no [tune] section" in capsys.readouterr().err
    shard = mmjax.monte_carlo(RAW, out=tmp_path / "s", shard=(1, 2), progress=False, report=False)
    assert main(["replay", str(shard.path), "--sample", "3"]) == 2  # sample 3 is in chunk 0: shard 0
    assert "sample 3 is not in" in capsys.readouterr().err


def test_debug_shows_the_traceback(tmp_path, capsys):
    assert main(["--debug", "report", str(tmp_path / "nothing.h5")]) == 3
    assert "Traceback" in capsys.readouterr().err


def test_report_and_replay_of_files_of_another_kind(reference, tmp_path, capsys):
    short = {"simulation": {"horizon": 0.1, "transient": 0.05}, "output": {"compare_without_observer": False}}
    sim = mmjax.simulate(short, out=tmp_path, figures=False)
    assert main(["report", str(sim.path), "--out", str(tmp_path / "r")]) == 0  # every kind has a report
    assert (tmp_path / "r" / "fig2_tracking.png").exists()
    assert main(["replay", str(sim.path), "--sample", "0"]) == 3
    assert "a 'mmjax.simulate' results file, not 'mmjax.mc'" in capsys.readouterr().err


# ----------------------------------------------------------------------------- data safety


def test_one_run_per_folder_and_stale_locks(tmp_path):
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / LOCK_NAME).write_text(json.dumps({"pid": sleeper.pid, "host": os.uname().nodename, "since": "x"}))
        with pytest.raises(FolderLocked, match=f"being written by process {sleeper.pid}"):
            mmjax.monte_carlo(RAW, out=tmp_path, progress=False, report=False)
        assert not (tmp_path / "mc.chunks").exists()  # refused before anything was written
    finally:
        sleeper.kill()
        sleeper.wait()
    with folder_lock(tmp_path):  # the process is gone: its lock is stale and taken over
        assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()
    assert not (tmp_path / LOCK_NAME).exists()


def test_results_of_another_config_are_refused_without_a_journal(reference, tmp_path):
    import shutil

    shutil.copy(reference.path, tmp_path / "mc.h5")  # a results file, no journal beside it
    before = (tmp_path / "mc.h5").read_bytes()
    with pytest.raises(ConfigMismatch, match=r"differs in run.seed \(11 -> 12\)"):
        mmjax.monte_carlo(RAW, overrides=["run.seed=12"], out=tmp_path, progress=False, report=False)
    assert (tmp_path / "mc.h5").read_bytes() == before and not (tmp_path / "mc.chunks").exists()
    res = mmjax.monte_carlo(RAW, overrides=["run.seed=12"], out=tmp_path, progress=False, report=False, overwrite=True)
    assert res.complete and res.config.run.seed == 12


def test_a_changed_config_names_the_key_that_differs(reference):
    with pytest.raises(ConfigMismatch, match=r"differs in controller.c1 \(\[5.0, 5.0, 5.0\] -> \[6.0, 6.0, 6.0\]\)"):
        mmjax.monte_carlo(RAW, overrides=["controller.c1=6"], out=reference.path.parent, progress=False)


def test_merge_refuses_what_would_lose_or_double_data(tmp_path):
    shards = [
        mmjax.monte_carlo(RAW, out=tmp_path / f"s{r}", shard=(r, 3), progress=False, report=False) for r in range(3)
    ]
    paths = [s.path for s in shards]
    before = paths[0].read_bytes()
    with pytest.raises(ValueError, match="is one of the input shards"):
        merge_mc(paths, paths[0])
    with pytest.raises(ValueError, match="given twice"):
        merge_mc([paths[0], paths[0], paths[1], paths[2]], tmp_path / "m.h5")
    with pytest.raises(ValueError, match=r"chunks \[2\] are in none of the shards"):
        merge_mc(paths[:2], tmp_path / "m.h5")
    import shutil

    shutil.copy(paths[0], tmp_path / "copy.h5")
    with pytest.raises(ValueError, match="chunk 0 is also in"):
        merge_mc([*paths, tmp_path / "copy.h5"], tmp_path / "m.h5")
    assert paths[0].read_bytes() == before and not (tmp_path / "m.h5").exists()
    path, complete = merge_mc(paths[:2], tmp_path / "partial.h5", allow_partial=True)
    assert not complete and "1 of 5 chunks missing" in h5py.File(path, "r").attrs["partial"]
    # worst-sample indices are global sample indices in a shard file
    part = read_mc(paths[1])
    with h5py.File(paths[1], "r") as f:
        w = int(f["ndo/worst/rms_total_late"][()])
    assert part.rows_done[w] and part.metrics["ndo"]["rms_total_late"][w] == np.nanmax(
        part.metrics["ndo"]["rms_total_late"]
    )


# ----------------------------------------------------------------------------- honest statistics


def test_failed_samples_are_marked_not_frozen(tmp_path):
    raw = {
        **RAW,
        "simulation": {"horizon": 0.2, "transient": 0.1, "q_bound": 0.5},  # about half diverge
        "uncertainty": {"disturbance": {"bias": [-300.0, 300.0]}},
        "mc": {**RAW["mc"], "samples": 16},
    }
    mc = mmjax.monte_carlo(raw, out=tmp_path, progress=False, report=False)
    m = mc.metrics["ndo"]
    failed = m["status"] == Status.DIVERGED
    assert 0 < failed.sum() < 16
    assert np.all(np.isnan(m["rms_total_late"][failed])) and np.all(np.isfinite(m["fail_time"][failed]))
    assert np.all(np.isfinite(m["rms_total_late"][~failed]))
    # statistics are over the samples that ran to the end; P(failure) counts the diverged ones as failures
    ok = m["rms_total_late"][~failed]
    assert mc.statistics["ndo"]["rms_total_late"]["max"] == ok.max()
    assert mc.failure["ndo"].k >= failed.sum()
    with h5py.File(mc.path, "r") as f:
        assert f["ndo/stats/rms_total_late"].attrs["n_finite"] == (~failed).sum()
    # a sample that never settles within the horizon has settling time +inf, not the horizon
    sim = mmjax.simulate({"simulation": {"horizon": 0.1, "transient": 0.05}}, write=False, figures=False)
    assert sim.metrics["none"]["settling_time"] == np.inf


# ----------------------------------------------------------------------------- progress without a terminal


def test_progress_and_compile_time_are_logged_without_a_terminal(tmp_path, capsys):
    (tmp_path / "c.toml").write_text(TOML)
    p = _cli("mc", "c.toml", "--out", "o", cwd=tmp_path)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert "ndo compiled in" in err and "40/40 samples (100 %)" in err and "sample-steps/s" in err
    # -q: warnings and errors only (the finished run resumes nothing and logs nothing)
    assert main(["-q", "mc", str(tmp_path / "c.toml"), "--out", str(tmp_path / "o")]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and "40 samples" in captured.out


# ----------------------------------------------------------------------------- killed at random moments


def test_killed_at_random_moments_resumes_bitwise_also_on_another_device_count(reference, tmp_path):
    """SIGKILL at random moments (before the first chunk, inside chunk writes, during assembly and the
    report), resuming each time, the last time with 2 devices; the final file equals the uninterrupted one,
    and no kill left an unreadable results file."""
    (tmp_path / "c.toml").write_text(TOML)
    rng = random.Random(5)
    out = tmp_path / "killed"
    for _ in range(3):
        p = _cli("-q", "mc", "c.toml", "--out", "killed", cwd=tmp_path)
        time.sleep(rng.uniform(1.5, 8.0))
        p.send_signal(signal.SIGKILL)
        p.wait()
        if (out / "mc.h5").exists():
            read_mc(out / "mc.h5")  # whatever is there is a readable file
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    p = _cli("-q", "mc", "c.toml", "--out", "killed", cwd=tmp_path, env=env)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    equal_files(out / "mc.h5", reference.path)


def test_a_ctrl_c_waits_for_the_chunk_boundary_and_a_second_one_stops_at_once():
    """Within the runner's block a SIGINT raises nowhere (not inside a callback that would swallow it,
    as JAX's gc callback did) until the boundary acts on it; a second SIGINT raises at once; a Ctrl-C
    after the last boundary is acted on when the block ends; outside it Python's own handler is back."""

    def sigint():
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.2)  # the handler runs here

    # Python's own handler, as in a terminal (a suite started in the background inherits SIGINT ignored)
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        _ctrl_c_blocks(sigint)
    finally:
        signal.signal(signal.SIGINT, inherited)


def _ctrl_c_blocks(sigint):
    with interruptible():
        sigint()  # recorded only
        with pytest.raises(KeyboardInterrupt):
            raise_if_interrupted()
        raise_if_interrupted()  # acted on once
        sigint()
        with pytest.raises(KeyboardInterrupt):
            sigint()  # the second one
        raise_if_interrupted()  # nothing left: the first was acted on with the second
    with pytest.raises(KeyboardInterrupt):
        with interruptible():
            sigint()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_ctrl_c_leaves_a_resumable_run_and_says_how(tmp_path):
    # 20,000 samples in 2,500 chunks: the interrupt after the second chunk cannot come after the last
    (tmp_path / "c.toml").write_text(TOML.replace("samples = 40", "samples = 20000"))
    p = _cli("mc", "c.toml", "--out", "o", cwd=tmp_path)
    deadline = time.time() + 200
    while time.time() < deadline and len(list((tmp_path / "o" / "mc.chunks").glob("chunk_*.npz"))) < 2:
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "interrupted; finished chunks are kept, rerun the same command to resume" in err
    assert "Traceback" not in err
    assert not read_mc(tmp_path / "o" / "mc.h5").complete  # assembled from what was done
