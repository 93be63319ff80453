"""Monte Carlo engine: sample independence, devices, kill-and-resume, shards and merge, replay."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from results_files import equal_files

import mmjax
from mmjax import RunSpec, validate
from mmjax.config import ConfigError
from mmjax.engine import chunks
from mmjax.engine.batch import collect, run_call
from mmjax.engine.chunks import ChunkLayout
from mmjax.engine.compiled import CompiledChunk
from mmjax.engine.journal import ConfigMismatch
from mmjax.engine.rows import mc_arguments, row_function
from mmjax.store.montecarlo import merge_mc, read_mc

RAW = {
    "run": {"name": "mc-test", "seed": 7},
    "simulation": {"horizon": 0.2, "transient": 0.1},
    "mc": {"samples": 40, "chunk_size": 16, "observers": ["ndo"], "failure": "rms_total_late > 1e-3"},
    "uncertainty": {
        "params": {
            "m1": {"dist": "uniform", "rel": 0.2},
            "J2": {"dist": "lognormal", "sigma": 0.1},
            "m0": {"dist": "normal", "rel": 0.1, "trunc": 2.0},
        },
        "payload": [0.0, 1.0],
        "viscous": [0.0, 0.3],
        "q0": [0.0, 0.05, 0.05],
        "disturbance": {
            "multisine": {"modes": 2},
            "steps": {"count": 1, "height": [-1.0, 1.0]},
            "noise": {"modes": 4, "cutoff": 20.0, "std": 0.2},
            "bias": [-1.0, 1.0],
        },
    },
}

CLI_CFG = textwrap.dedent(
    """
    [run]
    name = "kill"
    [simulation]
    horizon = 1.0
    transient = 0.5
    [mc]
    samples = 1400
    chunk_size = 256
    observers = ["ndo", "none"]
    [uncertainty]
    payload = [0.0, 1.0]
    [uncertainty.params]
    m2 = { dist = "uniform", rel = 0.2 }
    """
)


@pytest.fixture(scope="module")
def cfg():
    return validate(RAW)


@pytest.fixture(scope="module")
def reference_run(cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    res = mmjax.monte_carlo(cfg, out=out, progress=False, report=False)
    return res, read_mc(res.path)


def test_samples_draw_what_the_config_says(cfg, reference_run):
    res, data = reference_run
    text = repr(res)  # the summary, not the arrays
    assert text.startswith(f"<MonteCarloResult {res.path}>\n") and "P(rms_total_late > 1e-3)" in text
    assert "array(" not in text and len(text) < 2000
    d = data.draws
    assert data.complete and len(d["payload"]) == 40
    assert np.all((d["payload"] >= 0) & (d["payload"] <= 1))
    assert np.all(np.abs(d["param_m1"] / 2.0 - 1) <= 0.2)
    assert np.all(np.abs(d["param_m0"] / 10.0 - 1) <= 0.2 + 1e-12)  # truncated at 2σ
    assert np.all(d["param_J2"] > 0)
    assert d["multisine_amplitude"].shape == (40, 3, 2)
    assert np.all(d["q0"][:, 0] == 0) and np.all(np.abs(d["q0"][:, 1:]) <= 0.05)
    assert len(np.unique(d["param_m1"])) == 40  # every sample draws its own value


def test_histograms_as_figures_and_into_your_own_axes(reference_run, tmp_path):
    """`MonteCarloResult.histogram`: the report's figure as a Figure object (not saved, no pyplot), or drawn
    into the user's own Axes (one channel of a per-channel metric, the failure threshold dashed)."""
    from matplotlib.figure import Figure

    res, data = reference_run
    fig = res.histogram("rms_total_late")
    assert isinstance(fig, Figure) and len(fig.axes) == 2 * 4  # the total, then its three channel parts
    fig.savefig(tmp_path / "h.png")
    assert (tmp_path / "h.png").stat().st_size > 10_000
    ax = Figure().subplots()
    assert res.histogram("rms_z1_late", ax=ax, channel="theta2") is ax
    assert ax.get_xlabel() == "rms_z1_late [rad]" and ax.patches
    assert not any(line.get_linestyle() == "--" for line in ax.lines)  # not the failure spec's metric
    ax = Figure().subplots()
    res.histogram("rms_total_late", ax=ax)
    assert [line.get_xdata()[0] for line in ax.lines if line.get_linestyle() == "--"] == [1e-3]
    with pytest.raises(ValueError, match=r"channel: rms_z1_late has one value per channel; name one of \['x'"):
        res.histogram("rms_z1_late", ax=ax)


