"""The worst-case search: finds the known worst corner, never leaves the box, resumes from its journal,
beats a random batch of the same wall time on a monotone metric; the box and explicit draws reproduce
the sampler; bad [worst] keys are refused in one line."""

import dataclasses

import jax
import numpy as np
import pytest

import mmjax
from mmjax import ConfigError, RunSpec, validate
from mmjax.engine.box import UncertaintyBox, scenario_from_draws
from mmjax.engine.sampling import sampler
from mmjax.jobs.worst import run_worst
from mmjax.search.worst_case import evaluate_points
from mmjax.store.worst import read_worst

# a metric monotone in one mass, the others fixed: the shoulder's RMS torque against the payload mass at
# the end effector (monotone over the box: checked by brute force in the test), so its worst case is a corner
MONOTONE = {
    "run": {"name": "worst_test"},
    "simulation": {"horizon": 0.5, "transient": 0.25},
    "output": {"record_every": 10},
    "mc": {"samples": 64, "chunk_size": 8, "observers": ["ndo"]},
    "uncertainty": {"payload": [0.0, 1.0]},
    "worst": {
        "metric": "rms_tau[theta1]",
        "starts": 4,
        "corner_starts": 0,
        "sobol_starts": 2,
        "steps": 10,
        "steps_per_call": 5,
        "learning_rate": 0.2,
        "polish_steps": 5,
        "converge_tol": 0.01,
    },
}


@pytest.fixture(scope="module")
def searched(tmp_path_factory):
    spec = RunSpec.from_config(validate(MONOTONE))
    out = tmp_path_factory.mktemp("worst")
    run = run_worst(spec, out)
    return spec, out, run, read_worst(run.path)


def test_search_finds_the_known_worst_corner(searched):
    spec, _, _, d = searched
    box = UncertaintyBox.of(spec)
    assert d.names == ["payload"]
    # brute force over the box with the configured law: the metric is monotone in m2, so its worst is a corner
    grid = box.to_physical(np.linspace(0, 1, 9)[:, None])
    values = evaluate_points(spec, box, grid)["rms_tau"][:, 1]
    steps = np.diff(values)
    assert np.all(steps > 0) or np.all(steps < 0)
    corner = 1.0 if steps[0] > 0 else 0.0
    assert d.worst["u"][0] == corner
    assert d.worst["x"][0] == corner  # kg
    assert float(d.worst["value"]) == pytest.approx(values.max(), rel=1e-12)
    # every start climbs to it (interior starts only: no start was put on a corner)
    assert not any(k == "corner" for k in d.starts["kind"])
    assert np.all((d.starts["u0"] > 0) & (d.starts["u0"] < 1))
    assert int(d.attrs["n_converged"]) == len(d.starts["kind"])


def test_search_never_leaves_the_box(searched):
    spec, _, _, d = searched
    u = d.history["u"]
    assert u.shape == (10, 4, 1)
    assert np.all((u >= 0) & (u <= 1)) and np.all((d.starts["u"] >= 0) & (d.starts["u"] <= 1))
    assert np.any((u[-1] == 0.0) | (u[-1] == 1.0))  # it pressed against a bound and stayed on it
    lo, hi = d.box["lo"], d.box["hi"]
    assert np.all((d.worst["x"] >= lo) & (d.worst["x"] <= hi))


def test_worst_case_beats_a_random_batch_of_the_same_wall_time_and_resumes(searched):
    spec, out, run, d = searched
    b = d.baseline
    assert len(b) >= 8 and np.all(np.isfinite(b))
    assert float(d.worst["value"]) >= b.max() - 1e-12  # the metric is monotone: no random draw is worse
    assert set(d.trajectory) >= {"t", "q", "tau"} and d.trajectory["tau"].shape[1] == 3
    again = read_worst(run_worst(spec, out).path)  # every phase from the journal: the same file
    assert float(again.worst["value"]) == float(d.worst["value"])
    np.testing.assert_array_equal(again.starts["u"], d.starts["u"])


def test_box_draws_reproduce_the_sampler():
    spec = RunSpec.from_config(validate({"uncertainty": {
        "payload": [0.0, 1.0], "params": {"m1": {"dist": "normal", "rel": 0.1}},
        "viscous": [0.0, 0.1], "q0": [0.01, 0.0, 0.02],
        "disturbance": {"multisine": {"modes": 2, "amplitude": [0, 0.5], "frequency": [0.5, 5.0]},
                        "bias": [-1.0, 1.0]}}}))  # fmt: skip
    box = UncertaintyBox.of(spec)
    assert "param_m1" in box.names and "payload" in box.names and "q0[0]" in box.names and "q0[1]" not in box.names
    sc, draws = sampler(spec)(5)
    again = dataclasses.replace(scenario_from_draws(spec, draws), noise_key=sc.noise_key)
    for a, b in zip(jax.tree.leaves(sc), jax.tree.leaves(again), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    x = np.array([float(np.asarray(draws[k]).ravel()[j]) for k, j in box.slots])
    assert np.all((x >= box.lo) & (x <= box.hi))  # every Monte Carlo draw lies in the box


@pytest.mark.parametrize("worst, message", [
    ({"starts": 0}, "worst.starts"),
    ({"metric": "rms_foo"}, "worst.metric: unknown metric 'rms_foo'"),
    ({"metric": "rms_tau[wrist]"}, "worst.metric: unknown channel 'wrist'"),
    ({"steps": 15}, "worst.steps: must be a multiple of worst.steps_per_call"),
    ({"corner_starts": 30}, "worst.corner_starts + worst.sobol_starts"),
    ({"speed": 1}, "worst.speed: unknown key"),
    ({"checkpoint_every": 2.5}, 'worst.checkpoint_every: expected "auto" or a non-negative integer'),
])  # fmt: skip
def test_bad_worst_keys_are_refused_in_one_line(worst, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]").replace("+", r"\+")) as e:
        validate({"worst": worst})
    assert "\n" not in str(e.value)


def test_worst_file_opens_in_xarray_and_has_an_html_report(searched):
    from test_xarray import open_checked

    _, out, run, d = searched
    tree = open_checked(run.path)
    assert tree["history/u"].dims == ("step", "start", "parameter")
    assert tree["parameter"].values.tolist() == d.names
    assert tree["replay/q"].dims == ("t", "channel")
    files = mmjax.report(run.path, out / "report", formats="html")
    page = (out / "report" / "report.html").read_text()
    assert out / "report" / "report.html" in files and "Worst case" in page and "payload" in page
    assert page.count("<img") == len([f for f in files if f.suffix == ".png"])
