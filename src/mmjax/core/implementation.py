"""The loop as it is built: sensors, delays and actuators between the plant and a sampled law.

In ``sampled`` mode the law runs every Ts = control_every·dt on what the
sensors give it and its command reaches the plant through the actuators. The
ideal implementation measures q, q̇ exactly, without delay, and applies the
(saturated) command at once. `Implementation` (static, part of
`mmjax.core.loop.System`) says which of these effects a loop has;
`ImplementationParams` (traced, per sample, in `mmjax.core.loop.Plant`)
holds their values, so sweeps, tuning and the sampler reach them. An effect
that is off costs nothing: its code is not traced.

At a control tick k (t = k·Ts), in this order:

1. **Sensors.** q_s = q + b_q + g_q + w_q and q̇_s = q̇ + b_q̇ + g_q̇ + w_q̇:
   a constant bias b (per sample), first-order Gauss–Markov noise g
   (g_k = φ g_{k−1} + σ√(1 − φ²) ν_k, φ = exp(−Ts/τ_c), stationary std σ, started
   from its stationary law) and white noise w (std in `Plant.q_noise`, `qd_noise`).
2. **Encoder quantization** of q: q_s ← r·round(q_s / r), resolution r per channel
   (units of q; 0: none).
3. **Velocity.** ``measured``: q̇_s; ``difference``: the backward difference
   (q_s,k − q_s,k−1)/Ts of the (quantized) positions; ``filter``: that difference
   through a first-order low-pass v_k = v_{k−1} + a (diff_k − v_{k−1}),
   a = 1 − exp(−ω_c Ts) (cutoff ω_c, rad/s). Both start from zero velocity
   (the first tick's difference is 0).
4. **Measurement delay** of d_m whole periods: the law at tick k sees the
   measurement of tick k − d_m (before the first d_m ticks: the first tick's measurement,
   with its bias, noise and quantization; the sensors give nothing earlier).
5. The law computes τ_cmd (its observer sees its own saturated command).
6. **Input delay** of d_u whole periods: the command of tick k − d_u leaves the
   controller at tick k (before: zero), and is held over the period.
7. **Actuator lag**: τ_a' = ω_a (τ_u − τ_a) per joint (bandwidth ω_a, rad/s; inf: none),
   solved exactly for the held τ_u at every RK4 stage; then saturation,
   τ = clip(τ_a, ±tau_max).

Delays are traced integers 0 ≤ d ≤ slots, read from fixed-size buffers of
`Implementation.input_delay_slots` / `measurement_delay_slots` entries carried in
the scan state.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mmjax.core.pytree import pytree_dataclass
from mmjax.core.svec import SVec, cmap
from mmjax.domain.choices import VelocityEstimate


@dataclasses.dataclass(frozen=True)
class Implementation:
    """Which implementation effects a sampled loop has (static: changing it recompiles).

    input_delay_slots, measurement_delay_slots: the largest delay any sample may have (control
    periods): the buffer lengths. quantized: encoder quantization of q. velocity: what the law takes
    for q̇ (`mmjax.domain.choices.VelocityEstimate`). actuator_lag: first-order actuators. white_noise,
    bias, markov_noise: the sensor error terms.
    """

    input_delay_slots: int = 0
    measurement_delay_slots: int = 0
    quantized: bool = False
    velocity: VelocityEstimate = VelocityEstimate.MEASURED
    actuator_lag: bool = False
    white_noise: bool = False
    bias: bool = False
    markov_noise: bool = False

    def __post_init__(self):
        object.__setattr__(self, "velocity", VelocityEstimate(self.velocity))

    @property
    def ideal(self) -> bool:
        """No effect at all: exact, undelayed measurement and instantaneous actuators."""
        return self == IDEAL


IDEAL = Implementation()


@pytree_dataclass
class ImplementationParams:
    """Traced values of the implementation effects of one sample (see the module docstring).

    input_delay, measurement_delay: int32 () control periods; resolution: (n,) encoder resolution
    (units of q, 0: none); velocity_cutoff: () rad/s; actuator_bandwidth: (n,) rad/s (inf: none);
    q_bias, qd_bias: (n,) sensor biases (units of q, q̇); q_markov, qd_markov: (n,) stationary std of the
    Gauss–Markov noise; markov_time: () its correlation time τ_c (s).
    """

    input_delay: jnp.ndarray
    measurement_delay: jnp.ndarray
    resolution: jnp.ndarray
    velocity_cutoff: jnp.ndarray
    actuator_bandwidth: jnp.ndarray
    q_bias: jnp.ndarray
    qd_bias: jnp.ndarray
    q_markov: jnp.ndarray
    qd_markov: jnp.ndarray
    markov_time: jnp.ndarray

    @classmethod
    def ideal(cls, n: int, dtype=jnp.float64) -> ImplementationParams:
        """No delay, no quantization, instantaneous actuators, no sensor errors."""
        zeros = jnp.zeros((n,), dtype)
        return cls(
            jnp.int32(0),
            jnp.int32(0),
            zeros,
            jnp.asarray(100.0, dtype),
            jnp.full((n,), jnp.inf, dtype),
            zeros,
            zeros,
            zeros,
            zeros,
            jnp.asarray(0.1, dtype),
        )


class ImplementationState(NamedTuple):
    """What the implementation carries from tick to tick (empty tuples for effects that are off).

    measurements: the last `measurement_delay_slots` measurements (q_s, q̇_s), newest first;
    commands: the last `input_delay_slots` commands, newest first; q_prev: the previous tick's
    measured position (velocity estimates); velocity: the low-pass state (``filter``);
    markov: the Gauss–Markov states (g_q, g_q̇); tau_act: the actuator outputs τ_a; tau_out: the
    command leaving the controller, held over the period; tau_cmd: the law's last command, kept where an
    input delay makes it differ from `tau_out`.
    """

    measurements: tuple = ()
    commands: tuple = ()
    q_prev: Any = ()
    velocity: Any = ()
    markov: Any = ()
    tau_act: Any = ()
    tau_out: Any = ()
    tau_cmd: Any = ()


def quantize(q, resolution):
    """r·round(q / r) per channel; q itself where r = 0."""

    def one(x, r):
        safe = jnp.where(r > 0, r, 1.0)
        return jnp.where(r > 0, safe * jnp.round(x / safe), x)

    return cmap(one, q, resolution)


def pick(candidates: tuple, index):
    """candidates[index] for a traced integer index in [0, len) (a chain of selects; pytrees alike)."""
    out = candidates[0]
    for j, c in enumerate(candidates[1:], start=1):
        out = jax.tree_util.tree_map(lambda a, b, j=j: jnp.where(index == j, b, a), out, c)
    return out


def delay_line(buffer: tuple, value, delay):
    """(value delayed by `delay` pushes, buffer after pushing `value`); buffer newest first."""
    if not buffer:
        return value, buffer
    history = (value, *buffer)
    return pick(history, delay), history[:-1]


def markov_factor(ts: float, correlation_time):
    """φ = exp(−Ts/τ_c) of the Gauss–Markov noise sampled every `ts` seconds."""
    return jnp.exp(-ts / correlation_time)


def lag_response(tau_act, target, bandwidth, h):
    """τ_a(h) of τ_a' = ω (target − τ_a) from τ_a(0) = `tau_act` for a constant target (ω = inf: target)."""
    decay = jnp.exp(-bandwidth * h)
    return target + (tau_act - target) * decay


