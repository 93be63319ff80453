"""Gain tuning: config checks, the stability reparameterization, CVaR, gradients vs finite differences,
a known optimum, bounded memory, the divergence guard, and the `mmjax tune` job end to end.

The 1-DOF problems use a free point mass (registered for this module only): its closed loop with the
exact model is linear, so the optimum is known in closed form and compiles are cheap.
"""

import dataclasses
import math
import os
import tomllib

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from mmjax import ConfigError, RunSpec, validate
from mmjax.config import Config, to_toml
from mmjax.core.adjoint import AUTO_BYTES_PER_SAMPLE
from mmjax.core.control import SMC, sliding_mode
from mmjax.core.disturbance import Disturbance
from mmjax.core.loop import Plant, Scenario, System
from mmjax.core.models import MODELS, Model, register_model
from mmjax.core.observer import NDO, NO_OBSERVER
from mmjax.core.pytree import pytree_dataclass
from mmjax.core.reference import SineReference
from mmjax.engine.sampling import SharedBatch, draw_samples
from mmjax.search.tuning import (
    GainParam,
    Objective,
    Problem,
    Reference,
    cvar,
    loss_fn,
    make_problem,
    tune_gains,
    value_and_grad,
)
from mmjax.search.tuning.loss import batch_metrics
from mmjax.search.tuning.objective import normalizer, reduce_costs, sample_costs
from mmjax.store.tune import read_tune

TANH_SMC = sliding_mode("tanh")


@pytree_dataclass
class MassParams:
    m: jnp.ndarray


MASS = Model(
    name="tune_test_mass",
    n=1,
    nominal=MassParams(jnp.asarray(1.0)),
    mass_matrix=lambda p, q: p.m * jnp.ones((1, 1), q.dtype),
    coriolis_force=lambda p, q, qd: jnp.zeros_like(qd),
    gravity=lambda p, q: jnp.zeros_like(q),
    channels=("x",),
    units=("m",),
    torque_units=("N",),
)


@pytest.fixture(scope="module", autouse=True)
def mass_model():
    register_model(MASS)
    yield MASS
    MODELS.pop(MASS.name, None)


def mass_scenario(v0=1.0, mass=1.0):
    """Free mass, exact nominal model, q_d = 0, q(0) = 0, q̇(0) = v0, no disturbance."""
    z, e = jnp.zeros((1,)), jnp.zeros((1, 0))
    p = MassParams(jnp.asarray(mass))
    plant = Plant(p, z, z, Disturbance(z, e, e, e, e, e), jnp.full((1,), jnp.inf), z, z)
    ref = SineReference(z, jnp.ones((1,)), z, z)
    return Scenario(plant, p, ref, z, jnp.full((1,), v0), jnp.zeros((0,)), jax.random.key_data(jax.random.key(0)))


def batch(*scenarios):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *scenarios)


def gains_1dof(c1, k, h, eta=0.0, phi=0.05, L0=1.0):
    v = lambda x: jnp.asarray([x], jnp.float64)  # noqa: E731
    return dict(c1=v(c1), k=v(k), h=v(h), eta=v(eta), phi=v(phi), L0=v(L0))


# a resolved [tune] section (the training loop's settings), as the job passes it
SPEC = Config.of(
    validate(
        {
            "tune": dict(
                steps=150, steps_per_call=50, learning_rate=0.1, schedule="cosine", final_lr_factor=0.02, clip_norm=1.0
            )
        }
    )
).tune


# --------------------------------------------------------------------------- config