def test_sample_result_independent_of_chunk_size_and_neighbours(cfg, reference_run):
    """Another chunk size, order and neighbours: the same draws bitwise, the same metrics to a few ulp.

    Not bitwise across chunk sizes: XLA compiles a batch that is not a multiple of the CPU's vector width
    with a scalar remainder loop, whose rounding (e.g. FMA contraction) may differ in the last bit from the
    vector loop's; measured ≤ 4e-16 relative on these metrics. Within a run every device runs the same
    chunk program, so device counts and neighbours change nothing (test_device_count_...)."""
    _, data = reference_run
    spec = RunSpec.from_config(cfg)
    f = row_function(spec, "ndo")
    idx = np.array([33, 5, 12, 0, 39, 21, 7, 8], np.int32)  # another chunk size, order and neighbours
    metrics, draws = f(*mc_arguments(spec, idx))
    for k in ("rms_z1", "peak_tau", "rms_obs_error"):
        np.testing.assert_allclose(metrics[k], data.metrics["ndo"][k][np.asarray(idx)], rtol=1e-14, err_msg=k)
    np.testing.assert_array_equal(draws["payload"], data.draws["payload"][np.asarray(idx)])


def test_a_chunk_runs_in_pieces_and_each_row_comes_back_to_its_place():
    """600 rows in chunks of 256 on 2 devices: calls of 128 rows per device (2 pieces per group), and
    each chunk gets back its own rows in order, the short last chunk only its valid ones."""
    layout = ChunkLayout(600, 256, 2, n_steps=2000)
    assert (layout.pieces, layout.piece_rows, layout.call_rows, layout.n_chunks) == (2, 128, 256, 3)
    assert ChunkLayout(600, 200, 2, 2000).pieces == ChunkLayout(100, 128, 1, 2000).pieces == 1
    assert ChunkLayout(600, 256, 2, 999).pieces == 1  # short rows: one call per group
    calls = []

    def fn(rows):
        calls.append(rows.copy())
        return {"m": rows * 10.0}, {"d": rows}

    out = run_call({"v": CompiledChunk(fn)}, layout, [2], lambda rows: (rows,))
    assert [len(r) for r in calls] == [256, 256]  # the last chunk fills both devices' halves
    np.testing.assert_array_equal(out[2]["draws/d"], np.arange(512, 600))
    np.testing.assert_array_equal(out[2]["v/m"], np.arange(512, 600) * 10.0)
    out = run_call({"v": CompiledChunk(fn)}, layout, [0, 1], lambda rows: (rows,))
    for c in (0, 1):
        np.testing.assert_array_equal(out[c]["draws/d"], np.arange(256 * c, 256 * (c + 1)))
    # two variants (each call returns the draws again): every key one part per piece, in piece order
    variants = {"v": CompiledChunk(fn), "w": CompiledChunk(lambda rows: ({"m": -rows * 1.0}, {"d": rows}))}
    rows = collect(variants, layout, lambda rows: (rows,))
    np.testing.assert_array_equal(rows["draws/d"], np.arange(600))
    np.testing.assert_array_equal(rows["v/m"], np.arange(600) * 10.0)
    np.testing.assert_array_equal(rows["w/m"], -np.arange(600.0))


def test_chunk_sizes_in_whole_pieces_give_the_same_bits(cfg, tmp_path):
    """Chunks of 256 and of 384 rows both run as calls of 128 rows per device: every per-sample value
    is bitwise the same (the chunk size is then only the journal's and the file's granularity)."""
    runs = {}
    for size in (256, 384):
        raw = {
            **cfg,
            "mc": {**cfg["mc"], "samples": 400, "chunk_size": size},
            "simulation": {**cfg["simulation"], "horizon": 1.0, "transient": 0.5},
        }  # 1,000 steps: pieces
        runs[size] = read_mc(
            mmjax.monte_carlo(validate(raw), out=tmp_path / str(size), progress=False, report=False).path
        )
    assert chunks.PIECE_ROWS == 128 and chunks.PIECE_MIN_STEPS <= 1000
    for k, v in runs[256].metrics["ndo"].items():
        np.testing.assert_array_equal(runs[384].metrics["ndo"][k], v, err_msg=k)
    for k, v in runs[256].draws.items():
        np.testing.assert_array_equal(runs[384].draws[k], v, err_msg=k)


@pytest.mark.parametrize("devices", [2, 3])
def test_device_count_does_not_change_a_single_bit(reference_run, tmp_path, devices):
    """The same run on 2 and 3 CPU devices (separate processes: the flag must be set before JAX starts):
    every device runs the same one-chunk program, so every per-sample metric is bitwise equal. Run
    again with the process's compiled functions dropped, it loads the sharded chunk program from the
    program cache instead of tracing it, and gives the same bits."""
    res, data = reference_run
    script = tmp_path / "devices.py"
    script.write_text(
        textwrap.dedent(f"""
        import jax, mmjax, numpy as np
        mmjax.configure()  # the script calls the engine directly: the CLI's runtime (float64)
        from mmjax.config import from_json
        from mmjax.engine import compiled
        assert jax.local_device_count() == {devices}
        for out in ("first", "again"):
            res = mmjax.monte_carlo(from_json({data.cfg.json!r}), out={str(tmp_path)!r} + "/" + out,
                                    progress=False, report=False)
            compiled._CACHE.clear()
        assert res.times.traces == {{"ndo": 0}}, res.times.traces
        # gains committed to one device (as tuned gains, another program's results) are moved to the shards
        from mmjax.engine.compiled import chunk_function
        from mmjax.engine.rows import mc_arguments
        from mmjax.engine.spec import RunSpec
        spec = RunSpec.from_config(from_json({data.cfg.json!r}))
        entry, _ = chunk_function(spec, "ndo")
        gains = jax.device_put(spec.params, jax.devices()[1])
        rows = np.minimum(np.arange({devices} * 16), {len(data.metrics["ndo"]["rms_z1"]) - 1})  # one call
        metrics, _ = entry.fn(*mc_arguments(spec, rows, gains))
        np.save({str(tmp_path)!r} + "/rms_z1.npy", np.asarray(metrics["rms_z1"]))
    """)
    )
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}")
    out = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert len(data.attrs["devices"].split(", ")) == 1
    rows = np.minimum(np.arange(devices * 16), len(data.metrics["ndo"]["rms_z1"]) - 1)
    np.testing.assert_array_equal(np.load(tmp_path / "rms_z1.npy"), data.metrics["ndo"]["rms_z1"][rows])
    for run in ("first", "again"):
        other = read_mc(tmp_path / run / "mc.h5")
        assert len(other.attrs["devices"].split(", ")) == devices
        for k, v in data.metrics["ndo"].items():
            np.testing.assert_array_equal(other.metrics["ndo"][k], v, err_msg=k)


