"""The closed-loop driver: plant + observer + controller stepped by fixed-step RK4 in one `lax.scan`.

`System` holds the static structure (model, the control law and the observer as
`mmjax.core.law` values, timing mode, step size, horizon); `Scenario` and `Plant`
hold the traced arrays of one sample (true plant, nominal model, reference,
initial state); the law parameters are a dict name -> traced array (see
`mmjax.core.law`). `rollout(system, scenario, params)` is pure and
jit/vmap/grad-compatible; per-sample metrics are accumulated in the carry,
trajectories are returned only when `record_every > 0`.

Timing modes:
- ``continuous``: controller and observer are evaluated inside every RK4
  stage (the paper's simulation); their states are integrated with the plant.
- ``sampled``: controller and observer run every ``control_every`` plant steps
  (Ts = control_every·dt) on measured q, q̇; τ is held (zero-order hold);
  their states are advanced by forward Euler over Ts, as a digital
  implementation would. `System.implementation` adds what lies between the
  plant and the law (sensor noise, bias, quantization, velocity estimates,
  delays, actuator lag: `mmjax.core.implementation`).
"""

from __future__ import annotations

import dataclasses
import functools
import operator
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from mmjax.core.adjoint import adjoint_steps
from mmjax.core.control import SMC, NominalTerms, componentwise, nominal_terms
from mmjax.core.disturbance import Disturbance, rotations, step_disturbance
from mmjax.core.fastmath import clip, maximum, sincos_shift
from mmjax.core.implementation import (
    IDEAL,
    Implementation,
    ImplementationParams,
    ImplementationState,
    actuator_torques,
    command,
    init_state,
    sense,
)
from mmjax.core.law import Controller, Observer
from mmjax.core.linalg import matvec
from mmjax.core.metrics import (
    Accumulator,
    StepSignals,
    base_position_error,
    finalize_metrics,
    init_metrics,
    mark_failure,
    update_metrics,
)
from mmjax.core.models.base import Model
from mmjax.core.monitor import Monitor, online
from mmjax.core.observer import NDO
from mmjax.core.pytree import pytree_dataclass
from mmjax.core.reference import evaluate_reference
from mmjax.core.svec import SVec, cmap, max_abs, to_arrays
from mmjax.domain.choices import ReferenceKind, Status, TimingMode


@dataclasses.dataclass(frozen=True)
class System:
    """Static structure of a closed loop (hashable; changing it recompiles).

    dt (s), n_steps: integration step and number of steps (horizon = n_steps·dt).
    control_every: controller period in plant steps (``sampled`` mode).
    transient_steps: steps excluded from the "late" metrics.
    settle_tol: tolerance on |z1| for the settling time (units of q).
    q_bound, qd_bound: a sample leaving |q| ≤ q_bound or |q̇| ≤ qd_bound is `diverged`.
    friction: whether the plant has joint friction (`Plant.viscous`, `Plant.coulomb`);
        False skips its terms (they are then ignored, not evaluated as zeros).
    friction_speed: velocity scale (units of q̇) of the smooth Coulomb friction tanh(q̇/v).
    implementation: the sensors, delays and actuators of a ``sampled`` loop (`IDEAL`: none; values
        in `Plant.implementation`).
    monitor: the online STL monitor of a requirement (`mmjax.core.monitor`): the rollout then also yields the
        metric ``robustness``; None: none (the program of a rollout without one).
    angle_addition: the RK4 stages get the sin/cos of the model's angles (`Model.angles`) from
        the step's start by angle addition (`mmjax.core.fastmath.sincos_shift`); False evaluates
        them at every stage (the reference the tests compare with).
    """

    model: Model
    controller: Controller = SMC
    observer: Observer = NDO
    reference: ReferenceKind = ReferenceKind.SINE
    mode: TimingMode = TimingMode.CONTINUOUS
    dt: float = 1e-3
    n_steps: int = 10_000
    control_every: int = 1
    transient_steps: int = 5_000
    settle_tol: float = 1e-3
    q_bound: float = 1e3
    qd_bound: float = 1e4
    friction: bool = True
    friction_speed: float = 1e-2
    implementation: Implementation = IDEAL
    angle_addition: bool = True
    dtype: str = "float64"
    monitor: Monitor | None = None

    @property
    def horizon(self) -> float:
        return self.n_steps * self.dt