def test_tune_section_defaults_and_errors():
    # without a [tune] section, configs the tuner could not start from still validate for other jobs
    validate({"observer": {"kind": "none"}})
    validate({"controller": {"h": 0.01, "allow_unstable": True}})
    with pytest.raises(ConfigError, match=r"tune: this config has no \[tune\] section"):
        make_problem(RunSpec.from_config(validate({"observer": {"kind": "none"}})))  # what `mmjax tune` calls first
    assert validate({})["tune"] == {}
    cfg = validate({"tune": {"gains": ["L0", "c1"]}})
    assert cfg["tune"]["gains"] == ["c1", "L0"]  # canonical order
    assert cfg["tune"]["horizon"] == 10.0 and cfg["tune"]["W"] == [1.0, 1.0, 1.0]
    assert (
        cfg["tune"]["checkpoint_every"] == "auto"
        and validate({"tune": {"checkpoint_every": 0}})["tune"]["checkpoint_every"] == 0
    )
    for raw, key in [
        ({"tune": {"bogus": 1}}, "tune.bogus: unknown key"),
        ({"tune": {"gains": ["c1", "tau"]}}, "tune.gains: 'tau' is not a tunable parameter of controller.law 'smc'"),
        ({"tune": {"cvar_level": 1.0}}, "tune.cvar_level: must be in (0, 1)"),
        ({"tune": {"mode": "sideways"}}, "tune.mode: 'sideways' is not allowed"),
        ({"tune": {"steps": 25, "steps_per_call": 10}}, "tune.steps_per_call: must divide"),
        ({"tune": {"val_offset": 3, "train_samples": 16}}, "tune.val_offset: must be >= tune.train_samples"),
        (
            {"tune": {"gains": ["L0"]}, "observer": {"kind": "none"}},
            "with observer 'none'; allowed: ['c1', 'k', 'h', 'eta'",
        ),
        ({"tune": {"gains": ["eta"]}, "controller": {"eta": 0.0}}, "tune.gains: eta is log-parameterized"),
        ({"tune": {"horizon": 1.0, "transient": 2.0}}, "tune.transient: must be shorter"),
        ({"tune": {"W": [1.0, 2.0]}}, "tune.W: expected a number or a list of 3"),
        ({"tune": {"W": 0.0}}, "tune.W: the objective is empty"),
        ({"tune": {"checkpoint_every": "often"}}, 'tune.checkpoint_every: expected "auto" or a non-negative integer'),
        ({"tune": {"checkpoint_every": -1}}, 'tune.checkpoint_every: expected "auto" or a non-negative integer'),
    ]:
        with pytest.raises(ConfigError, match=None) as e:
            validate(raw)
        assert key in str(e.value), (raw, str(e.value))


def test_auto_mode_takes_forward_for_few_tuned_scalars():
    cfg = validate({"tune": {"gains": ["k", "h"]}})  # 6 scalars
    assert cfg["tune"]["mode"] == "auto" and make_problem(RunSpec.from_config(cfg)).mode == "reverse"
    cfg = validate({"tune": {"gains": ["k", "h", "L0"], "per_channel": False}})  # 3
    assert make_problem(RunSpec.from_config(cfg)).mode == "forward"
    cfg = validate({"tune": {"gains": ["c1", "k", "h", "L0"], "per_channel": False}})  # 4
    assert make_problem(RunSpec.from_config(cfg)).mode == "forward"
    assert make_problem(RunSpec.from_config(validate({"tune": {"mode": "reverse"}}))).mode == "reverse"


# --------------------------------------------------------------------------- pure pieces


@pytest.mark.parametrize("names", [("c1", "k", "h"), ("c1", "k"), ("k",), ("h", "L0")])
def test_reparameterization_keeps_stability_and_starts_at_gains0(names):
    values = ([5.0, 0.2, 0.01], [5.0, 0.05, 0.3], [20.0, 2.0, 0.9], [0.5] * 3, [0.05] * 3, [80.0, 7.0, 0.6])
    g0 = {g: jnp.asarray(x, jnp.float64) for g, x in zip(("c1", "k", "h", "eta", "phi", "L0"), values, strict=True)}
    assert np.all(np.asarray(g0["h"] * (g0["c1"] + g0["k"])) > 0.25)
    param = GainParam(names, True, max_factor=1e4, law=SMC)
    th0 = param.init(g0)
    back = param.gains(th0, g0)
    for name in g0:
        np.testing.assert_allclose(back[name], g0[name], rtol=1e-12)
    key = jax.random.key(1)
    for _ in range(20):
        key, sub = jax.random.split(key)
        th = {g: 9.0 * jax.random.normal(jax.random.fold_in(sub, i), (3,)) for i, g in enumerate(names)}
        g = param.gains(th, g0)
        assert np.all(np.asarray(g["h"] * (g["c1"] + g["k"])) > 0.25)
        assert all(np.all(np.asarray(g[n]) > 0) for n in ("c1", "h", "L0"))