def init_state(impl: Implementation, prm: ImplementationParams, q0: SVec, qd0: SVec, key) -> ImplementationState:
    """The implementation's state at t = 0: buffers of zeros (commands) and of the initial state (measurements:
    placeholders, `sense` fills them with the first tick's measurement); Gauss–Markov states from their stationary
    law (key: this sample's sensor key)."""
    zeros = cmap(jnp.zeros_like, q0)
    markov = ()
    if impl.markov_noise:
        k = jax.random.fold_in(jax.random.wrap_key_data(key), 2**32 - 1)  # no tick has this index
        gq, gqd = jax.random.normal(k, (2, len(q0)), dtype=q0[0].dtype)
        markov = (SVec.of(prm.q_markov * gq), SVec.of(prm.qd_markov * gqd))
    return ImplementationState(
        measurements=((q0, qd0),) * impl.measurement_delay_slots,
        commands=(zeros,) * impl.input_delay_slots,
        q_prev=q0 if impl.velocity != VelocityEstimate.MEASURED else (),
        velocity=zeros if impl.velocity == VelocityEstimate.FILTER else (),
        markov=markov,
        tau_act=zeros if impl.actuator_lag else (),
        tau_out=zeros,
        tau_cmd=zeros if impl.input_delay_slots else (),
    )