@pytree_dataclass
class Plant:
    """The true plant of one sample, unknown to the controller.

    params: model parameters (payload included); viscous, coulomb: joint
    friction (n,); disturbance: external d(t); tau_max: actuator limits (n,),
    +inf for none; q_noise, qd_noise: white sensor-noise std (n,); implementation: the values of
    the implementation effects (`ImplementationParams`; read only where `System.implementation` has them).
    """

    params: Any
    viscous: jnp.ndarray
    coulomb: jnp.ndarray
    disturbance: Disturbance
    tau_max: jnp.ndarray
    q_noise: jnp.ndarray
    qd_noise: jnp.ndarray
    implementation: ImplementationParams = None


@pytree_dataclass
class Scenario:
    """One sample: true plant, controller's nominal parameters, reference, initial state.

    q0, qd0: (n,); pose0: (n_pose,); noise_key: raw PRNG key data (uint32, (2,)).
    """

    plant: Plant
    nominal: Any
    reference: Any
    q0: jnp.ndarray
    qd0: jnp.ndarray
    pose0: jnp.ndarray
    noise_key: jnp.ndarray


class State(NamedTuple):
    """q, q̇ (n,), pose (n_pose,), observer state ξ, controller state x; `SVec`s inside the scan,
    arrays outside."""

    q: Any
    qd: Any
    pose: Any
    xi: Any
    xc: Any = ()


class Carry(NamedTuple):
    state: State
    tau_hold: SVec  # zero-order-hold τ (sampled mode)
    d_hat_hold: SVec
    acc: Accumulator
    alive: jnp.ndarray  # bool (): not yet diverged
    impl: ImplementationState = ImplementationState()  # sampled mode: the command and the implementation
    monitor: Any = ()  # the STL monitor's state (`System.monitor`; none: no leaves)


class Rollout(NamedTuple):
    """metrics: name -> array; trajectory: name -> (n_records, ...) or None; final: State."""

    metrics: dict
    trajectory: dict | None
    final: State


