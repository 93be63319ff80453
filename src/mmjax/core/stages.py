"""The closed-loop step as stages: pure functions over the loop's state, each testable alone.

One plant step of `mmjax.core.rollout.make_step` composes them (as MJX's ``forward`` composes
``fwd_position``, ``fwd_velocity`` and the rest):

    sense      what the law measures: the state itself (continuous), or through the sensors of
               `mmjax.core.implementation` at a control tick (sampled);
    observe    the nominal terms at the measurement and the observer's d̂ (`observer_rate`: its ξ̇);
    control    the law's τ_cmd, s and ẋc at the measurement;
    actuate    what reaches the plant: `saturate` (±tau_max) of every RK4 stage's command (continuous),
               or the held command through the actuators' lag, then saturated (sampled);
    integrate  one RK4 step of the plant, with the law inside every stage (continuous: its states
               integrated with the plant) or a held τ (sampled: the law's states frozen);
    record     the step's metrics, monitor, failure marking and freezing of a failed sample.

Continuous mode: `integrate` with ``tau=None`` runs `closed_loop_rate` (sense → observe → control →
saturate → plant) at each stage; its first stage gives the signals. Sampled mode: `zero_order_hold` runs
`tick` (sense → observe → control → Euler step of ξ, x_c over Ts → the implementation's command) every
``control_every`` steps and `hold` between; `actuate` gives the four stages' τ, `integrate` steps the
plant, `sampled_signals` gives the signals at the step's start. Then `record` in both modes.

Arguments are explicit: the `System`, the sample's `Scenario`, the law parameters `params` as
`mmjax.core.rollout.channelwise` gives them, and the loop's state.
Per-channel values are `SVec`s of n channels; t (s) a traced scalar; i the int32 step index.
"""

from __future__ import annotations

import functools
import operator
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mmjax.core import implementation as implementation_lib
from mmjax.core.control import NominalTerms, Reference, componentwise, nominal_terms
from mmjax.core.disturbance import Rotations, step_disturbance
from mmjax.core.fastmath import clip, maximum, sincos_shift
from mmjax.core.implementation import ImplementationState, init_state
from mmjax.core.linalg import matvec
from mmjax.core.loop import Carry, Plant, Scenario, State, System
from mmjax.core.metrics import StepSignals, base_position_error, init_metrics, mark_failure, update_metrics
from mmjax.core.monitor import Online
from mmjax.core.reference import evaluate_reference
from mmjax.core.svec import SVec, cmap, max_abs
from mmjax.domain.choices import Status, TimingMode


class Measurement(NamedTuple):
    """What the law sees: q, q̇ (n,) `SVec`s."""

    q: Any
    qd: Any


class Observation(NamedTuple):
    """The nominal terms at the measurement (`componentwise` `NominalTerms`) and the observer's d̂ (n,)."""

    terms: NominalTerms
    d_hat: Any


class Command(NamedTuple):
    """The law's output: tau (τ_cmd, before saturation), s (its sliding variable; zeros for a law without),
    xc_rate (ẋc, as the law's state); each per channel (n,)."""

    tau: Any
    s: Any
    xc_rate: Any


class Actuation(NamedTuple):
    """What reaches the plant over one step (sampled mode): tau, the applied τ at the four RK4 stages
    (t, t + dt/2 twice, t + dt); before: τ at t before saturation; impl: the implementation state after it."""

    tau: tuple
    before: Any
    impl: ImplementationState


# ----------------------------------------------------------------------------- sense, observe, control


def reference(system: System, scenario: Scenario, t) -> Reference:
    """The desired trajectory at t (s)."""
    return evaluate_reference(system.reference, scenario.reference, t)


def sense(system: System, scenario: Scenario, x: State, ist: ImplementationState, i):
    """(`Measurement` the law sees, implementation state after it) at step i.

    Continuous mode: the state itself (ist unchanged, i unused). Sampled mode: the sensors, velocity
    estimate and measurement delay of `mmjax.core.implementation.sense` at tick i // control_every."""
    if system.mode == TimingMode.CONTINUOUS:
        return Measurement(x.q, x.qd), ist
    m, plant = system.control_every, scenario.plant
    seen, ist = implementation_lib.sense(
        system.implementation,
        plant.implementation,
        ist,
        x.q,
        x.qd,
        i // m,
        m * system.dt,
        scenario.noise_key,
        plant.q_noise,
        plant.qd_noise,
    )
    return Measurement(*seen), ist


def observe(system: System, scenario: Scenario, params: dict, y: Measurement, xi, trig=None) -> Observation:
    """The nominal model's M̂, Ĉq̇, Ĝ at the measurement and the observer's d̂ from its state ξ.

    trig: the sin/cos of the model's angles at y.q (`mmjax.core.models.base.Model.trig`), None: computed."""
    terms = componentwise(nominal_terms(system.model, scenario.nominal, y.q.array(), y.qd.array(), trig))
    return Observation(terms, system.observer.estimate(params, terms, xi, y.q, y.qd))


