"""The worst-case search: finds the known worst corner, never leaves the box, resumes from its journal,
beats a random batch of the same wall time on a monotone metric; on a multimodal box it reaches the
brute-force worst and never reports less than its own baseline, the worst of every evaluated point with
its origin; phases wrap; the box and explicit draws reproduce the sampler; bad [worst] keys are refused
in one line."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mmjax
from mmjax import ConfigError, RunSpec, validate
from mmjax.engine.box import UncertaintyBox, scenario_from_draws
from mmjax.engine.sampling import sampler
from mmjax.jobs.worst import run_worst
from mmjax.search.worst_case import (
    FINAL_RATE,
    STEP_MAX,
    ascent_function,
    ascent_start,
    clip_to_box,
    evaluate_points,
    polish_starts,
    run_ascent,
)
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
    assert np.all((d.starts["u"] == 0.0) | (d.starts["u"] == 1.0))  # every slot pressed against the bound
    # a run on the bound finds nothing higher: its step shrinks until it is spent and its slot restarts
    assert d.history["restart"].any() and np.all(d.starts["restarts"] == d.history["restart"].sum(0))
    assert np.all(d.history["lr"] <= STEP_MAX) and d.history["lr"].min() < 0.2 * 2 * FINAL_RATE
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
    spec = RunSpec.from_config(
        validate(
            {
                "uncertainty": {
                    "payload": [0.0, 1.0],
                    "params": {"m1": {"dist": "normal", "rel": 0.1}},
                    "viscous": [0.0, 0.1],
                    "q0": [0.01, 0.0, 0.02],
                    "disturbance": {
                        "multisine": {"modes": 2, "amplitude": [0, 0.5], "frequency": [0.5, 5.0]},
                        "bias": [-1.0, 1.0],
                    },
                }
            }
        )
    )
    box = UncertaintyBox.of(spec)
    assert "param_m1" in box.names and "payload" in box.names and "q0[0]" in box.names and "q0[1]" not in box.names
    sc, draws = sampler(spec)(5)
    again = dataclasses.replace(scenario_from_draws(spec, draws), noise_key=sc.noise_key)
    for a, b in zip(jax.tree.leaves(sc), jax.tree.leaves(again), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    x = np.array([float(np.asarray(draws[k]).ravel()[j]) for k, j in box.slots])
    assert np.all((x >= box.lo) & (x <= box.hi))  # every Monte Carlo draw lies in the box


@pytest.mark.parametrize(
    "worst, message",
    [
        ({"starts": 0}, "worst.starts"),
        ({"metric": "rms_foo"}, "worst.metric: unknown metric 'rms_foo'"),
        ({"metric": "rms_tau[wrist]"}, "worst.metric: unknown channel 'wrist'"),
        ({"steps": 15}, "worst.steps: must be a multiple of worst.steps_per_call"),
        ({"corner_starts": 30}, "worst.corner_starts + worst.sobol_starts"),
        ({"speed": 1}, "worst.speed: unknown key"),
        ({"checkpoint_every": 2.5}, 'worst.checkpoint_every: expected "auto" or a non-negative integer'),
        ({"screen": -1}, 'worst.screen: expected "auto" or a non-negative integer'),
    ],
)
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


# A multimodal box: the phase of a 70 rad/s sine of 5 N (N·m) on each channel and the payload, over 0.3 s
# (the late window 0.2 s: about two periods). Over the phases the target has several local maxima at every
# payload (counted on the brute-force grid below), pairs of them of about the same height.
MULTIMODAL = {
    "run": {"name": "worst_multimodal"},
    "simulation": {"horizon": 0.3, "transient": 0.1},
    "output": {"record_every": 10},
    "mc": {"samples": 64, "chunk_size": 64, "observers": ["ndo"]},
    "uncertainty": {
        "payload": [0.0, 1.0],
        "disturbance": {"multisine": {"modes": 1, "amplitude": [5.0, 5.0], "frequency": [70.0, 70.0]}},
    },
    "worst": {
        "metric": "rms_total_late",
        "starts": 8,
        "corner_starts": 2,
        "sobol_starts": 0,
        "steps": 20,
        "steps_per_call": 10,
        "polish_steps": 10,
        "converge_tol": 0.01,
    },
}


@pytest.fixture(scope="module")
def multimodal(tmp_path_factory):
    spec = RunSpec.from_config(validate(MULTIMODAL))
    run = run_worst(spec, tmp_path_factory.mktemp("worst_multimodal"))
    return spec, read_worst(run.path)


@pytest.fixture(scope="module")
def brute_force(multimodal):
    """The target on a grid of the box (16^3 phases, the seam included, x 5 payloads), configured law:
    (u (16, 16, 16, 5, 4), value (16, 16, 16, 5))."""
    spec, _ = multimodal
    box = UncertaintyBox.of(spec)
    axes = [np.arange(16) / 16 if p else np.linspace(0, 1, 5) for p in box.periodic]
    u = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    value = evaluate_points(spec, box, box.to_physical(u.reshape(-1, box.d)))["rms_total_late"]
    return u, value.reshape(u.shape[:-1])


def test_multimodal_worst_is_the_brute_force_worst_and_at_least_its_baseline(multimodal, brute_force):
    spec, d = multimodal
    box = UncertaintyBox.of(spec)
    assert d.names == ["multisine_phase[0,0]", "multisine_phase[1,0]", "multisine_phase[2,0]", "payload"]
    assert box.periodic.tolist() == [True, True, True, False]
    u, v = brute_force
    # multimodal: local maxima over the phase grid (periodic neighbours) at the worst payload and more at the
    # lightest, all of those far below the worst
    peaks = []
    for vp in (v[..., -1], v[..., 0]):
        peak = np.ones(vp.shape, bool)
        for ax in range(3):
            for s in (-1, 1):
                peak &= vp > np.roll(vp, s, ax)
        peaks.append(vp[peak])
    assert v.max() == peaks[0].max() and len(peaks[0]) >= 2 and len(peaks[1]) >= 4
    assert peaks[1].max() < 0.8 * v.max()
    worst = float(d.worst["value"])
    assert worst >= d.baseline.max()  # never below its own same-wall-time random baseline
    assert worst >= v.max() * (1 - 1e-4)  # reaches the brute-force worst (up to the grid's resolution)
    assert d.worst["u"][3] == 1.0  # the heaviest payload, as the brute force
    assert np.all((d.history["u"][..., :3] >= 0) & (d.history["u"][..., :3] < 1))  # phases wrap: never 2π


def test_reported_worst_is_the_worst_of_every_evaluated_point_with_its_origin(multimodal):
    _, d = multimodal
    ev, w = d.evaluated, d.worst
    origin = np.array(ev["origin"])
    kinds = d.starts["kind"]
    n_screen = int(d.attrs["screen"])
    assert n_screen == 64  # worst.screen = "auto": 16 per coordinate, a power of 2
    assert kinds == ["corner"] * 2 + ["screen"] * 6  # the payload's two corners, the best screened points
    assert sorted(d.starts["u0"][:2, 3]) == [0.0, 1.0]
    assert origin.tolist() == (
        ["screen"] * n_screen + [f"ascent:{k}" for k in kinds] + ["baseline"] * len(d.baseline) + ["polish"] * 8
    )
    np.testing.assert_array_equal(ev["value"][origin == "baseline"], d.baseline)
    np.testing.assert_array_equal(ev["value"][n_screen : n_screen + 8], d.starts["value"])
    i = int(w["evaluated"])
    assert ev["value"][i] == np.max(ev["value"]) == float(w["value"])
    assert w["origin"] == origin[i]
    np.testing.assert_array_equal(ev["u"][i], w["u"])
    assert np.all((ev["u"] >= 0) & (ev["u"] <= 1))
    # converged: within converge_tol of the reported worst, whatever found it
    tol = float(d.attrs["converge_tol"])
    assert int(d.attrs["n_converged"]) == int(np.sum(d.starts["value"] >= float(w["value"]) * (1 - tol))) >= 1
    np.testing.assert_array_equal(d.starts["converged"], d.starts["value"] >= float(w["value"]) * (1 - tol))


def test_phases_wrap_and_an_ascent_settles_on_a_maximum_across_the_seam():
    spec = RunSpec.from_config(
        validate(
            {
                "uncertainty": {
                    "payload": [0.0, 1.0],
                    "disturbance": {"multisine": {"modes": 1, "amplitude": [1.0, 1.0], "frequency": [1.0, 2.0]}},
                }
            }
        )
    )
    box = UncertaintyBox.of(spec)
    phase = np.array([n.startswith("multisine_phase") for n in box.names])
    assert box.periodic.tolist() == phase.tolist() and phase.sum() == 3 and box.d == 7
    for u, wrapped, clipped in ((1.25, 0.25, 1.0), (-0.25, 0.75, 0.0), (1.0, 0.0, 1.0)):
        np.testing.assert_array_equal(np.asarray(box.project(jnp.full(7, u))), np.where(phase, wrapped, clipped))
    assert box.distance(np.full(7, 0.02) * phase, np.full(7, 0.98) * phase) == pytest.approx(np.sqrt(3) * 0.04)

    # one coordinate whose maximum (u = 0.02) sits just past the seam from the start (u = 0.9)
    def value(u, gains):
        return jnp.cos(2 * jnp.pi * (u[0] - 0.02))

    u0, lr0 = np.array([[0.9]]), np.full((1, 1), 0.05)
    ends = {}
    for name, project in (("wrap", lambda u: jnp.mod(u, 1.0)), ("clip", clip_to_box)):
        fn = ascent_function(value, 10, project=project)
        state, h, *_ = run_ascent(fn, ascent_start(u0, lr0), None, lr0, np.zeros((0, 1)), 60, 10, (name,))
        ends[name] = state, h["value"][:, 0]
    state, values = ends["wrap"]
    assert abs(float(state.best_u[0, 0]) - 0.02) < 1e-3 and float(state.best_value[0]) > 1 - 1e-5
    assert np.all(np.abs(values[-10:] - 1) < 1e-3)  # the step shrank: the last steps stay on the maximum
    assert np.all((np.asarray(state.u) >= 0) & (np.asarray(state.u) < 1))
    state, _ = ends["clip"]
    assert float(state.best_u[0, 0]) == 1.0 and float(state.best_value[0]) < 0.993  # stopped at the edge


# --------------------------------------------------------------------------- the ascent on known functions


def peaks(u, gains=None):
    """A cheap function on [0, 1]^2 with a known maximum: a narrow peak of height 2 at (0.8, 0.3) (width
    0.03) on a landscape of broad bumps of height ≤ 0.5 (the global maximum 2 + bump(0.8, 0.3) ≈ 2.0)."""
    x = u - jnp.array([0.8, 0.3])
    return 2 * jnp.exp(-jnp.sum(x**2) / 0.002) + 0.5 * jnp.sin(6 * u[0]) * jnp.cos(5 * u[1])


@pytest.fixture(scope="module")
def peaks_ascent():
    return ascent_function(peaks, 10)


def test_every_run_climbs_monotonically_and_never_ends_below_its_start(peaks_ascent):
    rng = np.random.default_rng(1)
    u0, lr0 = rng.uniform(size=(6, 2)), np.full((6, 1), 0.05)
    start = np.asarray(jax.vmap(peaks)(jnp.asarray(u0)))
    state, h, *_ = run_ascent(peaks_ascent, ascent_start(u0, lr0), None, lr0, np.zeros((0, 2)), 40, 10, ("p",))
    assert np.all(np.asarray(state.best_value) >= start) and np.all(np.asarray(state.best_value) > start + 1e-3)
    # the best so far of each slot never drops, and the step only grows after a step that climbed
    best = np.maximum.accumulate(h["value"], 0)
    assert np.all(np.diff(best, axis=0) >= 0)
    grew = np.diff(h["lr"], axis=0) > 0
    climbed = h["value"][:-1] >= best[:-1]  # the evaluation that set the step after it
    assert np.all(climbed[grew])
    assert np.all(h["lr"] <= STEP_MAX) and h["lr"].max() > 0.05 and not h["restart"].any()  # no pool: no restart


def test_spent_runs_restart_from_the_pool_and_find_the_narrow_peak(peaks_ascent):
    # two slots started on broad bumps far from the peak; the pool: a coarse grid ranked by value, as a screen
    g = (np.arange(8) + 0.5) / 8
    pool = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    pool = pool[np.argsort(-np.asarray(jax.vmap(peaks)(jnp.asarray(pool))))]
    u0, lr0 = np.array([[0.1, 0.9], [0.3, 0.1]]), np.full((2, 1), 0.05)
    state, h, *_ = run_ascent(peaks_ascent, ascent_start(u0, lr0), None, lr0, pool, 100, 10, ("p",), pool_rows=64)
    restarts = np.asarray(state.restarts)
    assert restarts.sum() >= 1 and int(state.next_pool) == restarts.sum()
    assert np.all(h["lr"][h["restart"]] < FINAL_RATE * 0.05 * (1 / 0.5))  # a slot restarts only once spent
    assert float(np.max(state.best_value)) > 1.9  # the narrow peak (the pool's best point lies at its foot)
    # the same budget without restarts stays on the bumps
    alone, *_ = run_ascent(
        peaks_ascent, ascent_start(u0, lr0), None, lr0, np.zeros((0, 2)), 100, 10, ("p",), pool_rows=64
    )
    assert float(np.max(alone.best_value)) < 0.6


def test_the_polish_starts_from_the_best_point_found_anywhere(peaks_ascent):
    """A random baseline's best point is at the foot of the peak, above everything the search found: the
    polish starts there (the baseline included) and climbs strictly above it."""
    box = UncertaintyBox(("a", "b"), np.zeros(2), np.ones(2), np.full(2, np.nan), {}, (("a", 0), ("b", 0)))
    rng = np.random.default_rng(3)
    search_u = np.array([[0.1, 0.9], [0.3, 0.1]])  # the slots' best points, on the bumps
    base_u = np.concatenate([rng.uniform(size=(31, 2)), [[0.77, 0.32]]])
    found_u = np.concatenate([search_u, base_u])
    found = np.asarray(jax.vmap(peaks)(jnp.asarray(found_u)))
    assert found.argmax() == len(found) - 1  # the baseline's sample at the foot of the peak is the best found
    starts, rest = polish_starts(box, found_u, found, 2, 64)
    np.testing.assert_array_equal(starts[0], [0.77, 0.32])
    lr0 = np.full((2, 1), 0.01)
    state, *_ = run_ascent(peaks_ascent, ascent_start(starts, lr0), None, lr0, rest, 20, 10, ("p",), pool_rows=64)
    assert float(np.max(state.best_value)) > found.max() + 0.1  # strictly above the best found, baseline's included