def test_cvar_is_the_tail_mean():
    x = jnp.asarray([3.0, 1.0, 4.0, 1.5, 9.0, 2.0, 6.0, 5.0])
    np.testing.assert_allclose(cvar(x, 0.75), (9 + 6) / 2)
    np.testing.assert_allclose(cvar(x, 0.8), (9 + 0.6 * 6) / 1.6)  # fractional tail: 1.6 samples
    np.testing.assert_allclose(cvar(x, 1e-9), np.mean(x), rtol=1e-6)
    g = jax.grad(cvar)(x, 0.75)
    np.testing.assert_allclose(g, [0, 0, 0, 0, 0.5, 0, 0.5, 0])


# --------------------------------------------------------------------------- gradients


def _fd_check(problem, theta, gains0, scenarios, ref, modes=("reverse", "forward"), eps=1e-5):
    """Relative errors of the gradients in `modes` against central differences, and the differences.

    The normalizers `ref` are fixed numbers here (the loss is a function of θ for any of them); the
    differences use the loss value of the same compiled value-and-gradient (one compile per mode)."""
    flat, unravel = ravel_pytree(theta)
    out, fd = {}, None
    for mode in modes:
        vg = jax.jit(value_and_grad(problem, mode))
        loss = lambda x, vg=vg: float(vg(unravel(x), gains0, scenarios, ref)[0][0])  # noqa: E731
        if fd is None:
            fd = np.array([(loss(flat + eps * e) - loss(flat - eps * e)) / (2 * eps) for e in np.eye(flat.size)])
        g = vg(theta, gains0, scenarios, ref)[1]
        out[mode] = np.abs(np.asarray(ravel_pytree(g)[0]) - fd) / np.abs(fd)
    return out, fd


FULL_OBJECTIVE = dict(
    reduce="cvar", cvar_level=0.5, window="late", chattering_weight=0.1, peak_tau_limit=1.0, peak_tau_weight=10.0
)


def test_gradient_matches_finite_differences_all_gains_1dof_ndo():
    """Both modes, every gain (c1, k, h, η, φ, L0), tanh law, float64, the NDO on plants heavier and
    lighter than the model with disturbances, every objective term (late tracking, effort, chattering,
    observer error, CVaR of 3 samples, the active peak hinge)."""

    def scen(mass, bias):
        s = mass_scenario(0.0, mass)
        one = jnp.ones((1, 1))
        d = Disturbance(jnp.asarray([bias]), 0.3 * one, 2.0 * one, 0.0 * one, jnp.zeros((1, 0)), jnp.zeros((1, 0)))
        ref = SineReference(jnp.asarray([0.5]), jnp.ones((1,)), jnp.zeros((1,)), jnp.zeros((1,)))
        return dataclasses.replace(s, plant=dataclasses.replace(s.plant, disturbance=d), reference=ref)

    names = ("c1", "k", "h", "eta", "phi", "L0")
    problem = Problem(
        System(MASS, controller=TANH_SMC, observer=NDO, dt=2e-3, n_steps=300, transient_steps=100),
        Objective(W=(1.0,), rho=1e-4, obs_error_weight=1e-2, **FULL_OBJECTIVE),
        GainParam(names, law=SMC),
        checkpoint_every=40,  # not a divisor of 300: a remainder segment too
    )
    g0 = gains_1dof(2.0, 3.0, 5.0, eta=0.5, phi=0.1, L0=20.0)
    scenarios = batch(scen(1.2, 0.5), scen(0.9, 1.0), scen(1.1, -0.3))
    ref = Reference(jnp.asarray(1e-3), jnp.full((3, 1), 0.5))
    theta = {g: jnp.asarray([0.1 * np.sin(i)]) for i, g in enumerate(names)}
    errs, fd = _fd_check(problem, theta, g0, scenarios, ref)
    assert np.all(np.abs(fd) > 1e-8)  # every gain matters
    for mode, e in errs.items():
        assert np.max(e) < 1e-5, (mode, e)