def observer_rate(system: System, params: dict, ob: Observation, xi, y: Measurement, tau):
    """ξ̇ of the observer at the measurement, seeing the applied (saturated) τ (n,)."""
    return system.observer.rate(params, ob.terms, xi, y.q, y.qd, tau)


def control(system: System, params: dict, y: Measurement, xc, ob: Observation, ref: Reference) -> Command:
    """The law's `Command` at the measurement, from its state x_c, the observation and the reference."""
    return Command(*system.controller.control(params, xc, ob.terms, y.q, y.qd, ref, ob.d_hat))


# ----------------------------------------------------------------------------- actuate


def saturate(plant: Plant, u):
    """τ within the actuator limits ±tau_max, per channel (units of τ)."""
    return cmap(lambda v, lim: clip(v, -lim, lim), u, plant.tau_max)


def actuate(system: System, plant: Plant, ist: ImplementationState, tau, dt: float) -> Actuation:
    """The held command through the actuators over one plant step of dt (s), sampled mode.

    tau: the held, saturated τ (n,); ist.tau_out: the command leaving the controller. Without actuator
    lag the plant gets `tau` at every stage; with it, the lagged τ_a (`actuator_torques`) saturated."""
    before, stages = ist.tau_out, (tau,) * 4
    impl = system.implementation
    if impl.actuator_lag:
        lagged, end = implementation_lib.actuator_torques(impl, plant.implementation, ist, dt)
        before, stages = lagged[0], tuple(saturate(plant, u) for u in lagged)
        ist = ist._replace(tau_act=end)
    return Actuation(stages, before, ist)


# ----------------------------------------------------------------------------- the plant and integrate


def plant_accel(system: System, plant: Plant, q, qd, tau, d, trig=None):
    """q̈ (n,) of the true plant under τ + d, less its friction (`System.friction`)."""
    force = tau + d
    if system.friction:
        coulomb = cmap(lambda v: jnp.tanh(v / system.friction_speed), qd)
        force = force - plant.viscous * qd - plant.coulomb * coulomb
    return system.model.forward_dynamics(plant.params, q.array(), qd.array(), force, trig)


def pose_rate(system: System, scenario: Scenario, x: State) -> SVec:
    """The pose's rate (n_pose,) of the true plant at x."""
    model, dtype = system.model, scenario.q0.dtype
    return SVec.of(model.pose_rate(scenario.plant.params, x.q.array(), x.qd.array(), x.pose.array(dtype)))


def lumped(terms: NominalTerms, qdd, tau):
    """What the observer should see: M̂ q̈ + Ĉ q̇ + Ĝ − τ with the true q̈ (n,)."""
    return matvec(terms.mass, qdd) + terms.coriolis + terms.gravity - tau


def signals(system: System, x: State, ref: Reference, tau, tau_cmd, s, d, d_lumped, d_hat) -> dict:
    """The instantaneous signals of a step (`mmjax.domain.stl.SIGNALS` less z1, base_error, obs_error);
    pose_d: the reference's pose, NaN where it prescribes none (models with a pose only)."""
    sig = dict(
        q=x.q, qd=x.qd, pose=x.pose, q_d=ref.q, tau=tau, tau_cmd=tau_cmd, s=s, d=d, d_lumped=d_lumped, d_hat=d_hat
    )
    if system.model.n_pose:
        sig["pose_d"] = ref.pose if ref.pose is not None else cmap(lambda v: jnp.full_like(v, jnp.nan), x.pose)
    return sig


def closed_loop_rate(system: System, scenario: Scenario, params: dict, x: State, t, trig, d):
    """(ẋ, signals at x) of the continuous loop: the law evaluated at the stage's state (sense → observe
    → control → saturate), the plant under its τ and the disturbance d, ξ and x_c integrated with it."""
    y, _ = sense(system, scenario, x, ImplementationState(), None)
    ref = reference(system, scenario, t)
    ob = observe(system, scenario, params, y, x.xi, trig)
    cmd = control(system, params, y, x.xc, ob, ref)
    tau = saturate(scenario.plant, cmd.tau)
    qdd = plant_accel(system, scenario.plant, x.q, x.qd, tau, d, trig)
    dx = State(x.qd, qdd, pose_rate(system, scenario, x), observer_rate(system, params, ob, x.xi, y, tau), cmd.xc_rate)
    return dx, signals(system, x, ref, tau, cmd.tau, cmd.s, d, lumped(ob.terms, qdd, tau), ob.d_hat)