def sense(
    impl: Implementation,
    prm: ImplementationParams,
    state: ImplementationState,
    q,
    qd,
    k,
    ts: float,
    key,
    q_noise,
    qd_noise,
) -> tuple[tuple, ImplementationState]:
    """((q, q̇) the law sees at tick k, new state) from the true q, q̇ (steps 1–4 of the module docstring).

    k: int32 () tick index; ts: the control period (s); key: this sample's sensor key data (white and
    Gauss–Markov noise of tick k from fold_in(key, k)); q_noise, qd_noise: white-noise std (n,).
    """
    qs, qds = q, qd
    if impl.bias:
        qs, qds = qs + prm.q_bias, qds + prm.qd_bias
    markov = state.markov
    if impl.white_noise or impl.markov_noise:
        base = jax.random.fold_in(jax.random.wrap_key_data(key), k)
        if impl.white_noise:
            nq, nqd = jax.random.normal(base, (2, len(q)), dtype=q[0].dtype)
            qs, qds = qs + q_noise * nq, qds + qd_noise * nqd
        if impl.markov_noise:
            phi = markov_factor(ts, prm.markov_time)
            gain = jnp.sqrt(1 - phi * phi)
            wq, wqd = jax.random.normal(jax.random.fold_in(base, 1), (2, len(q)), dtype=q[0].dtype)
            gq, gqd = state.markov
            markov = (phi * gq + gain * prm.q_markov * wq, phi * gqd + gain * prm.qd_markov * wqd)
            qs, qds = qs + markov[0], qds + markov[1]
    if impl.quantized:
        qs = quantize(qs, prm.resolution)
    q_prev, velocity = state.q_prev, state.velocity
    first = k == 0
    if impl.velocity != VelocityEstimate.MEASURED:
        diff = cmap(lambda a, b: jnp.where(first, 0.0, (a - b) / ts), qs, q_prev)
        if impl.velocity == VelocityEstimate.FILTER:
            a = 1 - jnp.exp(-prm.velocity_cutoff * ts)
            velocity = velocity + a * (diff - velocity)
            qds = velocity
        else:
            qds = diff
        q_prev = qs
    buffer = state.measurements
    if buffer:  # before the first d_m ticks the law sees the first measurement (tick 0's), not the true state
        fill = lambda old, new: jnp.where(first, new, old)  # noqa: E731
        buffer = tuple(jax.tree_util.tree_map(fill, entry, (qs, qds)) for entry in buffer)
    seen, measurements = delay_line(buffer, (qs, qds), prm.measurement_delay)
    new = state._replace(measurements=measurements, q_prev=q_prev, velocity=velocity, markov=markov)
    return seen, new


def command(
    impl: Implementation, prm: ImplementationParams, state: ImplementationState, tau_cmd
) -> ImplementationState:
    """The state after the law commands `tau_cmd` at a tick: the (delayed) command leaving the controller
    is `tau_out` until the next tick (step 6)."""
    out, commands = delay_line(state.commands, tau_cmd, prm.input_delay)
    return state._replace(commands=commands, tau_out=out, tau_cmd=tau_cmd if commands else ())


def actuator_torques(impl: Implementation, prm: ImplementationParams, state: ImplementationState, dt: float):
    """(τ_a at the four RK4 stages of a plant step (0, dt/2, dt/2, dt), τ_a at its end): before saturation.
    An infinite bandwidth follows the command at once, from the step's start (the loop without lag)."""
    if not impl.actuator_lag:
        return (state.tau_out,) * 4, state.tau_out

    def at(h):
        return cmap(lambda a, u, w: lag_response(a, u, w, h), state.tau_act, state.tau_out, prm.actuator_bandwidth)

    start = cmap(lambda a, u, w: jnp.where(jnp.isinf(w), u, a), state.tau_act, state.tau_out, prm.actuator_bandwidth)
    half, end = at(dt / 2), at(dt)
    return (start, half, half, end), end