@pytest.mark.skipif(not os.environ.get("MMJAX_SLOW_TESTS"), reason="slow (~30 s of compilation); MMJAX_SLOW_TESTS=1")
def test_gradient_matches_finite_differences_cart2link_tanh():
    """cart2link, every gain per channel (18 scalars: c1, k, h, η, φ, L0) on perturbed plants, tanh law,
    float64, every objective term. Forward mode (reverse mode: the test above); both
    modes over a range of FD steps, with a figure: benchmarks/gradcheck_tune.py."""
    tune = dict(
        FULL_OBJECTIVE,
        gains=["c1", "k", "h", "eta", "phi", "L0"],
        horizon=0.2,
        transient=0.1,
        rho=1e-6,
        obs_error_weight=1e-3,
    )
    cfg = validate(
        {
            "simulation": {"horizon": 0.2, "transient": 0.1, "dt": 2e-3},
            "controller": {"switching": "tanh"},
            "uncertainty": {
                "payload": [0.0, 1.0],
                "params": {"m1": {"dist": "uniform", "rel": 0.2}},
                "disturbance": {"multisine": {"modes": 2, "amplitude": [0.0, 0.5]}},
            },
            "tune": tune,
        }
    )
    problem = make_problem(RunSpec.from_config(cfg))
    assert problem.system.switching == "tanh"
    plan = RunSpec.from_config(cfg)
    scen, _ = draw_samples(plan, jnp.arange(3, dtype=jnp.int32))
    ref = Reference(jnp.asarray(1e-2), jnp.asarray([[300.0, 40.0, 10.0]] * 3))
    theta = {g: 0.1 * jnp.sin(jnp.arange(3.0) + i) for i, g in enumerate(problem.param.names)}
    errs, fd = _fd_check(problem, theta, plan.params, scen, ref, modes=("forward",))
    assert np.all(np.abs(fd) > 0)
    assert np.max(errs["forward"]) < 1e-4, errs


# --------------------------------------------------------------------------- a known optimum


def test_tuning_reaches_the_closed_form_optimum():
    """Free mass M, exact model, q_d = 0, ż1(0) = v0, no observer, η = 0: with λ = c1 + k the error obeys
    z̈1 + (λ + h) ż1 + λ h z1 = 0 and τ = M z̈1, so (poles −λ, −h)

        ∫ z1² dt = v0² / (2 λ h (λ + h)),   ∫ τ² dt = M² v0² (λ² + 3 λ h + h²) / (2 (λ + h)).

    J = w ∫ z1² + ρ ∫ τ² is minimized at λ = h = a with a⁴ = 3 w / (5 ρ M²) (in (s, p) = (λ + h, λh)
    the unconstrained optimum p² = w/(ρM²) lies outside p ≤ s²/4, so the minimum is on λ = h)."""
    a_star, M = 4.0, 1.0
    rho = 3.0 / (5 * a_star**4 * M**2)
    for mode in ("forward",):  # the mode `auto` picks for 3 scalars; reverse mode: the FD test above
        problem = Problem(
            System(MASS, controller=TANH_SMC, observer=NO_OBSERVER, dt=2e-3, n_steps=1500, transient_steps=750),
            Objective(W=(1.0,), rho=rho, window="all", reduce="mean"),
            GainParam(("c1", "k", "h"), max_factor=100.0, law=SMC),
            mode=mode,
            checkpoint_every=100,
        )
        g0 = gains_1dof(1.0, 1.0, 2.0)  # λ = h = 2: half the optimum
        out = tune_gains(problem, SPEC, g0, batch(mass_scenario()))
        lam = float(out.gains["c1"][0] + out.gains["k"][0])
        h = float(out.gains["h"][0])
        assert abs(lam / a_star - 1) < 0.02 and abs(h / a_star - 1) < 0.02, (mode, lam, h)
        J = lambda a: 1 / (4 * a**3) + 5 * rho * a / 4  # noqa: E731  closed-form J(λ = h = a) / v0²
        np.testing.assert_allclose(out.history.objective[-1], J(a_star) / J(2.0), rtol=0.02)
        assert out.history.accepted.all()


# --------------------------------------------------------------------------- memory and the guard


def tape_bytes(problem, theta, gains0, scenarios, ref) -> int:
    """Bytes a reverse-mode gradient keeps between its forward and backward pass: the residuals held
    by the VJP (its leaves), from shapes alone (jax.eval_shape: nothing compiles or runs)."""
    f = lambda th: loss_fn(problem, th, gains0, scenarios, ref)[0]  # noqa: E731
    res = jax.eval_shape(lambda th: jax.vjp(f, th)[1], theta)
    return sum(x.size * x.dtype.itemsize for x in jax.tree_util.tree_leaves(res))