def held_rate(system: System, scenario: Scenario, x: State, t, trig, force):
    """(ẋ, (q̈, d)) of the plant under a given τ; force: (d, τ) at the stage. The law's states are frozen."""
    d, tau = force
    qdd = plant_accel(system, scenario.plant, x.q, x.qd, tau, d, trig)
    frozen = jax.tree_util.tree_map(lambda v: v * 0, (x.xi, x.xc))
    return State(x.qd, qdd, pose_rate(system, scenario, x), *frozen), (qdd, d)


def rk4(f, x, t, dt, trig=None, forces=(None,) * 4):
    """One RK4 step of ẋ = f(x, t, extra, force) over pytrees; returns (x_next, aux of the first stage).

    trig: ``(at_start(x) -> T, shifted(T, dx) -> T)`` giving f's `extra` at each stage from its
    value at the step's start (e.g. the sin/cos of the stage angles, dx the stage's state
    increment); None: f gets None. forces: f's `force` at the four stages (t, t + dt/2 twice, t + dt).
    """
    base, shifted = (None, lambda b, dx: None) if trig is None else (trig[0](x), trig[1])
    scale = lambda k, c: jax.tree_util.tree_map(lambda v: c * v, k)  # noqa: E731
    add = lambda a, b: jax.tree_util.tree_map(lambda u, v: u + v, a, b)  # noqa: E731
    k1, aux = f(x, t, base, forces[0])
    d2 = scale(k1, dt / 2)
    k2, _ = f(add(x, d2), t + dt / 2, shifted(base, d2), forces[1])
    d3 = scale(k2, dt / 2)
    k3, _ = f(add(x, d3), t + dt / 2, shifted(base, d3), forces[2])
    d4 = scale(k3, dt)
    k4, _ = f(add(x, d4), t + dt, shifted(base, d4), forces[3])
    x_next = jax.tree_util.tree_map(lambda x0, a, b, c, d: x0 + (dt / 6) * (a + 2 * b + 2 * c + d), x, k1, k2, k3, k4)
    return x_next, aux


def stage_trig(system: System):
    """The `rk4` trig of the model's angles: sin/cos exact at the step's start, shifted by angle addition
    at the stages (`sincos_shift`); None where the model has no angles or `System.angle_addition` is off."""
    model = system.model
    if not (model.angles and system.angle_addition):
        return None

    def shifted(trig, dx: State):
        return tuple(sincos_shift(s, c, dx.q[i]) for (s, c), i in zip(trig, model.angles, strict=True))

    return lambda x: model.trig(x.q), shifted


def integrate(system: System, scenario: Scenario, params: dict, rot: Rotations, x: State, t, tau=None):
    """One RK4 step of dt = `system.dt` from x at t: (x at t + dt, aux of the first stage).

    rot: `mmjax.core.disturbance.rotations` of the sample's disturbance (once per rollout). tau: None: the
    continuous loop, the law inside every stage (`closed_loop_rate`; aux: its signals); else the plant's τ
    at the four stages (`Actuation.tau`; the law's states frozen; aux: (q̈, d) at t)."""
    dt = system.dt
    d0, dm, d1 = step_disturbance(rot, t, dt)
    d = (d0, dm, dm, d1)
    if tau is None:
        return rk4(functools.partial(closed_loop_rate, system, scenario, params), x, t, dt, stage_trig(system), d)
    forces = tuple(zip(d, tau, strict=True))
    return rk4(functools.partial(held_rate, system, scenario), x, t, dt, stage_trig(system), forces)


# ----------------------------------------------------------------------------- the sampled law


def _euler(x, rate, ts):
    return jax.tree_util.tree_map(lambda a, b: a + ts * b, x, rate)


def tick(system: System, scenario: Scenario, params: dict, carry: Carry, i, t):
    """The law at a control tick (sampled mode): (state with ξ, x_c advanced by forward Euler over Ts,
    held τ (saturated), d̂, implementation state). The observer sees the law's own saturated τ."""
    x, plant = carry.state, scenario.plant
    y, ist = sense(system, scenario, x, carry.impl, i)
    ref = reference(system, scenario, t)
    ob = observe(system, scenario, params, y, x.xi)
    cmd = control(system, params, y, x.xc, ob, ref)
    ts = system.control_every * system.dt
    xi = _euler(x.xi, observer_rate(system, params, ob, x.xi, y, saturate(plant, cmd.tau)), ts)
    ist = implementation_lib.command(system.implementation, plant.implementation, ist, cmd.tau)
    return x._replace(xi=xi, xc=_euler(x.xc, cmd.xc_rate, ts)), saturate(plant, ist.tau_out), ob.d_hat, ist


def hold(carry: Carry, i, t):
    """Between ticks: the carried state, held τ, d̂ and implementation state."""
    return carry.state, carry.tau_hold, carry.d_hat_hold, carry.impl


