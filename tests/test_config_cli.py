"""Config validation (refused before anything compiles) and the CLI end to end."""

import json
import math

import h5py
import numpy as np
import pytest

from mmjax import validate
from mmjax.cli import main
from mmjax.config import ConfigError, apply_overrides, from_json, to_json


@pytest.mark.parametrize(
    "raw, match",
    [
        (
            {"controller": {"gain": 1.0}},
            r"controller.gain: unknown key; allowed: \['allow_unstable', 'c1'",
        ),
        ({"contoller": {}}, r"contoller: unknown section; allowed:"),
        ({"controller": {"c1": "fast"}}, r"controller.c1: expected a number, got str"),
        ({"controller": {"c1": -1.0}}, r"controller.c1: must be a positive finite number"),
        (
            {"controller": {"k": [1.0, 2.0]}},
            r"controller.k: expected a number or a list of 3 numbers",
        ),
        (
            {"controller": {"switching": "smooth"}},
            r"controller.switching: 'smooth' is not allowed; allowed: \['sat', 'sign', 'tanh'\]",
        ),
        (
            {"model": {"params": {"m1": -2.0}}},
            r"model.params.m1: must be a positive finite number, got -2.0",
        ),
        (
            {"model": {"params": {"mass": 2.0}}},
            r"model.params.mass: unknown parameter of cart2link",
        ),
        ({"model": {"name": "crane"}}, r"model.name: 'crane' is not allowed"),
        ({"observer": {"L0": [1.0, -1.0, 1.0]}}, r"observer.L0\[1\]: must be a positive"),
        (
            {"simulation": {"horizon": 1.0005}},
            r"simulation.horizon: must be a whole number of steps",
        ),
        ({"simulation": {"dtype": "float16"}}, r"simulation.dtype: 'float16' is not allowed"),
        (
            {"output": {"record_every": 3}},
            r"output.record_every: must divide the number of steps 10000",
        ),
        (
            {"controller": {"h": 0.01, "c1": 1.0, "k": 1.0}},
            r"controller: stability condition h \(c1 \+ k\) > 1/4 fails",
        ),
        (
            {"output": {"compare_without_observer": 1}},
            r"output.compare_without_observer: expected true or false",
        ),
    ],
)
def test_bad_config_refused_with_key_and_allowed(raw, match):
    with pytest.raises(ConfigError, match=match):
        validate(raw)


def test_overrides_and_defaults():
    cfg = validate(apply_overrides({}, ["controller.c1=8", "observer=none", "simulation.tau_max=[1e3, 1e2, 50]"]))
    assert cfg["controller"]["c1"] == [8.0] * 3
    assert cfg["observer"]["kind"] == "none"
    assert cfg["simulation"]["tau_max"] == [1e3, 1e2, 50.0]
    assert validate()["simulation"]["tau_max"] == [math.inf] * 3
    assert from_json(to_json(cfg)) == cfg
    with pytest.raises(ConfigError, match="expected section.key=value"):
        apply_overrides({}, ["controller.c1"])


def test_cli_bad_config_exits_2_with_message(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller]\nc1 = -3.0\n")
    out = tmp_path / "out"
    assert main(["simulate", "--config", str(bad), "--out", str(out)]) == 2
    assert "controller.c1: must be a positive finite number, got -3.0" in capsys.readouterr().err
    assert not out.exists()  # refused before anything ran or was written


def test_cli_short_run_writes_hdf5(tmp_path, capsys):
    cfg = tmp_path / "short.toml"
    cfg.write_text('[simulation]\nhorizon = 0.5\ntransient = 0.25\n[run]\nname = "short"\n')
    out = tmp_path / "run"
    assert main(["simulate", "--config", str(cfg), "--out", str(out), "--set", "controller.c1=6"]) == 0
    printed = capsys.readouterr().out
    assert "tracking RMS" in printed and "compile" in printed
    with h5py.File(out / "simulate.h5", "r") as f:
        stored = json.loads(f.attrs["config"])
        assert stored["controller"]["c1"] == [6.0] * 3
        assert f.attrs["jax_version"] and f.attrs["git_commit"]
        assert {k for k in f if isinstance(f[k], h5py.Group)} == {"ndo", "none"}  # beside the dimensions
        assert f["channel"].asstr()[()].tolist() == ["x", "theta1", "theta2"]
        t = f["ndo/t"][:]
        q, q_d = f["ndo/q"][:], f["ndo/q_d"][:]
        assert t.shape == (50,) and q.shape == (50, 3)
        assert f["ndo/q"].attrs["units"] == "m, rad, rad"
        np.testing.assert_allclose(q_d[:, 1], np.sin(t), atol=1e-12)
        rms = np.sqrt(np.mean((q[25:] - q_d[25:]) ** 2, axis=0))
        # metric stored = metric recomputed from the (decimated) trajectory, to sampling accuracy
        np.testing.assert_allclose(f["ndo/metrics/rms_z1_late"][:], rms, rtol=0.3)
        assert f["none/metrics/rms_z1_late"][1] > 10 * f["ndo/metrics/rms_z1_late"][1]
    for name in ("fig2_tracking.png", "fig3_control.png", "fig4_disturbance.png"):
        assert (out / name).stat().st_size > 10_000