def cast(tree, dtype):
    """Cast every floating leaf of a pytree to `dtype` (integer leaves untouched)."""

    def _cast(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(_cast, tree)


def _rk4(f, x, t, dt, trig=None, forces=(None,) * 4):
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


def channelwise(params: dict) -> dict:
    """The law parameters with every per-channel (n,) value as an `SVec` (scalars unchanged)."""
    return {k: SVec.of(v) if jnp.ndim(v) == 1 else v for k, v in params.items()}


def make_step(system: System, scenario: Scenario, params: dict):
    """The scan body ``step(carry, i) -> (carry, signals)`` and the initial carry.

    `signals` is a dict of the instantaneous values at t_i = i·dt (start of the step).
    Per-channel quantities are `SVec`s (one scalar per channel, see `mmjax.core.svec`):
    under `vmap` each is a contiguous (B,) array, which XLA vectorizes across
    samples. The model's functions are called on (n,) arrays (stacked from the
    components; XLA folds the stack/index pairs away).
    """
    model = system.model
    dtype = scenario.q0.dtype
    p = channelwise(params)
    law, obs = system.controller, system.observer
    plant = scenario.plant
    dt = system.dt

    def reference(t):
        return evaluate_reference(system.reference, scenario.reference, t)

    stage_trig = None  # sin/cos of the model's angles: exact at the step's start, shifted at the stages
    if model.angles and system.angle_addition:

        def shifted(trig, dx: State):
            return tuple(sincos_shift(s, c, dx.q[i]) for (s, c), i in zip(trig, model.angles, strict=True))

        stage_trig = (lambda x: model.trig(x.q), shifted)

    rot = rotations(plant.disturbance, dt)  # once per rollout, outside the time loop

    def stage_forces(t):
        """The disturbance at the RK4 stages of the step from t: (d(t), d(t + dt/2) twice, d(t + dt))."""
        d0, dm, d1 = step_disturbance(rot, t, dt)
        return d0, dm, dm, d1

    def plant_accel(q, qd, tau, d, trig=None):
        force = tau + d
        if system.friction:
            coulomb = cmap(lambda v: jnp.tanh(v / system.friction_speed), qd)
            force = force - plant.viscous * qd - plant.coulomb * coulomb
        return model.forward_dynamics(plant.params, q.array(), qd.array(), force, trig), d

    def pose_rate(q, qd, pose):
        return SVec.of(model.pose_rate(plant.params, q.array(), qd.array(), pose.array(dtype)))

    def saturate(u):
        """τ within the actuator limits ±tau_max, per channel."""
        return cmap(lambda v, lim: clip(v, -lim, lim), u, plant.tau_max)

    def controller(q, qd, xi, xc, t, trig=None):
        """(τ applied, τ commanded, s, ẋc, d̂, nominal terms, reference) at measured q, q̇."""
        ref = reference(t)
        terms = componentwise(nominal_terms(model, scenario.nominal, q.array(), qd.array(), trig))
        d_hat = obs.estimate(p, terms, xi, q, qd)
        tau_cmd, s, xc_rate = law.control(p, xc, terms, q, qd, ref, d_hat)
        tau = saturate(tau_cmd)
        return tau, tau_cmd, s, xc_rate, d_hat, terms, ref

    def lumped(terms: NominalTerms, qdd, tau):
        # what the observer should see: M̂ q̈ + Ĉ q̇ + Ĝ − τ with the true q̈
        return matvec(terms.mass, qdd) + terms.coriolis + terms.gravity - tau

    def signals(q, qd, pose, ref, tau, tau_cmd, s, d, d_lumped, d_hat):
        sig = dict(
            q=q,
            qd=qd,
            pose=pose,
            q_d=ref.q,
            tau=tau,
            tau_cmd=tau_cmd,
            s=s,
            d=d,
            d_lumped=d_lumped,
            d_hat=d_hat,
        )
        if model.n_pose:  # desired pose of the reference; NaN when it prescribes none
            sig["pose_d"] = ref.pose if ref.pose is not None else cmap(lambda x: jnp.full_like(x, jnp.nan), pose)
        return sig

    if system.mode == TimingMode.CONTINUOUS:

        def deriv(x: State, t, trig, force):
            tau, tau_cmd, s, xc_rate, d_hat, terms, ref = controller(x.q, x.qd, x.xi, x.xc, t, trig)
            qdd, d = plant_accel(x.q, x.qd, tau, force, trig)
            dx = State(
                x.qd,
                qdd,
                pose_rate(x.q, x.qd, x.pose),
                obs.rate(p, terms, x.xi, x.q, x.qd, tau),
                xc_rate,
            )
            aux = signals(x.q, x.qd, x.pose, ref, tau, tau_cmd, s, d, lumped(terms, qdd, tau), d_hat)
            return dx, aux

        def advance(carry: Carry, i, t):
            new, sig = _rk4(deriv, carry.state, t, dt, stage_trig, stage_forces(t))
            saturated = cmap(jnp.not_equal, sig["tau_cmd"], sig["tau"])
            return new, carry.tau_hold, carry.d_hat_hold, sig, saturated, carry.impl

    elif system.mode == TimingMode.SAMPLED:
        m = system.control_every
        ts = m * dt
        impl = system.implementation
        iprm = plant.implementation

        def euler(x, rate):
            return jax.tree_util.tree_map(lambda a, b: a + ts * b, x, rate)

        def tick(carry: Carry, i, t):
            """The law at a control tick: (state with ξ, x_c advanced, held τ, d̂, implementation state)."""
            x, ist = carry.state, carry.impl
            key = scenario.noise_key
            (qm, qdm), ist = sense(impl, iprm, ist, x.q, x.qd, i // m, ts, key, plant.q_noise, plant.qd_noise)
            tau, tau_cmd, _, xc_rate, d_hat, terms, _ = controller(qm, qdm, x.xi, x.xc, t)
            xi = euler(x.xi, obs.rate(p, terms, x.xi, qm, qdm, tau))  # the observer sees the law's own τ
            ist = command(impl, iprm, ist, tau_cmd)
            return x._replace(xi=xi, xc=euler(x.xc, xc_rate)), saturate(ist.tau_out), d_hat, ist

        def hold(carry: Carry, i, t):
            return carry.state, carry.tau_hold, carry.d_hat_hold, carry.impl

        def advance(carry: Carry, i, t):
            x, tau, d_hat, ist = jax.lax.cond(i % m == 0, tick, hold, carry, i, t)
            tau_pre = ist.tau_out  # before saturation: the command leaving the controller ...
            stage_tau = (tau,) * 4
            if impl.actuator_lag:  # ... or the actuators' output
                before, end = actuator_torques(impl, iprm, ist, dt)
                tau_pre, stage_tau = before[0], tuple(saturate(u) for u in before)
                tau = stage_tau[0]
                ist = ist._replace(tau_act=end)

            def deriv(y: State, tt, trig, force):
                d_stage, tau_stage = force
                qdd, d = plant_accel(y.q, y.qd, tau_stage, d_stage, trig)
                frozen = jax.tree_util.tree_map(lambda v: v * 0, (y.xi, y.xc))
                dy = State(y.qd, qdd, pose_rate(y.q, y.qd, y.pose), *frozen)
                return dy, (qdd, d)

            forces = tuple(zip(stage_forces(t), stage_tau, strict=True))
            new, (qdd, d) = _rk4(deriv, x, t, dt, stage_trig, forces)
            ref = reference(t)
            terms = nominal_terms(model, scenario.nominal, x.q.array(), x.qd.array())
            s = law.surface(p, x.q, x.qd, ref) if law.surface is not None else cmap(jnp.zeros_like, x.q)
            tau_cmd = ist.tau_cmd if impl.input_delay_slots else ist.tau_out  # the law's, before the delay
            sig = signals(x.q, x.qd, x.pose, ref, tau, tau_cmd, s, d, lumped(terms, qdd, tau), d_hat)
            return new, tau, d_hat, sig, cmap(jnp.not_equal, tau_pre, tau), ist

    else:
        raise ValueError(f"simulation.mode: {system.mode!r}; allowed: {[m.value for m in TimingMode]}")

    monitor = online(system.monitor, dtype) if system.monitor is not None else None

    def step(carry: Carry, i):
        t = i.astype(dtype) * dt
        new, tau_hold, d_hat_hold, sig, saturated, impl_state = advance(carry, i, t)
        finite = functools.reduce(
            operator.and_, [jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree_util.tree_leaves(new)]
        )
        bounded = (max_abs(new.q) <= system.q_bound) & (max_abs(new.qd) <= system.qd_bound)
        ok = finite & bounded
        angle_step = None  # the largest |Δ angle| of this step if it is taken (not the failing step, not after)
        if model.angles:
            moved = functools.reduce(maximum, [abs(new.q[j] - carry.state.q[j]) for j in model.angles])
            angle_step = jnp.where(carry.alive & ok, moved, 0.0).astype(dtype)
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
        return Carry(state, tau_hold, d_hat_hold, acc, alive, impl_state, mon), sig

    n = model.n
    q0, qd0 = SVec.of(scenario.q0), SVec.of(scenario.qd0)
    x0 = State(q0, qd0, SVec.of(scenario.pose0), obs.init(p, q0, qd0), law.init(p, q0, qd0))
    zeros = SVec.of(jnp.zeros((n,), dtype))
    impl0 = ImplementationState()
    if system.mode == TimingMode.SAMPLED:
        impl0 = init_state(system.implementation, plant.implementation, q0, qd0, scenario.noise_key)
    mon0 = monitor.init() if monitor is not None else ()
    acc0 = init_metrics(n, dtype, model.n_pose, bool(model.angles))
    carry0 = Carry(x0, zeros, zeros, acc0, jnp.array(True), impl0, mon0)
    return step, carry0


def _run_steps(step, carry, start, count: int, checkpoint_every: int | str | None = None):
    """Advance `count` steps from index `start` without outputs.

    With a `checkpoint_every` reverse mode goes through the checkpointed adjoint of
    `mmjax.core.adjoint` (carries kept every `checkpoint_every` steps, 0: the whole horizon as one
    segment, "auto": every carry within a memory budget, see `auto_segment`; the steps in between
    recomputed), so memory of a gradient grows with count / checkpoint_every, not with count.
    None: a plain scan (values and forward mode).
    """
    idx = start + jnp.arange(count, dtype=jnp.int32)
    if checkpoint_every is not None:
        return adjoint_steps(lambda c, i: step(c, i)[0], carry, idx, checkpoint_every)
    return jax.lax.scan(lambda c, i: (step(c, i)[0], None), carry, idx)[0]


def rollout(
    system: System,
    scenario: Scenario,
    params: dict,
    record_every: int = 0,
    checkpoint_every: int | str | None = None,
) -> Rollout:
    """Simulate one closed loop over the horizon.

    Args:
        system: static structure.
        scenario: traced per-sample data (cast to ``system.dtype``).
        params: the law parameters, name -> traced (n,) or () (see `mmjax.core.law`).
        record_every: keep the signals every this many steps (0: none).
        checkpoint_every: for reverse mode, the adjoint's segment length in steps (0: the whole
            horizon as one segment; "auto": `mmjax.core.adjoint.auto_segment`); None (default): a
            plain scan, for values and forward mode.
    Returns:
        `Rollout` with metrics (see `mmjax.domain.catalog.METRIC_INFO`), the decimated
        trajectory (t plus the signals of `make_step`, each (n_records, ...)) and the final state.
    """
    dtype = jnp.dtype(system.dtype)
    scenario = cast(scenario, dtype)
    params = cast(params, dtype)
    step, carry = make_step(system, scenario, params)
    n_steps = system.n_steps
    trajectory = None
    if record_every > 0:
        if n_steps % record_every:
            raise ValueError(f"output.record_every: {record_every} must divide the number of steps {n_steps}")

        unravel = []  # the signals' structure, set while tracing `block`

        def block(c, b):
            i0 = (b * record_every).astype(jnp.int32)
            c, sig = step(c, i0)
            c = _run_steps(step, c, i0 + 1, record_every - 1)
            # one flat array per record: XLA's whole-loop CPU code copies the stacked buffers of a
            # multi-output fusion whole at every iteration, so n stacked signals cost O(records²)
            flat, unravel_signals = ravel_pytree(to_arrays(sig))
            unravel[:] = [unravel_signals]
            return c, flat

        carry, flat = jax.lax.scan(block, carry, jnp.arange(n_steps // record_every, dtype=jnp.int32))
        trajectory = jax.vmap(unravel[0])(flat)
        trajectory["t"] = jnp.arange(n_steps // record_every, dtype=dtype) * (record_every * system.dt)
    else:
        carry = _run_steps(step, carry, jnp.int32(0), n_steps, checkpoint_every)
    metrics = finalize_metrics(carry.acc, n_steps, system.transient_steps, system.dt)
    if system.monitor is not None:  # NaN for a failed sample, as every metric over the horizon
        failed = (carry.acc.status == Status.DIVERGED) | (carry.acc.status == Status.NON_FINITE)
        rob = online(system.monitor, dtype).result(carry.monitor)
        metrics["robustness"] = jnp.where(failed, jnp.nan, rob).astype(dtype)
    final = State(*(x.array(dtype) if isinstance(x, SVec) else to_arrays(x) for x in carry.state))
    return Rollout(metrics, trajectory, final)
