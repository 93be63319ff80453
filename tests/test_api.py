"""The Python API: what each job returns, read back from its file, and the runtime it sets up."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import mmjax
from mmjax.analysis.failure import failure_probability
from mmjax.analysis.statistics import batch_statistics
from mmjax.domain.catalog import STATISTICS

RAW = {
    "run": {"name": "api", "seed": 3},
    "simulation": {"horizon": 0.2, "transient": 0.1},
    "mc": {"samples": 24, "chunk_size": 16, "observers": ["ndo"], "failure": "rms_z1_late[theta2] > 1e-4"},
    "uncertainty": {"params": {"m2": {"dist": "uniform", "rel": 0.3}}, "payload": [0.0, 1.0]},
}


@pytest.fixture(scope="module")
def mc(tmp_path_factory):
    return mmjax.monte_carlo(RAW, out=tmp_path_factory.mktemp("api"), progress=False, report=False)


def test_monte_carlo_result_holds_arrays_units_statistics_and_failure(mc):
    assert mc.complete and mc.path.name == "mc.h5" and mc.times.chunks_run == 2
    m = mc.metrics["ndo"]
    assert m["rms_z1_late"].shape == (24, 3) and mc.draws["payload"].shape == (24,)
    assert mc.units("rms_z1_late") == "m, rad, rad" and mc.units("peak_tau") == "N, N m, N m"
    assert mc.units("settling_time") == "s" and mc.units("payload") == "kg"
    # the statistics and P(failure) are those of the per-sample arrays
    st = batch_statistics(m["rms_total_late"])
    for i, name in enumerate(STATISTICS):
        assert mc.statistics["ndo"]["rms_total_late"][name] == st[i]
    est = failure_probability(m, mc.failure_spec, 0.95, channels=mc.channels.names)
    assert mc.failure["ndo"] == est and est.n == 24 and est.lo <= est.p_hat <= est.hi
    assert mc.config.mc.failure == "rms_z1_late[theta2] > 1e-4"
    prov = mc.provenance
    assert prov["jax_version"] and prov["seed"] == 3 and prov["jax_enable_x64"] is True
    assert "xla_cpu_use_multi_output_fusion" in prov["xla_flags"]
    assert mc.worst("rms_total_late") == int(np.argmax(m["rms_total_late"]))
    assert "P(rms_z1_late[theta2] > 1e-4)" in mc.summary()


def test_load_gives_the_same_result_and_a_rerun_resumes_nothing(mc):
    again = mmjax.load(mc.path)
    assert type(again) is type(mc) and again.failure == mc.failure
    np.testing.assert_array_equal(again.metrics["ndo"]["rms_z1"], mc.metrics["ndo"]["rms_z1"])
    rerun = mmjax.monte_carlo(RAW, out=mc.path.parent, progress=False, report=False)
    assert rerun.times.chunks_run == 0 and rerun.failure == mc.failure


def test_config_may_be_a_toml_path_and_overrides_apply(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text("[simulation]\nhorizon = 0.1\ntransient = 0.05\n[output]\nrecord_every = 1\n")
    sim = mmjax.simulate(toml, overrides=["controller.c1=7"], out=tmp_path / "o", figures=False)
    assert sim.config.controller.values["c1"] == (7.0,) * 3
    assert sim.trajectories["ndo"]["q"].shape == (100, 3) and set(sim.metrics) == {"ndo", "none"}
    assert sim.path == tmp_path / "o" / "simulate.h5"
    assert mmjax.load(sim.path).metrics["ndo"]["rms_z1"].tolist() == sim.metrics["ndo"]["rms_z1"].tolist()


def test_bad_input_refused_before_anything_runs(tmp_path):
    with pytest.raises(mmjax.ConfigError, match="samples: expected a positive integer"):
        mmjax.monte_carlo(RAW, samples=0, out=tmp_path)
    with pytest.raises(mmjax.ConfigError, match="no \\[tune\\] section"):
        mmjax.tune(RAW, out=tmp_path)
    with pytest.raises(mmjax.ConfigError, match="config: expected a dict, a TOML path or None"):
        mmjax.simulate(42)
    assert not any(tmp_path.iterdir())


def test_import_mmjax_changes_no_jax_setting_and_configure_uses_every_core_as_the_cli_does():
    """`import mmjax`, and a job run through the API, leave the process's JAX as it was (float32 by default,
    no XLA_FLAGS, one CPU device, no compilation cache) while the job itself runs in float64;
    `mmjax.configure()` sets the process up as the CLI does (a device per core, float64, XLA flags, cache)."""
    facts = (
        "[jax.local_device_count(), jax.config.jax_enable_x64, os.environ.get('XLA_FLAGS'), "
        "jax.config.jax_compilation_cache_dir]"
    )
    job = (
        "r = mmjax.simulate(overrides={'simulation.horizon': 0.02, 'simulation.transient': 0.01, "
        "'output.record_every': 1}, write=False)"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MMJAX_CPU_DEVICES", "XLA_FLAGS")}

    def run(code, env=env, after_import=False):
        """The facts after `code` in a fresh process (and before it, after `import mmjax`: that starts JAX)."""
        show = f"print(json.dumps({facts}))"
        code = f"import json, os, jax, mmjax; {show + ';' if after_import else ''} {code}; {show}"
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr[-2000:]
        facts_seen = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("[")]
        assert len(facts_seen) == 1 + after_import, out.stdout
        return facts_seen if after_import else facts_seen[0]

    job_ran = run(f"{job}; assert str(r.metrics['ndo']['rms_z1'].dtype) == 'float64'", after_import=True)
    assert job_ran == [[1, False, None, None]] * 2  # after the import, and after the job
    n, x64, flags, cache = run("mmjax.configure()")
    assert (n, x64) == (os.cpu_count(), True) and "xla_cpu_use_multi_output_fusion" in flags and cache
    assert run("mmjax.configure()", dict(env, MMJAX_CPU_DEVICES="3"))[:2] == [3, True]