def test_changed_config_never_resumes_into_old_results(cfg, reference_run):
    res, _ = reference_run
    with pytest.raises(ConfigMismatch, match="different config"):
        mmjax.monte_carlo(RAW, overrides=["controller.c1=6"], out=res.path.parent, progress=False)
    assert read_mc(res.path).complete  # untouched


def test_bad_uncertainty_refused_before_compiling():
    with pytest.raises(ConfigError, match=r"uncertainty.params.m9: unknown key; allowed: \['J1'"):
        validate({"uncertainty": {"params": {"m9": {"dist": "uniform", "rel": 0.1}}}})
    with pytest.raises(ConfigError, match=r"uncertainty.params.m1.rel: must be < 1"):
        validate({"uncertainty": {"params": {"m1": {"dist": "uniform", "rel": 1.5}}}})
    with pytest.raises(ConfigError, match=r"uncertainty.payload: expected lo <= hi"):
        validate({"uncertainty": {"payload": [1.0, 0.0]}})
    with pytest.raises(ConfigError, match=r"mc.observers: 'kalman' is not allowed"):
        validate({"mc": {"observers": ["kalman"]}})


def test_replay_reproduces_stored_metrics(reference_run, tmp_path):
    res, data = reference_run
    i = int(np.argmax(data.metrics["ndo"]["rms_total_late"]))  # the worst sample
    r = mmjax.replay(res.path, i, out=tmp_path, figures=False)
    traj, metrics, stored = r.trajectory, r.metrics, r.stored
    for k in ("rms_z1", "rms_total_late", "peak_tau", "chattering", "rms_obs_error", "settling_time"):
        np.testing.assert_allclose(metrics[k], stored[k], rtol=1e-10, err_msg=k)
    assert traj["q"].shape[0] == 20


def _mmjax(*args, cwd):
    return subprocess.Popen(
        [sys.executable, "-m", "mmjax.cli", *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def test_sigkill_mid_run_then_resume_equals_uninterrupted(tmp_path):
    """The ready configs' layout (chunks of 256 in two pieces, two variants, 1,000 steps, a padded last chunk):
    killed mid-run and resumed, and run as two shards merged, it gives the uninterrupted file, draws included."""
    (tmp_path / "kill.toml").write_text(CLI_CFG)
    killed = tmp_path / "killed"
    # the reference first, in this process: its programs go into the session's compilation cache, so the four
    # processes below load them instead of each compiling them again; both shards run concurrently with the run
    # that gets killed
    mmjax.monte_carlo(tmp_path / "kill.toml", out=tmp_path / "ref", progress=False, report=False)
    shards = [_mmjax("mc", "kill.toml", "--out", f"shard{r}", "--shard", f"{r}/2", cwd=tmp_path) for r in (0, 1)]
    proc = _mmjax("mc", "kill.toml", "--out", "killed", cwd=tmp_path)
    journal = killed / "mc.chunks"
    deadline = time.time() + 240
    while time.time() < deadline and len(list(journal.glob("chunk_*.npz"))) < 2:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_done = len(list(journal.glob("chunk_*.npz")))
    assert 2 <= n_done < 6, n_done  # killed mid-way
    if (killed / "mc.h5").exists():  # whatever is there is a readable file
        read_mc(killed / "mc.h5")
    resumed = _mmjax("mc", "kill.toml", "--out", "killed", cwd=tmp_path)
    for p in (resumed, *shards):
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-3000:]
    equal_files(killed / "mc.h5", tmp_path / "ref" / "mc.h5")
    # the shards each hold half; merged they equal the single-process file
    parts = [read_mc(tmp_path / f"shard{r}" / "mc.h5") for r in (0, 1)]
    assert not parts[0].complete and not parts[1].complete
    merged, complete = merge_mc([tmp_path / f"shard{r}" / "mc.h5" for r in (0, 1)], tmp_path / "merged.h5")
    assert complete
    equal_files(merged, tmp_path / "ref" / "mc.h5")
