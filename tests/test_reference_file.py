"""A planner's reference from a file (``reference.kind = "file"``): the cubic spline against scipy's CubicSpline,
its JAX evaluation, the rollout following it, CSV and NPZ alike, and every bad file as one line."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.interpolate import CubicSpline

import mmjax
from mmjax import ConfigError
from mmjax.core.spline import END_CONDITIONS, SplineReference, cubic_spline, spline_reference, spline_values

CHANNELS = ("x", "theta1", "theta2")  # cart2link's
SHORT = {"horizon": 0.4, "transient": 0.2}


def plan(count=21, horizon=0.4, seed=0):
    """Times (not evenly spaced) from 0 to `horizon` and smooth q_d samples of cart2link's 3 channels."""
    rng = np.random.default_rng(seed)
    t = np.sort(np.r_[0.0, rng.uniform(0, horizon, count - 2), horizon])
    q = np.c_[0.2 * np.sin(4 * t), 0.5 * t - 0.3 * t**2, 0.1 * np.cos(7 * t + 0.3)]
    return t, q


def write_csv(path, t, q, header=True):
    head = "time," + ",".join(CHANNELS) if header else ""
    np.savetxt(path, np.c_[t, q], delimiter=",", header=head, comments="")
    return str(path)


@pytest.mark.parametrize("end", END_CONDITIONS)
def test_the_spline_equals_scipys_cubic_spline(end):
    t, q = plan(count=17, seed=3)
    knots, coef = cubic_spline(t, q, end)
    ref = CubicSpline(t, q, bc_type=end)
    tt = np.r_[np.linspace(0.0, 0.4, 801), t]  # between and at the knots
    for k, got in enumerate(spline_values(knots, coef, tt)):
        want = ref(tt, k)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-11 * np.max(np.abs(want)), err_msg=f"{end}, d^{k}")
    # the JAX evaluation (jit, vmapped over time) gives the same numbers as the NumPy one
    rp = SplineReference(jnp.asarray(knots), jnp.asarray(coef))
    r = jax.jit(jax.vmap(lambda s: spline_reference(rp, s)))(jnp.asarray(tt))
    for got, want in zip((r.q, r.qd, r.qdd), spline_values(knots, coef, tt), strict=True):
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-13, atol=1e-13)


def test_not_a_knot_reproduces_a_cubic_and_clamped_starts_at_rest():
    t = np.array([0.0, 0.1, 0.25, 0.3, 0.5, 0.9])
    cubic = np.c_[1 - 2 * t + 3 * t**2 - 4 * t**3]
    q, qd, qdd = spline_values(*cubic_spline(t, cubic, "not-a-knot"), np.array([0.05, 0.7]))
    tt = np.array([0.05, 0.7])
    np.testing.assert_allclose(q[:, 0], 1 - 2 * tt + 3 * tt**2 - 4 * tt**3, rtol=1e-13)
    np.testing.assert_allclose(qd[:, 0], -2 + 6 * tt - 12 * tt**2, rtol=1e-12)
    np.testing.assert_allclose(qdd[:, 0], 6 - 24 * tt, rtol=1e-12)
    _, qd, _ = spline_values(*cubic_spline(t, cubic, "clamped"), np.array([0.0, 0.9]))
    assert np.all(qd == 0)
    _, _, qdd = spline_values(*cubic_spline(t, cubic, "natural"), np.array([0.0, 0.9]))
    np.testing.assert_allclose(qdd, 0, atol=1e-10)


@pytest.fixture(scope="module")
def followed(tmp_path_factory):
    """A simulation of cart2link that tracks a file's reference (clamped), and the spline it follows."""
    folder = tmp_path_factory.mktemp("plan")
    t, q = plan()
    path = write_csv(folder / "plan.csv", t, q)
    cfg = {
        "reference": {"kind": "file", "file": path, "spline": "clamped"},
        "initial": {"q": list(q[0])},
        "simulation": {**SHORT, "dt": 1e-3},
        "output": {"record_every": 1, "compare_without_observer": False},
    }
    res = mmjax.simulate(cfg, write=False, figures=False)
    return folder, t, q, cfg, res


def test_the_rollout_follows_the_files_reference(followed):
    folder, t, q, cfg, res = followed
    tr = res.trajectories["ndo"]
    want = spline_values(*cubic_spline(t, q, "clamped"), np.asarray(tr["t"]))[0]
    np.testing.assert_allclose(np.asarray(tr["q_d"]), want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(tr["q_d"])[0], q[0], atol=1e-15)  # through the samples
    assert np.all(res.metrics["ndo"]["status"] == 0)
    assert float(np.max(np.abs(np.asarray(tr["q"]) - np.asarray(tr["q_d"])))) < 0.05  # it tracks