def plain_tape_bytes(system, scenarios, gains) -> int:
    """The same for plain reverse mode through the scan (`rollout` without the adjoint)."""
    res = jax.eval_shape(lambda g: jax.vjp(lambda g: batch_metrics(system, scenarios, g), g)[1], gains)
    return sum(x.size * x.dtype.itemsize for x in jax.tree_util.tree_leaves(res))


def test_gradient_memory_is_bounded_by_checkpointing():
    """The reverse-mode tape over 10,000 steps: with segments of 100 steps it holds ~T/100 carries
    instead of every step's residuals (plain reverse mode), and it grows with T/100, not with T; with
    checkpoint_every = 0 (one segment) only the start; "auto" every carry, within its budget. (Compiled
    temporaries of cart2link, with and without segments and in forward mode: benchmarks/bench_tune.py.)"""
    scen = batch(mass_scenario())
    g0 = gains_1dof(1.0, 1.0, 2.0)
    ref = Reference(jnp.asarray(1.0), jnp.ones((1, 1)))
    th = {g: jnp.asarray([0.1]) for g in ("c1", "k", "h")}
    sizes = {}
    for steps in (2_000, 10_000):
        for ck in (0, 100, "auto"):
            problem = Problem(
                System(
                    MASS, controller=TANH_SMC, observer=NO_OBSERVER, dt=1e-3, n_steps=steps, transient_steps=steps // 2
                ),
                Objective(W=(1.0,), rho=1e-3, window="all", reduce="mean"),
                GainParam(("c1", "k", "h"), law=SMC),
                checkpoint_every=ck,
            )
            sizes[steps, ck] = tape_bytes(problem, th, g0, scen, ref)
        sizes[steps, "plain"] = plain_tape_bytes(problem.system, scen, problem.param.gains(th, g0))
    assert sizes[10_000, 100] < sizes[10_000, "plain"] / 20, sizes
    assert sizes[10_000, "plain"] > 4 * sizes[2_000, "plain"]  # every step's residuals: ∝ T
    assert sizes[10_000, 100] < 2 * sizes[2_000, 100] + 10_000, sizes  # with: the carries, T/100 of them
    assert sizes[10_000, 0] == sizes[2_000, 0] < sizes[2_000, 100], sizes  # one segment: its start
    # "auto": every carry while they fit in the budget per sample (faster: nothing recomputed)
    assert sizes[10_000, 100] < sizes[10_000, "auto"] <= AUTO_BYTES_PER_SAMPLE + sizes[10_000, 0], sizes
    assert sizes[10_000, "auto"] > 4 * sizes[2_000, "auto"]  # every carry: ∝ T


def test_divergent_candidates_are_rejected_and_the_step_halved():
    """dt = 10 ms: a first step to λ, h ≈ 150 /s makes RK4 unstable (λ dt > 2.8); that candidate is
    rejected, the step halved until the closed loop runs, and tuning goes on from there."""
    problem = Problem(
        System(
            MASS, controller=TANH_SMC, observer=NO_OBSERVER, dt=1e-2, n_steps=200, transient_steps=100, q_bound=10.0
        ),
        Objective(W=(1.0,), rho=0.0, window="all", reduce="mean"),
        GainParam(("c1", "k", "h"), max_factor=1e3, law=SMC),
        mode="forward",
    )
    spec = dataclasses.replace(SPEC, steps=10, steps_per_call=10, learning_rate=5.0, schedule="constant")
    out = tune_gains(problem, spec, gains_1dof(1.0, 1.0, 2.0), batch(mass_scenario()))
    h = out.history
    assert h.accepted[0] and not h.accepted[1]
    assert np.all(np.isfinite(h.loss)) and h.loss[-1] < h.loss[0]
    for r in np.flatnonzero(~h.accepted[:-1]):
        assert h.step_scale[r + 1] == 0.5 * h.step_scale[r]
    assert h.accepted[np.flatnonzero(~h.accepted)[0] :].any()  # and tuning goes on from there


