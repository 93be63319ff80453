"""The closed-loop driver: plant + observer + controller stepped by fixed-step RK4 in one `lax.scan`.

`mmjax.core.loop.System` holds the static structure (model, the control law and the observer as
`mmjax.core.law` values, timing mode, step size, horizon); `mmjax.core.loop.Scenario` and `Plant`
hold the traced arrays of one sample (true plant, nominal model, reference,
initial state); one step is the stages of `mmjax.core.stages`; the law parameters are a dict name -> traced array (see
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

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from mmjax.core.adjoint import adjoint_steps
from mmjax.core.disturbance import rotations
from mmjax.core.loop import Carry, Scenario, State, System
from mmjax.core.metrics import finalize_metrics
from mmjax.core.monitor import online
from mmjax.core.stages import actuate, init_carry, integrate, record, sampled_signals, tick, zero_order_hold
from mmjax.core.svec import SVec, cmap, to_arrays
from mmjax.domain.choices import Status, TimingMode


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


def channelwise(params: dict) -> dict:
    """The law parameters with every per-channel (n,) value as an `SVec` (scalars unchanged)."""
    return {k: SVec.of(v) if jnp.ndim(v) == 1 else v for k, v in params.items()}


def make_step(system: System, scenario: Scenario, params: dict):
    """The scan body ``step(carry, i) -> (carry, signals)`` and the initial carry.

    One step composes the stages of `mmjax.core.stages`: continuous, `integrate` with the law inside;
    sampled, `zero_order_hold` (`tick` / `hold`), `actuate`, `integrate` under the held τ and
    `sampled_signals`; then `record`. `signals` is a dict of the instantaneous values at t_i = i·dt
    (start of the step). Per-channel quantities are `SVec`s (one scalar per channel, see
    `mmjax.core.svec`): under `vmap` each is a contiguous (B,) array, which XLA vectorizes across
    samples. The model's functions are called on (n,) arrays (stacked from the components; XLA folds
    the stack/index pairs away).
    """
    if system.mode not in (TimingMode.CONTINUOUS, TimingMode.SAMPLED):
        raise ValueError(f"simulation.mode: {system.mode!r}; allowed: {[m.value for m in TimingMode]}")
    dtype = scenario.q0.dtype
    p = channelwise(params)
    rot = rotations(scenario.plant.disturbance, system.dt)  # once per rollout, outside the time loop
    monitor = online(system.monitor, dtype) if system.monitor is not None else None

    if system.mode == TimingMode.CONTINUOUS:

        def advance(carry: Carry, i, t):
            new, sig = integrate(system, scenario, p, rot, carry.state, t)  # the law inside every RK4 stage
            return carry._replace(state=new), sig, cmap(jnp.not_equal, sig["tau_cmd"], sig["tau"])

    else:
        law = functools.partial(tick, system, scenario, p)  # one object: `lax.cond` traces it once per rollout

        def advance(carry: Carry, i, t):
            x, tau, d_hat, ist = zero_order_hold(system, law, carry, i, t)
            act = actuate(system, scenario.plant, ist, tau, system.dt)
            new, (qdd, d) = integrate(system, scenario, p, rot, x, t, act.tau)
            sig = sampled_signals(system, scenario, p, x, act.impl, act.tau[0], qdd, d, d_hat, t)
            held = carry._replace(state=new, tau_hold=act.tau[0], d_hat_hold=d_hat, impl=act.impl)
            return held, sig, cmap(jnp.not_equal, act.before, act.tau[0])

    def step(carry: Carry, i):
        t = i.astype(dtype) * system.dt
        advanced, sig, saturated = advance(carry, i, t)
        return record(system, monitor, carry, advanced, sig, saturated, i), sig

    return step, init_carry(system, scenario, p, monitor)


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