def test_csv_without_header_and_npz_give_the_same_reference(followed, tmp_path):
    folder, t, q, cfg, res = followed
    spec = mmjax.RunSpec.from_config(mmjax.validate(cfg))
    base = spec.reference_params()
    paths = [write_csv(tmp_path / "bare.csv", t, q, header=False)]
    np.savez(tmp_path / "q.npz", time=t, q=q)
    np.savez(tmp_path / "named.npz", time=t, **{c: q[:, i] for i, c in enumerate(CHANNELS)})
    paths += [str(tmp_path / "q.npz"), str(tmp_path / "named.npz")]
    for p in paths:
        other = mmjax.RunSpec.from_config(mmjax.validate({**cfg, "reference": {**cfg["reference"], "file": p}}))
        np.testing.assert_array_equal(np.asarray(other.reference_params().coef), np.asarray(base.coef))


def test_a_relative_file_is_found_from_the_config_file(followed, tmp_path):
    folder, *_ = followed
    (folder / "run.toml").write_text(
        '[reference]\nkind = "file"\nfile = "plan.csv"\n[simulation]\nhorizon = 0.4\ntransient = 0.2\n'
    )
    cfg = mmjax.engine.spec.resolve_config(str(folder / "run.toml"))
    assert cfg["reference"]["file"] == str(folder / "plan.csv")


def _bad(tmp_path, name, text):
    (tmp_path / name).write_text(text)
    return str(tmp_path / name)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("time,x,theta1\n0,0,0\n", r"line 1: the header names \['time', 'x', 'theta1'\], expected \['time', 'x', "),
        ("0,0,0,0\n0.1,0,0\n", r"line 2: 3 columns, expected 4 \(time and 3 channels"),
        ("0,0,0,0\n0.1,0,a,0\n", r"line 2: not a number"),
        ("0,0,0,0\n0.2,0,0,0\n0.1,0,0,0\n0.4,0,0,0\n", r"times must increase: sample 2 at t = 0.1 s follows t = 0.2 s"),
        ("0,0,0,0\n0.1,0,0,0\n0.2,0,0,0\n0.3,0,0,0\n", r"the samples cover \[0, 0.3\] s; the run needs \[0, 0.4\] s"),
        ("0.1,0,0,0\n0.2,0,0,0\n0.3,0,0,0\n0.4,0,0,0\n", r"the samples cover \[0.1, 0.4\] s"),
        ("0,0,0,0\n0.2,0,0,0\n0.4,0,0,0\n", r"3 samples; the spline needs at least 4"),
        ("0,0,0,0\n0.1,0,nan,0\n0.2,0,0,0\n0.4,0,0,0\n", r"a value that is not finite in sample 1 \(counting from 0\)"),
    ],
)
def test_a_bad_file_is_one_line_naming_it(tmp_path, content, message):
    path = _bad(tmp_path, "plan.csv", content)
    with pytest.raises(ConfigError, match=rf"^reference\.file: {path}: {message}") as e:
        mmjax.validate({"reference": {"kind": "file", "file": path}, "simulation": SHORT})
    assert "\n" not in str(e.value)


def test_bad_keys_and_npz_files(tmp_path):
    t, q = plan()
    path = write_csv(tmp_path / "plan.csv", t, q)
    cases = [
        ({"kind": "file"}, r"^reference\.file: reference\.kind = 'file' needs a file"),
        ({"file": path}, r"^reference\.file: only for reference\.kind = 'file' \(kind is 'sine'\)"),
        ({"kind": "file", "file": path, "spline": "quintic"}, r"^reference\.spline: 'quintic' is not allowed"),
        ({"kind": "file", "file": str(tmp_path / "absent.csv")}, r"absent\.csv: no such file"),
        ({"kind": "file", "file": _bad(tmp_path, "plan.txt", "0,0,0,0")}, r"expected a \.csv or \.npz file"),
    ]
    np.savez(tmp_path / "short.npz", time=t, q=q[:, :2])
    cases.append(({"kind": "file", "file": str(tmp_path / "short.npz")}, r"expected time \(N,\) and q \(N, 3\)"))
    np.savez(tmp_path / "none.npz", t=t, q=q)
    cases.append(({"kind": "file", "file": str(tmp_path / "none.npz")}, r"no array 'time' \(arrays: \['q', 't'\]\)"))
    for ref, message in cases:
        with pytest.raises(ConfigError, match=message) as e:
            mmjax.validate({"reference": ref, "simulation": SHORT})
        assert "\n" not in str(e.value)