# --------------------------------------------------------------------------- the job


TUNE_RAW = {
    "run": {"name": "t"},
    "model": {"name": MASS.name},
    "reference": {"amplitude": 0.0},
    "disturbance": {"bias": 0.5, "sine_amplitude": 0.2},
    "initial": {"qd": 1.0},
    "controller": {"c1": 1.0, "k": 1.0, "h": 2.0},
    "observer": {"L0": 5.0},
    "simulation": {"horizon": 2.0, "transient": 1.0, "dt": 2e-3},
    "output": {"record_every": 1},
    "mc": {"chunk_size": 8, "observers": ["ndo"]},
    "uncertainty": {
        "params": {"m": {"dist": "uniform", "rel": 0.2}},
        "disturbance": {"multisine": {"modes": 1, "amplitude": [0.0, 0.3]}},
    },
    "tune": {
        "gains": ["c1", "k", "h", "L0"],
        "rho": 1e-4,
        "train_samples": 4,
        "val_samples": 12,
        "val_curve_samples": 4,
        "val_offset": 100,
        "steps": 20,
        "steps_per_call": 10,
        "horizon": 1.0,
        "transient": 0.5,
        "learning_rate": 0.1,
    },
}


def test_run_tune_end_to_end(tmp_path, monkeypatch):
    """The job on the 1-DOF model: disjoint samples, HDF5 contents, TOML outputs that validate and
    reproduce the tuned gains, figures, and the CLI; a run interrupted after its first call resumes
    from its checkpoint to the same history."""
    from mmjax.cli import main

    raw = TUNE_RAW

    cfg_path = tmp_path / "t.toml"
    cfg_path.write_text(to_toml(raw))
    assert main(["tune", str(cfg_path), "--set", "tune.cvar_level=2"]) == 2  # refused before compiling
    out = tmp_path / "out"
    assert main(["tune", str(cfg_path), "--out", str(out)]) == 0
    data = read_tune(out / "tune.h5")
    assert data.attrs["kind"] == "mmjax.tune" and "git_commit" in data.attrs
    assert data.history["loss"].shape == (20,) and data.history["loss"][0] == pytest.approx(1.0)
    assert data.history["loss"][-1] < 0.9 and data.history["val_loss"][-1] < 0.9
    assert data.history["val_step"].tolist() == [0, 9, 19]
    with h5py.File(out / "tune.h5") as f:
        tr, va = set(f["train_samples"][()]), set(f["val_samples"][()])
    assert not tr & va and len(tr) == 4 and len(va) == 12
    assert data.validation["tuned"]["rms_total_late"].shape == (12,)
    # the tuned config reproduces the tuned gains; the snippet is a valid config on its own
    tuned_cfg = validate(tomllib.loads((out / "tuned_config.toml").read_text()))
    g = RunSpec.from_config(tuned_cfg).params
    for name in ("c1", "k", "h", "L0"):
        np.testing.assert_allclose(g[name], data.gains["tuned"][name], rtol=1e-15)
    assert tuned_cfg["run"]["name"] == "t_tuned" and "tune" not in tomllib.loads(
        (out / "tuned_config.toml").read_text()
    )
    snippet = tomllib.loads((out / "tuned_gains.toml").read_text())
    assert set(snippet) == {"controller", "observer"} and len(snippet["observer"]["L0"]) == 1
    assert snippet["controller"]["c1"] == data.gains["tuned"]["c1"].tolist()
    for name in ("loss_curve.png", "hist_rms_total_late.png", "hist_peak_tau.png", "percentiles.md"):
        assert (out / name).stat().st_size > 0

    # interrupted after the first jitted call (10 of 20 steps), then rerun: it resumes from the checkpoint
    import mmjax
    from mmjax.jobs import tune as job

    save = job._save_checkpoint

    def save_then_stop(journal, cp):
        save(journal, cp)
        raise KeyboardInterrupt

    monkeypatch.setattr(job, "_save_checkpoint", save_then_stop)
    with pytest.raises(KeyboardInterrupt):
        mmjax.tune(raw, out=tmp_path / "resumed", report=False, progress=False)
    assert not (tmp_path / "resumed" / "tune.h5").exists()
    monkeypatch.setattr(job, "_save_checkpoint", save)
    again = mmjax.tune(raw, out=tmp_path / "resumed", report=False, progress=False)
    for k in ("loss", "grad_norm", "val_loss", "val_step"):
        np.testing.assert_array_equal(again.history[k], data.history[k], err_msg=k)
    for g in ("c1", "k", "h", "L0"):
        np.testing.assert_array_equal(again.gains["tuned"][g], data.gains["tuned"][g])
    assert "| default |" in (out / "percentiles.md").read_text() and "| tuned |" in (out / "percentiles.md").read_text()


