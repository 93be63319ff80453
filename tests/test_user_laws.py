"""A user's law, as the guide shows it (docs/guide/laws.md), through every job from the CLI with --plugin."""

import re
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

import mmjax
from mmjax.cli import main
from mmjax.core.law import CONTROLLERS

LAWS_PAGE = Path(__file__).resolve().parents[1] / "docs" / "guide" / "laws.md"

# the guide's user controller, as a plugin module (the test checks the guide shows this very code)
PLUGIN = '''\
"""pd_ff: PD with the model's gravity and the reference acceleration fed forward (a user's law)."""
import mmjax
from mmjax.core.linalg import matvec


def control(p, x, terms, q, qd, ref, d_hat):
    """τ = M̂ (q̈_d − kp e − kd ė) + Ĝ − d̂, e = q − q_d; s = ė + (kp / kd) e for the figures; no state."""
    e, ed = q - ref.q, qd - ref.qd
    tau = matvec(terms.mass, ref.qdd - p["kp"] * e - p["kd"] * ed) + terms.gravity - d_hat
    return tau, ed + p["kp"] / p["kd"] * e, x


mmjax.register_controller(mmjax.Controller(
    name="pd_ff",
    params=(mmjax.Param("kp", 100.0, "1/s^2", doc="position gain"),
            mmjax.Param("kd", 20.0, "1/s", doc="velocity gain")),
    control=control,
    doc="PD with gravity compensation and acceleration feedforward",
))
'''


def test_the_guide_shows_the_plugin_law():
    text = LAWS_PAGE.read_text()
    assert PLUGIN.split('"""', 2)[2].strip() in text  # the code below the module docstring


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    (tmp_path / "utest_pd_ff.py").write_text(PLUGIN)
    CONTROLLERS.pop("pd_ff", None)  # the guide's block (tests/test_readme.py) may have registered its own
    yield tmp_path
    CONTROLLERS.pop("pd_ff", None)
    sys.modules.pop("utest_pd_ff", None)


def test_a_user_law_runs_through_every_job_from_the_cli(plugin, capsys):
    """--plugin: Monte Carlo, a sweep over its kp, a tuning of kp and kd, a worst-case search."""
    cfg = plugin / "pd_ff.toml"
    cfg.write_text(
        '[run]\nname = "pd_ff"\n[controller]\nlaw = "pd_ff"\n[observer]\nkind = "ndo"\n'
        "[simulation]\nhorizon = 0.3\ntransient = 0.15\n[output]\nrecord_every = 10\n"
        '[mc]\nsamples = 8\nchunk_size = 8\nobservers = ["ndo"]\n'
        "[uncertainty]\npayload = [0.0, 1.0]\n"
        '[sweep]\n[[sweep.axes]]\nname = "kp"\nvalues = [50.0, 200.0]\n'
        '[tune]\ngains = ["kp", "kd"]\nper_channel = false\nsteps = 2\nsteps_per_call = 1\ntrain_samples = 2\n'
        "val_samples = 4\nval_curve_samples = 2\n"
        '[worst]\nmetric = "rms_z1_late[theta2]"\nstarts = 2\ncorner_starts = 0\nsobol_starts = 1\nsteps = 2\n'
        "steps_per_call = 1\npolish_steps = 0\nbaseline = false\n"
    )
    out = plugin / "out"
    for job in ("mc", "sweep", "tune", "worst"):
        rc = main(["--plugin", "utest_pd_ff", job, str(cfg), "--out", str(out / job), "-q"])
        captured = capsys.readouterr()
        assert rc == 0, f"{job}: {captured.err}"
    mc = mmjax.load(out / "mc" / "mc.h5")
    assert mc.config.controller.name == "pd_ff" and mc.config.controller.values["kp"] == (100.0,) * 3
    assert np.all(np.asarray(mc.metrics["ndo"]["status"]) == 0)
    assert np.all(np.asarray(mc.metrics["ndo"]["rms_z1_late"]) < 0.05)  # it tracks: |z1(0)| is 0, |ż1(0)| 1
    sw = mmjax.load(out / "sweep" / "sweep.h5")
    np.testing.assert_allclose(sw.data.gains["kp"][:, 0], [50.0, 200.0])
    with h5py.File(out / "tune" / "tune.h5") as f:
        assert list(f.attrs["tuned"]) == ["kp", "kd"] and "1/s^2" in f["gains/tuned/kp"].attrs["units"]
        assert re.fullmatch(r"pd_ff", str(f.attrs["train_law"]))
    assert (out / "worst" / "worst.h5").exists()