def zero_order_hold(system: System, law, carry: Carry, i, t):
    """`law` at every ``control_every``-th step, `hold` at the others (a `lax.cond`).

    law: `tick` with its system, scenario and params bound (``functools.partial``), made once per rollout:
    `lax.cond` caches the trace of a branch by the function object."""
    return jax.lax.cond(i % system.control_every == 0, law, hold, carry, i, t)


def sampled_signals(system: System, scenario: Scenario, params: dict, x: State, ist, tau, qdd, d, d_hat, t):
    """The signals at the start t of a sampled step from x: τ applied, τ_cmd the law's (before an input
    delay), s from `Controller.surface` at the true state (zeros without one), d_lumped at the true q̈."""
    law, impl = system.controller, system.implementation
    ref = reference(system, scenario, t)
    terms = nominal_terms(system.model, scenario.nominal, x.q.array(), x.qd.array())
    s = law.surface(params, x.q, x.qd, ref) if law.surface is not None else cmap(jnp.zeros_like, x.q)
    tau_cmd = ist.tau_cmd if impl.input_delay_slots else ist.tau_out
    return signals(system, x, ref, tau, tau_cmd, s, d, lumped(terms, qdd, tau), d_hat)


# ----------------------------------------------------------------------------- one step, record


def record(system: System, monitor: Online | None, carry: Carry, advanced: Carry, sig: dict, saturated, i) -> Carry:
    """The carry after step i: `advanced` with the metrics and the monitor updated by the signals at t_i,
    a sample leaving the bounds (or non-finite) marked failed and frozen at its last good state.

    carry: the step's start; advanced: from `advance`; monitor: `mmjax.core.monitor.online` of
    `System.monitor` (None: none); saturated: (n,) bool, τ applied ≠ τ before saturation."""
    model, new = system.model, advanced.state
    finite = functools.reduce(operator.and_, [jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree_util.tree_leaves(new)])
    bounded = (max_abs(new.q) <= system.q_bound) & (max_abs(new.qd) <= system.qd_bound)
    ok = finite & bounded
    angle_step = None  # the largest |Δ angle| of this step if it is taken (not the failing step, not after)
    if model.angles:
        moved = functools.reduce(maximum, [abs(new.q[j] - carry.state.q[j]) for j in model.angles])
        angle_step = jnp.where(carry.alive & ok, moved, 0.0).astype(new.q[0].dtype)
    z1 = sig["q"] - sig["q_d"]
    base_error = base_position_error(sig["pose"], sig["pose_d"]) if model.n_pose else None
    acc = update_metrics(
        carry.acc,
        StepSignals(z1, sig["tau"], saturated, sig["d_lumped"], sig["d_hat"], base_error, angle_step),
        i,
        system.transient_steps,
        system.settle_tol,
    )
    mon = carry.monitor
    if monitor is not None:  # the requirement's signals at t_i (`mmjax.domain.stl.SIGNALS`)
        obs_error = sig["d_lumped"] - sig["d_hat"]
        mon = monitor.update(mon, i, {**sig, "z1": z1, "base_error": base_error, "obs_error": obs_error})
    # a failed sample's sums go on from its frozen state: finalize_metrics makes its metrics NaN anyway
    newly_failed = carry.alive & ~ok
    acc = mark_failure(acc, newly_failed, jnp.where(finite, int(Status.DIVERGED), int(Status.NON_FINITE)), i)
    alive = carry.alive & ok
    # freeze a failed sample at its last good state (double-where keeps gradients finite)
    state = jax.tree_util.tree_map(lambda a, b: jnp.where(alive, a, b), new, carry.state)
    return advanced._replace(state=state, acc=acc, alive=alive, monitor=mon)


def init_carry(system: System, scenario: Scenario, params: dict, monitor: Online | None) -> Carry:
    """The carry at t = 0: the initial state, the law's and observer's initial states, zero held τ and d̂,
    the implementation's initial state (sampled mode), empty metrics, the monitor's initial state."""
    model, plant = system.model, scenario.plant
    dtype = scenario.q0.dtype
    q0, qd0 = SVec.of(scenario.q0), SVec.of(scenario.qd0)
    law, obs = system.controller, system.observer
    x0 = State(q0, qd0, SVec.of(scenario.pose0), obs.init(params, q0, qd0), law.init(params, q0, qd0))
    zeros = SVec.of(jnp.zeros((model.n,), dtype))
    impl0 = ImplementationState()
    if system.mode == TimingMode.SAMPLED:
        impl0 = init_state(system.implementation, plant.implementation, q0, qd0, scenario.noise_key)
    mon0 = monitor.init() if monitor is not None else ()
    acc0 = init_metrics(model.n, dtype, model.n_pose, bool(model.angles))
    return Carry(x0, zeros, zeros, acc0, jnp.array(True), impl0, mon0)