def test_to_toml_roundtrip():
    d = {"a": {"x": 1, "y": [1.5, math.inf], "s": 'q"', "b": True, "n": None}, "c": {"d": {"e": {"f": 2.0}}, "g": {}}}
    back = tomllib.loads(to_toml(d, "header\nline"))
    assert back == {"a": {"x": 1, "y": [1.5, math.inf], "s": 'q"', "b": True}, "c": {"d": {"e": {"f": 2.0}}, "g": {}}}


def test_a_shared_batch_keeps_what_samples_share_once_and_gives_the_same_metrics():
    cfg = validate(
        {
            "simulation": {"horizon": 0.05, "transient": 0.02},
            "uncertainty": {
                "params": {"m1": {"dist": "uniform", "rel": 0.2}},
                "disturbance": {"multisine": {"modes": 2, "amplitude": [0.0, 0.5], "frequency": [0.5, 5.0]}},
            },
        }
    )
    spec = RunSpec.from_config(cfg)
    scen = jax.jit(lambda i: draw_samples(spec, i)[0])(jnp.arange(3, dtype=jnp.int32))
    batch = SharedBatch.of(scen)
    leaves = jax.tree.leaves(batch.scenarios)
    assert any(batch.batched) and not all(batch.batched)
    assert batch.scenarios.plant.params.m1.shape == (3,) and batch.scenarios.reference.amplitude.ndim == 1
    assert all(x.ndim == y.ndim - (not b) for x, y, b in zip(leaves, jax.tree.leaves(scen), batch.batched, strict=True))
    system = spec.system()
    shared = jax.jit(lambda s: batch_metrics(system, s, spec.params))(batch)
    full = jax.jit(lambda s: batch_metrics(system, s, spec.params))(scen)
    for k in ("rms_z1", "peak_tau", "rms_obs_error"):
        np.testing.assert_allclose(shared[k], full[k], rtol=1e-12, err_msg=k)


def test_robustness_term_maximizes_the_lower_tail():
    """W = 0, robustness_weight w, CVaR at α: the reduced cost is −w · (mean of the lowest (1 − α) robustness
    values), its gradient moves only those samples, upwards; the loss divides by |R0| (R0 < 0 here)."""
    obj = Objective(W=(0.0,), robustness_weight=2.0, reduce="cvar", cvar_level=0.75)
    r = jnp.asarray([0.3, -0.1, 0.2, 0.05, -0.4, 0.1, 0.25, 0.15])  # (8,) robustness, lowest two: -0.4, -0.1
    zeros = jnp.zeros((8, 2))
    metrics = {"robustness": r, "rms_z1_late": zeros, "rms_obs_error_late": zeros}

    def reduced(r):
        terms = sample_costs({**metrics, "robustness": r}, obj, horizon=1.0, late=0.5)
        assert set(terms) == {"robustness"}  # W = 0: no tracking term
        return reduce_costs(sum(terms.values()), obj)

    R, g = jax.value_and_grad(reduced)(r)
    np.testing.assert_allclose(R, -2.0 * np.mean([-0.4, -0.1]), rtol=1e-12)
    np.testing.assert_allclose(g, np.where(np.isin(np.asarray(r), [-0.4, -0.1]), -2.0 / 2, 0.0), rtol=1e-12)
    r_ahead = r.at[4].add(0.05)  # raising the worst sample lowers the loss R / |R0|, whatever R0's sign
    for R0 in (R, -R):
        assert float(reduced(r_ahead) / normalizer(R0, obj)) < float(R / normalizer(R0, obj))
    assert float(normalizer(jnp.asarray(-0.5), obj)) == 0.5 and float(normalizer(jnp.asarray(0.0), obj)) == 1.0
