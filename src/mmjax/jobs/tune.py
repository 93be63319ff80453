"""Gradient-based gain tuning through the closed-loop rollout (optax), over a batch of perturbed plants.

The pieces, each a pure function or a small frozen object:

- `Objective`: per sample ``J = ∫ z1ᵀ W z1 dt + ρ ∫ τᵀ τ dt + w_c Σ chattering + w_o ∫ |d_lumped − d̂|² dt``
  read off the finalized rollout metrics (``∫ z1_i² dt = T·rms_z1_i²`` etc.), reduced over the
  batch by the mean or the CVaR at a level α (the mean of the worst (1 − α) fraction: tune
  for the bad tail, not the average). The loss is that value divided by its value at the
  starting gains (so it starts at 1), plus an optional peak-torque hinge
  ``w_p · mean_b Σ_i relu(peak_τ_bi / peak_τ_bi(start) − limit)²``.
- `GainParam`: gains ↔ unconstrained parameters θ. Every tuned gain is log-parameterized
  relative to its start, ``g = g0·exp(θ)`` (positive), and the Lyapunov condition
  h (c1 + k) > ¼ is kept **by reparameterization**: one tuned gain of (h, c1, k) carries a shift,
  e.g. ``h = 1/(4(c1 + k)) + (h0 − 1/(4(c1_0 + k0)))·exp(θ_h)``, so every θ gives
  h (c1 + k) > ¼ exactly; no penalty, no projection.
- `make_optimizer`: ``optax.apply_if_finite(optax.chain(clip_by_global_norm, scale_by_adam,
  scale_by_learning_rate(schedule)))``.
- `train_function`: many optimizer steps per jitted call (``lax.scan`` over steps). Each step
  computes the Adam step from the gradient at the current point, evaluates loss and gradient at
  the candidate and accepts it only if both are finite and no training sample diverged;
  otherwise the candidate is discarded and the next step is halved (it grows back by ×2 on
  every accepted step, up to the full step). So the gradient at an accepted point is reused:
  one gradient evaluation per optimizer step.
- Gradients by reverse mode (``jax.value_and_grad``; the scan is cut into ``jax.checkpoint``
  segments so memory grows with horizon / segment, not with the horizon) or forward mode
  (``jax.jacfwd``: one tangent per tuned scalar, memory independent of the horizon).
  `benchmarks/bench_tune.py` measures both: reverse costs the same for any number of tuned
  scalars, forward grows with it; ``mode = "auto"`` (the default) picks forward up to
  `AUTO_FORWARD_MAX` scalars, where it is the faster one, reverse above.
- The loss normalizers (objective and peak torques at the start) come from the first evaluation
  inside the training scan (gradient stopped), so training compiles one program.

`run_tune` is the ``mmjax tune`` job: disjoint training and validation samples drawn with
`mmjax.mc.draw_samples`, training, then the default and the tuned gains evaluated on the
validation set with the configured switching law and the full Monte Carlo metrics
(results and figures: `mmjax.tune_results`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree

from mmjax.config.validation import EXTRA_SECTIONS, ConfigError, check_value
from mmjax.core.gains import GAIN_NAMES, Gains
from mmjax.core.metrics import DIVERGED, NON_FINITE
from mmjax.core.rollout import System, rollout

TUNABLE = GAIN_NAMES  # c1, k, h, eta, phi, L0
MODES = ("forward", "reverse")
MODE_CHOICES = ("auto", *MODES)
REDUCTIONS = ("mean", "cvar")
WINDOWS = ("late", "all")
SCHEDULES = ("constant", "cosine", "exponential")
TRAIN_SWITCHING = ("auto", "sat", "tanh")
# Gradient mode. Measured on cart2link (benchmarks/bench_tune.py, 12 samples × 4,000 steps, 2 CPU
# cores): a reverse-mode gradient costs 7.6 forward rollouts whatever the number P of tuned scalars, a
# forward-mode one 4.1 (P = 3), 7.4 (P = 9), 9.4 (P = 12). "auto" (the default) takes forward mode up
# to AUTO_FORWARD_MAX tuned scalars (its memory is also independent of the horizon), reverse above.
DEFAULT_MODE = "reverse"  # of a `Problem` built by hand
AUTO_FORWARD_MAX = 9

# key -> (kind, default, choices); vectors are per channel
_SCHEMA: dict[str, tuple] = {
    "gains": ("list", ["c1", "k", "L0"], TUNABLE),
    "per_channel": ("bool", True, None),
    "switching": ("str", "auto", TRAIN_SWITCHING),
    "mode": ("str", "auto", MODE_CHOICES),
    "checkpoint_every": ("int0", 100, None),
    "steps": ("int", 200, None),
    "steps_per_call": ("int", 10, None),
    "learning_rate": ("pos", 0.05, None),
    "schedule": ("str", "cosine", SCHEDULES),
    "final_lr_factor": ("pos", 0.1, None),
    "warmup_steps": ("int0", 0, None),
    "clip_norm": ("pos", 1.0, None),
    "max_factor": ("pos", 20.0, None),
    "reduce": ("str", "cvar", REDUCTIONS),
    "cvar_level": ("pos", 0.8, None),
    "window": ("str", "late", WINDOWS),
    "W": ("vec_nonneg", 1.0, None),
    "rho": ("nonneg", 0.0, None),
    "chattering_weight": ("nonneg", 0.0, None),
    "obs_error_weight": ("nonneg", 0.0, None),
    "peak_tau_limit": ("nonneg", 0.0, None),
    "peak_tau_weight": ("nonneg", 1000.0, None),
    "train_samples": ("int", 16, None),
    "val_samples": ("int", 256, None),
    "val_curve_samples": ("int", 16, None),
    "val_offset": ("int", 1_000_000, None),
    "horizon": ("pos", None, None),
    "transient": ("nonneg", None, None),
}
_KINDS = {"pos": "positive float", "nonneg": "non-negative float",
          "vec_nonneg": "non-negative float or list of n non-negative floats"}  # fmt: skip


def check_tune(raw, cfg, model) -> dict:
    """Validate ``[tune]`` (before anything compiles); returns the resolved section.

    Raises:
        ConfigError: naming the key and what is allowed.
    """
    given = raw is not None
    raw = dict(raw or {})
    for k in raw:
        if k not in _SCHEMA:
            raise ConfigError(f"tune.{k}: unknown key; allowed: {sorted(_SCHEMA)}")
    out: dict[str, Any] = {}
    for k, (kind, default, choices) in _SCHEMA.items():
        key = f"tune.{k}"
        v = raw.get(k, default)
        if v is None:
            out[k] = None
            continue
        if kind == "list":
            if not (isinstance(v, list) and v and all(isinstance(x, str) for x in v)):
                raise ConfigError(f"{key}: expected a non-empty list of gain names, got {v!r}; "
                                  f"allowed names: {list(choices)}")  # fmt: skip
            for x in v:
                if x not in choices:
                    raise ConfigError(f"{key}: {x!r} is not a tunable gain; allowed: {list(choices)}")
            if len(set(v)) != len(v):
                raise ConfigError(f"{key}: duplicates in {v!r}")
            out[k] = [g for g in TUNABLE if g in v]  # canonical order
        elif kind == "bool":
            out[k] = check_value(key, v, "boolean", None, None)
        elif kind == "str":
            out[k] = check_value(key, v, "string", choices, None)
        elif kind == "int":
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"{key}: expected a positive integer, got {v!r}")
            out[k] = v
        elif kind == "int0":
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ConfigError(f"{key}: expected a non-negative integer, got {v!r}")
            out[k] = v
        else:
            out[k] = check_value(key, v, _KINDS[kind], None, model.n if kind.startswith("vec") else None)
    if not 0 < out["cvar_level"] < 1:
        raise ConfigError(f"tune.cvar_level: must be in (0, 1), got {out['cvar_level']}")
    if not out["final_lr_factor"] <= 1:
        raise ConfigError(f"tune.final_lr_factor: must be in (0, 1], got {out['final_lr_factor']}")
    if not out["max_factor"] > 1:
        raise ConfigError(f"tune.max_factor: must be > 1, got {out['max_factor']}")
    if out["warmup_steps"] >= out["steps"]:
        raise ConfigError(f"tune.warmup_steps: must be < tune.steps = {out['steps']}")
    if out["steps"] % out["steps_per_call"]:
        raise ConfigError(f"tune.steps_per_call: must divide tune.steps = {out['steps']}, "
                          f"got {out['steps_per_call']}")  # fmt: skip
    if out["val_curve_samples"] > out["val_samples"]:
        raise ConfigError(f"tune.val_curve_samples: must be <= tune.val_samples = {out['val_samples']}")
    if out["val_offset"] < out["train_samples"]:
        raise ConfigError(
            f"tune.val_offset: must be >= tune.train_samples = {out['train_samples']} so that "
            "training and validation samples are disjoint"
        )
    if not any(out["W"]) and out["rho"] == 0 and out["chattering_weight"] == 0 and out["obs_error_weight"] == 0:
        raise ConfigError("tune.W: the objective is empty; give a positive W, rho, chattering_weight or "
                          "obs_error_weight")  # fmt: skip
    sim = cfg["simulation"]
    horizon = out["horizon"] if out["horizon"] is not None else sim["horizon"]
    transient = out["transient"] if out["transient"] is not None else min(sim["transient"], horizon / 2)
    steps = horizon / sim["dt"]
    if abs(steps - round(steps)) > 1e-6 * max(steps, 1):
        raise ConfigError(f"tune.horizon: must be a whole number of steps dt={sim['dt']}, got {horizon}")
    if transient >= horizon:
        raise ConfigError(f"tune.transient: must be shorter than the training horizon {horizon} s")
    if sim["mode"] == "sampled" and round(steps) % sim["control_period"]:
        raise ConfigError(f"tune.horizon: its {round(steps)} steps must be a multiple of "
                          f"simulation.control_period = {sim['control_period']}")  # fmt: skip
    out["horizon"], out["transient"] = horizon, transient
    if given:
        check_tune_start(out, cfg, model)
    return out


def check_tune_start(spec: dict, cfg: dict, model) -> None:
    """The checks of ``[tune]`` against the rest of the config (observer, starting gains); run by
    `check_tune` when the section is given and by the tune job always (a config without ``[tune]``,
    e.g. SMC alone or a sweep across the stability boundary, must still validate for other jobs)."""
    out = spec
    if "L0" in out["gains"] and cfg["observer"]["kind"] != "ndo":
        raise ConfigError("tune.gains: L0 is tuned but observer.kind = 'none'; set observer.kind = 'ndo' "
                          "or drop L0")  # fmt: skip
    ctrl = cfg["controller"]
    for g in ("k", "eta"):
        if g in out["gains"] and not all(x > 0 for x in ctrl[g]):
            raise ConfigError(f"tune.gains: {g} is log-parameterized and must start positive; "
                              f"controller.{g} = {ctrl[g]}")  # fmt: skip
    bad = [i for i in range(model.n) if not ctrl["h"][i] * (ctrl["c1"][i] + ctrl["k"][i]) > 0.25]
    if bad:
        raise ConfigError(f"controller: tuning must start inside the stability condition h (c1 + k) > 1/4, "
                          f"which fails on channel {bad[0]}; the tuner keeps it by reparameterization")  # fmt: skip


EXTRA_SECTIONS["tune"] = check_tune


# --------------------------------------------------------------------------- objective


@dataclasses.dataclass(frozen=True)
class Objective:
    """Static weights of the per-sample cost and of its batch reduction (hashable).

    W: per-channel weights of ∫ z1_i² dt; rho: weight of ∫ τᵀτ dt (whole run);
    chattering_weight: of Σ_i chattering_i (mean |Δτ_i| per step); obs_error_weight: of
    ∫ |d_lumped − d̂|² dt; window: ``"late"`` (after the transient) or ``"all"`` for the tracking and
    observer-error integrals; reduce: ``"mean"`` or ``"cvar"`` (at cvar_level);
    peak_tau_limit > 0 turns on the peak-torque hinge (relative to the start), weight peak_tau_weight.
    """

    W: tuple = (1.0,)
    rho: float = 0.0
    chattering_weight: float = 0.0
    obs_error_weight: float = 0.0
    window: str = "late"
    reduce: str = "cvar"
    cvar_level: float = 0.8
    peak_tau_limit: float = 0.0
    peak_tau_weight: float = 1000.0

    @classmethod
    def from_section(cls, spec: dict) -> Objective:
        return cls(**{f.name: (tuple(spec[f.name]) if f.name == "W" else spec[f.name])
                      for f in dataclasses.fields(cls)})  # fmt: skip


def sample_costs(metrics: dict, obj: Objective, horizon: float, late: float) -> dict:
    """Per-sample terms of J (each (B,) or ()) from finalized rollout metrics.

    horizon, late: durations (s) of the whole run and of the window after the transient.
    Terms with zero weight are left out (and never differentiated: √ at 0 has no gradient).
    """
    terms = {}
    W = jnp.asarray(obj.W)
    if obj.window == "late":
        z, e, dur = metrics["rms_z1_late"], metrics["rms_obs_error_late"], late
    else:
        z, e, dur = metrics["rms_z1"], metrics["rms_obs_error"], horizon
    if any(obj.W):
        terms["tracking"] = dur * jnp.sum(W * z**2, -1)
    if obj.rho:
        terms["effort"] = obj.rho * horizon * jnp.sum(metrics["rms_tau"] ** 2, -1)
    if obj.chattering_weight:
        terms["chattering"] = obj.chattering_weight * jnp.sum(metrics["chattering"], -1)
    if obj.obs_error_weight:
        terms["obs_error"] = obj.obs_error_weight * dur * jnp.sum(e**2, -1)
    return terms


def cvar(x, level: float):
    """CVaR_level of the empirical distribution of x (B,): the mean of its worst (1 − level) fraction.

    Exact for a fractional tail (the boundary sample gets a fractional weight); differentiable
    in both modes (through a sort).
    """
    b = x.shape[0]
    tail = (1.0 - level) * b
    w = jnp.clip(tail - jnp.arange(b, dtype=x.dtype), 0.0, 1.0)
    return jnp.sum(jnp.sort(x)[::-1] * w) / tail


def reduce_costs(J, obj: Objective):
    return jnp.mean(J) if obj.reduce == "mean" else cvar(J, obj.cvar_level)


class Reference(NamedTuple):
    """Normalizers of the loss from the starting gains: R0 (), peak0 (B, n)."""

    R0: jnp.ndarray
    peak0: jnp.ndarray


# --------------------------------------------------------------------------- parameterization


@dataclasses.dataclass(frozen=True)
class GainParam:
    """Unconstrained θ (dict gain name -> (n,) or ()) ↔ `Gains`, relative to the start `gains0`.

    Non-carrier tuned gains: g = g0·exp(θ). The stability carrier (h if tuned, else c1, else k)
    is g = shift + (g0 − shift0)·exp(θ), where shift keeps h (c1 + k) > ¼ for every θ:
    h: 1/(4(c1 + k)); c1: relu(1/(4h) − k); k: relu(1/(4h) − c1). θ is clipped to
    ±log(max_factor) (the free part of a gain stays within ×/÷ max_factor of its start).
    """

    names: tuple
    per_channel: bool = True
    max_factor: float = 20.0

    @property
    def carrier(self) -> str | None:
        return next((g for g in ("h", "c1", "k") if g in self.names), None)

    def init(self, gains0: Gains) -> dict:
        n = gains0.c1.shape[-1]
        shape = (n,) if self.per_channel else ()
        return {g: jnp.zeros(shape, jnp.float64) for g in self.names}

    @staticmethod
    def _shift(name, c1, k, h):
        if name == "h":
            return 0.25 / (c1 + k)
        if name == "c1":
            return jax.nn.relu(0.25 / h - k)
        return jax.nn.relu(0.25 / h - c1)

    def gains(self, theta: dict, gains0: Gains) -> Gains:
        bound = math.log(self.max_factor)
        t = {g: jnp.clip(theta[g], -bound, bound) for g in self.names}
        vals = {g: getattr(gains0, g) for g in TUNABLE}
        for g in self.names:
            if g != self.carrier:
                vals[g] = vals[g] * jnp.exp(t[g])
        c = self.carrier
        if c is not None:
            g0 = {x: getattr(gains0, x) for x in ("c1", "k", "h")}
            free0 = g0[c] - self._shift(c, g0["c1"], g0["k"], g0["h"])
            shift = self._shift(c, vals["c1"], vals["k"], vals["h"])
            vals[c] = shift + free0 * jnp.exp(t[c])
        return Gains(**vals)

    def clip(self, theta: dict) -> dict:
        bound = math.log(self.max_factor)
        return {g: jnp.clip(v, -bound, bound) for g, v in theta.items()}


# --------------------------------------------------------------------------- loss and gradients


@dataclasses.dataclass(frozen=True)
class Problem:
    """Static description of a tuning problem: closed loop, objective, parameterization, gradient mode."""

    system: System
    objective: Objective
    param: GainParam
    mode: str = DEFAULT_MODE
    checkpoint_every: int = 100

    @property
    def late(self) -> float:
        return (self.system.n_steps - self.system.transient_steps) * self.system.dt


def batch_metrics(system: System, scenarios, gains: Gains, checkpoint_every: int = 0) -> dict:
    """Rollout metrics of a batch of scenarios (leading axis B) under shared gains."""
    return jax.vmap(lambda s: rollout(system, s, gains, checkpoint_every=checkpoint_every).metrics)(scenarios)


def _failed(metrics):
    return (metrics["status"] == DIVERGED) | (metrics["status"] == NON_FINITE)


def evaluate(problem: Problem, gains: Gains, scenarios, checkpoint_every: int = 0):
    """(R, J (B,), terms, metrics) at `gains`: the reduced objective before normalization."""
    m = batch_metrics(problem.system, scenarios, gains, checkpoint_every)
    terms = sample_costs(m, problem.objective, problem.system.horizon, problem.late)
    J = sum(terms.values())
    return reduce_costs(J, problem.objective), J, terms, m


@functools.partial(jax.jit, static_argnums=0)
def _reference(problem: Problem, gains0: Gains, scenarios) -> Reference:
    R, _, _, m = evaluate(problem, gains0, scenarios)
    return Reference(R, m["peak_tau"])


def make_reference(problem: Problem, gains0: Gains, scenarios) -> Reference:
    """Loss normalizers at the starting gains (a forward pass, jitted; cached per problem)."""
    return _reference(dataclasses.replace(problem, mode="forward"), gains0, scenarios)


def unset_reference(scenarios) -> Reference:
    """A `Reference` of NaNs: `loss_fn` then normalizes by the values at the point it evaluates."""
    q0 = scenarios.q0
    return Reference(jnp.asarray(jnp.nan, q0.dtype), jnp.full(q0.shape, jnp.nan, q0.dtype))


def loss_fn(problem: Problem, theta: dict, gains0: Gains, scenarios, ref: Reference):
    """Normalized loss and aux (objective, peak_penalty, n_failed, peak_ratio_max, ref).

    With an unset `ref` (NaN, see `unset_reference`) the normalizers are this evaluation's own values
    with their gradient stopped, so the loss is 1 (+ the hinge) there and the gradient is the one a
    constant reference would give; aux["ref"] returns them, so the training loop needs no separate
    (separately compiled) reference pass.
    """
    gains = problem.param.gains(theta, gains0)
    ck = problem.checkpoint_every if problem.mode == "reverse" else 0
    R, J, terms, m = evaluate(problem, gains, scenarios, ck)
    fresh = jnp.isnan(ref.R0)
    ref = Reference(jnp.where(fresh, jax.lax.stop_gradient(R), ref.R0),
                    jnp.where(fresh, jax.lax.stop_gradient(m["peak_tau"]), ref.peak0))  # fmt: skip
    obj = problem.objective
    loss = R / ref.R0
    aux = {"objective": R / ref.R0}
    if obj.peak_tau_limit > 0:
        excess = jax.nn.relu(m["peak_tau"] / ref.peak0 - obj.peak_tau_limit)
        pen = obj.peak_tau_weight * jnp.mean(jnp.sum(excess**2, -1))
        loss = loss + pen
        aux["peak_penalty"] = pen
    else:
        aux["peak_penalty"] = jnp.zeros_like(loss)
    aux["n_failed"] = jnp.sum(_failed(m))
    aux["peak_ratio_max"] = jnp.max(m["peak_tau"] / ref.peak0)
    aux["ref"] = ref
    return loss, aux


def value_and_grad(problem: Problem, mode: str | None = None):
    """``vg(theta, gains0, scenarios, ref) -> ((loss, aux), grad)`` in reverse or forward mode."""
    mode = mode or problem.mode
    if mode not in MODES:
        raise ValueError(f"tune.mode: {mode!r}; allowed: {list(MODES)}")
    prob = dataclasses.replace(problem, mode=mode)
    f = lambda th, g0, s, r: loss_fn(prob, th, g0, s, r)  # noqa: E731
    if mode == "reverse":
        return jax.value_and_grad(f, has_aux=True)

    def vg(theta, gains0, scenarios, ref):
        flat, unravel = ravel_pytree(theta)

        def fl(x):
            loss, aux = f(unravel(x), gains0, scenarios, ref)
            return loss, (loss, aux)

        jac, (loss, aux) = jax.jacfwd(fl, has_aux=True)(flat)
        return (loss, aux), unravel(jac)

    return vg


# --------------------------------------------------------------------------- optimizer and training


def make_optimizer(spec: dict) -> optax.GradientTransformation:
    """Clip by global norm → Adam → learning-rate schedule (optional linear warmup); non-finite updates skipped."""
    lr, final, warm = spec["learning_rate"], spec["final_lr_factor"], spec.get("warmup_steps", 0)
    steps = spec["steps"] - warm
    if spec["schedule"] == "constant":
        sched = optax.constant_schedule(lr)
    elif spec["schedule"] == "cosine":
        sched = optax.cosine_decay_schedule(lr, steps, alpha=final)
    else:
        sched = optax.exponential_decay(lr, transition_steps=steps, decay_rate=final)
    if warm:
        sched = optax.join_schedules([optax.linear_schedule(lr / warm, lr, warm), sched], [warm])
    tx = optax.chain(
        optax.clip_by_global_norm(spec["clip_norm"]),
        optax.scale_by_adam(),
        optax.scale_by_learning_rate(sched),
    )
    return optax.apply_if_finite(tx, max_consecutive_errors=spec["steps"])


class TrainState(NamedTuple):
    """theta: last accepted parameters, with loss, aux, grad and opt_state there;
    cand: the next point to evaluate (proposed from grad with cand_opt_state); step_scale: halved on a
    rejected candidate, doubled (up to 1) on an accepted one; ref: the loss normalizers, set by the
    first accepted evaluation (the start)."""

    theta: dict
    loss: jnp.ndarray
    aux: dict
    grad: dict
    opt_state: Any
    cand: dict
    cand_opt_state: Any
    step_scale: jnp.ndarray
    ref: Reference


def _norm(tree):
    return jnp.sqrt(sum(jnp.sum(x * x) for x in jax.tree_util.tree_leaves(tree)))


def _finite(tree):
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)]))


def init_state(problem: Problem, optimizer, gains0: Gains, scenarios) -> TrainState:
    """State whose first candidate is the start θ = 0 (nothing evaluated yet: loss and ref NaN)."""
    theta = problem.param.init(gains0)
    ref = unset_reference(scenarios)
    (_, aux), _ = jax.eval_shape(value_and_grad(problem), theta, gains0, scenarios, ref)
    aux0 = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), aux)
    zeros = jax.tree_util.tree_map(jnp.zeros_like, theta)
    opt0 = optimizer.init(theta)
    nan = jnp.asarray(jnp.nan, jnp.float64)
    return TrainState(theta, nan, aux0, zeros, opt0, theta, opt0, jnp.asarray(1.0, jnp.float64), ref)


def train_function(problem: Problem, optimizer: optax.GradientTransformation, steps_per_call: int):
    """jitted ``(state, gains0, scenarios) -> (state, history)``: `steps_per_call` optimizer steps.

    One step = one loss-and-gradient evaluation, at the candidate; it is accepted iff loss and
    gradient are finite and no training sample diverged. The next candidate is the Adam step
    (scaled by step_scale) from the last accepted point. history (per step): loss, objective,
    peak_penalty, grad_norm at the accepted point, accepted, step_scale used, theta accepted.
    """
    vg = value_and_grad(problem)

    @jax.jit
    def run(state, gains0, scenarios):
        def propose(theta, grad, opt_state, scale):
            updates, new_opt = optimizer.update(grad, opt_state, theta)
            updates = jax.tree_util.tree_map(lambda u: scale * u, updates)
            return problem.param.clip(optax.apply_updates(theta, updates)), new_opt

        def one(state: TrainState, _):
            (loss, aux), grad = vg(state.cand, gains0, scenarios, state.ref)
            ok = jnp.isfinite(loss) & _finite(grad) & (aux["n_failed"] == 0)
            pick = lambda a, b: jax.tree_util.tree_map(lambda x, y: jnp.where(ok, x, y), a, b)  # noqa: E731
            theta, opt_state = pick(state.cand, state.theta), pick(state.cand_opt_state, state.opt_state)
            grad, loss, aux = pick(grad, state.grad), jnp.where(ok, loss, state.loss), pick(aux, state.aux)
            scale = jnp.where(ok, jnp.minimum(1.0, 2 * state.step_scale), 0.5 * state.step_scale)
            cand, cand_opt = propose(theta, grad, opt_state, scale)
            new = TrainState(theta, loss, aux, grad, opt_state, cand, cand_opt, scale, pick(aux["ref"], state.ref))
            hist = dict(loss=loss, objective=aux["objective"], peak_penalty=aux["peak_penalty"],
                        grad_norm=_norm(grad), accepted=ok, step_scale=state.step_scale,
                        theta=theta)  # fmt: skip
            return new, hist

        return jax.lax.scan(one, state, None, length=steps_per_call)

    return run


def validation_loss(problem: Problem, gains: Gains, scenarios, ref: Reference) -> tuple[float, float]:
    """(loss, objective) at `gains`, the same as `loss_fn` but through the compiled reference pass
    (shared with the training set's when the batch sizes match), the peak hinge on the host."""
    R, peak = jax.device_get(make_reference(problem, gains, scenarios))
    R0, peak0 = jax.device_get(ref)
    obj = problem.objective
    objective = float(R / R0)
    pen = 0.0
    if obj.peak_tau_limit > 0:
        excess = np.maximum(peak / peak0 - obj.peak_tau_limit, 0.0)
        pen = obj.peak_tau_weight * float(np.mean(np.sum(excess**2, -1)))
    return objective + pen, objective


@functools.partial(jax.jit, static_argnums=0)
def _loss(problem, theta, gains0, scenarios, ref):
    return loss_fn(problem, theta, gains0, scenarios, ref)


def loss_function(problem: Problem):
    """jitted forward-only ``(theta, gains0, scenarios, ref) -> (loss, aux)`` (validation curve; cached)."""
    return functools.partial(_loss, dataclasses.replace(problem, mode="forward"))


@dataclasses.dataclass
class TuneHistory:
    """Per optimizer step t = 0..S−1 (t = 0: the start): loss, objective, peak_penalty, grad_norm at the
    accepted point after step t, accepted, step_scale, gains (name -> (S, n)); val_step, val_loss,
    val_objective: the validation loss curve (once per jitted call, and at the start)."""

    loss: np.ndarray
    objective: np.ndarray
    peak_penalty: np.ndarray
    grad_norm: np.ndarray
    accepted: np.ndarray
    step_scale: np.ndarray
    gains: dict
    val_step: np.ndarray
    val_loss: np.ndarray
    val_objective: np.ndarray
    seconds_per_step: float
    compile_seconds: float


@dataclasses.dataclass
class TuneOutcome:
    gains: Gains
    theta: dict
    history: TuneHistory


def tune_gains(problem: Problem, spec: dict, gains0: Gains, train, val=None, progress=None) -> TuneOutcome:
    """Tune `gains0` on the training scenarios `train` (batched, leading axis B).

    Args:
        problem: closed loop (with the training switching law), objective, parameterization, mode.
        spec: the resolved ``[tune]`` section (steps, steps_per_call, optimizer settings).
        gains0: starting gains; train, val: batched scenarios (val: for the validation loss curve).
        progress: optional callable(step, loss, val_loss) after every jitted call.
    Returns:
        `TuneOutcome` with the tuned gains (the last accepted point), θ and the histories.
    Raises:
        ValueError: when the loss at the starting gains is not finite or a training sample diverges there.
    """
    opt = make_optimizer(spec)
    t0 = time.perf_counter()
    state = init_state(problem, opt, gains0, train)
    k = spec["steps_per_call"]
    run = train_function(problem, opt, k).lower(state, gains0, train).compile()
    if val is not None:
        vref = make_reference(problem, gains0, val)
    compile_s = time.perf_counter() - t0
    to_gains = jax.jit(lambda th: problem.param.gains(th, gains0))

    vsteps, vl, vo = [], [], []

    def validate_now(step, theta):
        if val is None:
            return None
        loss, objective = validation_loss(problem, to_gains(theta), val, vref)
        vsteps.append(step), vl.append(loss), vo.append(objective)
        return loss

    validate_now(0, state.theta)
    hists, t_run, done = [], 0.0, 0
    while done < spec["steps"]:
        t = time.perf_counter()
        state, h = jax.block_until_ready(run(state, gains0, train))
        t_run += time.perf_counter() - t
        hists.append(jax.tree_util.tree_map(np.asarray, h))
        if done == 0 and not hists[0]["accepted"][0]:
            raise ValueError("tune: the loss at the starting gains is not finite or a training sample "
                             "diverges there; start from gains that run (mmjax mc) first")  # fmt: skip
        done += k
        v = validate_now(done - 1, state.theta)
        if progress is not None:
            progress(done, float(h["loss"][-1]), v)
    cat = lambda key: np.concatenate([x[key] for x in hists])  # noqa: E731
    theta_hist = {g: np.concatenate([x["theta"][g] for x in hists]) for g in problem.param.names}
    gains_hist = jax.jit(jax.vmap(lambda th: problem.param.gains(th, gains0)))(theta_hist)
    history = TuneHistory(
        loss=cat("loss"),
        objective=cat("objective"),
        peak_penalty=cat("peak_penalty"),
        grad_norm=cat("grad_norm"),
        accepted=cat("accepted"),
        step_scale=cat("step_scale"),
        gains={g: np.asarray(getattr(gains_hist, g)) for g in TUNABLE},
        val_step=np.asarray(vsteps, np.int64),
        val_loss=np.asarray(vl),
        val_objective=np.asarray(vo),
        seconds_per_step=t_run / max(done, 1),
        compile_seconds=compile_s,
    )
    return TuneOutcome(problem.param.gains(state.theta, gains0), state.theta, history)


# --------------------------------------------------------------------------- the job


def training_switching(spec: dict, configured: str) -> str:
    """The law used while tuning: ``auto`` replaces ``sign`` by ``tanh`` and keeps sat / tanh."""
    if spec["switching"] != "auto":
        return spec["switching"]
    return "tanh" if configured == "sign" else configured


def n_tuned(spec: dict, n: int) -> int:
    """Number of tuned scalars: one per gain, or one per gain and channel."""
    return len(spec["gains"]) * (n if spec["per_channel"] else 1)


def resolve_mode(spec: dict, n: int) -> str:
    """``tune.mode``, with ``auto`` resolved: forward mode up to AUTO_FORWARD_MAX tuned scalars."""
    if spec["mode"] != "auto":
        return spec["mode"]
    return "forward" if n_tuned(spec, n) <= AUTO_FORWARD_MAX else "reverse"


def make_problem(cfg: dict, mode: str | None = None) -> Problem:
    """The tuning problem of a validated config: the training closed loop (training horizon and
    switching law), objective, parameterization and gradient mode from ``[tune]``."""
    from mmjax.engine.build import build_system
    from mmjax.core.models import get_model

    spec = cfg["tune"]
    check_tune_start(spec, cfg, get_model(cfg["model"]["name"]))
    dt = cfg["simulation"]["dt"]
    system = build_system(cfg, switching=training_switching(spec, cfg["controller"]["switching"]))
    system = dataclasses.replace(
        system, n_steps=round(spec["horizon"] / dt), transient_steps=round(spec["transient"] / dt)
    )
    return Problem(
        system=system,
        objective=Objective.from_section(spec),
        param=GainParam(tuple(spec["gains"]), spec["per_channel"], spec["max_factor"]),
        mode=mode or resolve_mode(spec, len(cfg["controller"]["c1"])),
        checkpoint_every=spec["checkpoint_every"],
    )


def sample_indices(spec: dict) -> tuple[np.ndarray, np.ndarray]:
    """Training indices [0, train_samples) and validation indices [val_offset, val_offset + val_samples)."""
    train = np.arange(spec["train_samples"], dtype=np.int32)
    val = (spec["val_offset"] + np.arange(spec["val_samples"])).astype(np.int32)
    return train, val


def validation_metrics(plan, gains: Gains, indices: np.ndarray, variant: str) -> dict:
    """Full Monte Carlo metrics (configured law and horizon) of samples `indices`, in padded chunks."""
    from mmjax.jobs.montecarlo import chunk_function

    f = chunk_function(plan, variant)
    size = min(plan.chunk_size, len(indices))
    out: dict = {}
    for lo in range(0, len(indices), size):
        idx = indices[lo : lo + size]
        rows = len(idx)
        idx = np.concatenate([idx, np.full(size - rows, idx[-1], np.int32)])
        m, _ = jax.block_until_ready(f(jnp.asarray(idx), gains))
        for key, x in m.items():
            out.setdefault(key, []).append(np.asarray(x)[:rows])
    return {key: np.concatenate(v) for key, v in out.items()}


@dataclasses.dataclass
class TuneResult:
    path: Path
    gains_toml: Path
    config_toml: Path
    figures: list
    summary: str
    default: dict
    tuned: dict
    outcome: TuneOutcome
    seconds: dict


def run_tune(cfg: dict, out_dir=None, progress: bool | None = None, report: bool = True) -> TuneResult:
    """The ``mmjax tune`` job.

    Trains on samples [0, train_samples), draws the validation loss curve from the first
    val_curve_samples validation samples, evaluates the default and the tuned gains on the
    validation samples [val_offset, val_offset + val_samples) with the configured switching
    law and horizon, and writes (in ``out_dir``, default ``results/<run.name>``): ``tune.h5``,
    ``tuned_gains.toml`` ([controller] + [observer] snippet), ``tuned_config.toml`` (the whole
    config with the tuned gains, for ``mmjax mc`` / ``mmjax simulate``), ``loss_curve.png``,
    ``hist_*.png`` and ``percentiles.md/.csv`` (default vs tuned).
    """
    import sys

    from mmjax.store import tune as tune_results
    from mmjax.jobs.montecarlo import draw_samples, make_plan
    from mmjax.core.models import get_model
    from mmjax.provenance import provenance

    spec = cfg["tune"]
    check_tune_start(spec, cfg, get_model(cfg["model"]["name"]))  # refused before anything compiles
    out = Path(out_dir) if out_dir is not None else Path("results") / cfg["run"]["name"]
    prov = provenance(cfg["run"]["seed"])
    plan = make_plan(cfg)
    problem = make_problem(cfg)
    train_idx, val_idx = sample_indices(spec)
    train, _ = jax.jit(lambda i: draw_samples(plan, i))(jnp.asarray(train_idx))
    curve, _ = jax.jit(lambda i: draw_samples(plan, i))(jnp.asarray(val_idx[: spec["val_curve_samples"]]))
    show = sys.stderr.isatty() if progress is None else progress

    def report_progress(step, loss, vloss):
        if show:
            print(f"tune step {step:4d}/{spec['steps']}: train loss {loss:.4g}, validation loss {vloss:.4g}",
                  file=sys.stderr, flush=True)  # fmt: skip

    t0 = time.perf_counter()
    outcome = tune_gains(problem, spec, plan.gains, train, curve, progress=report_progress)
    t_train = time.perf_counter() - t0
    t0 = time.perf_counter()
    variant = cfg["observer"]["kind"]
    default = validation_metrics(plan, plan.gains, val_idx, variant)
    tuned = validation_metrics(plan, outcome.gains, val_idx, variant)
    t_val = time.perf_counter() - t0
    seconds = dict(train=t_train - outcome.history.compile_seconds, compile=outcome.history.compile_seconds,
                   per_step=outcome.history.seconds_per_step, validation=t_val)  # fmt: skip
    path = tune_results.write_tune_file(out / "tune.h5", cfg, prov, problem, plan.gains, outcome,
                                        train_idx, val_idx, {"default": default, "tuned": tuned}, seconds)  # fmt: skip
    gains_toml, config_toml = tune_results.write_tuned_toml(out, cfg, outcome.gains, path)
    figures = tune_results.report_tune(path, out) if report else []
    summary = tune_results.summary_text(path)
    return TuneResult(path, gains_toml, config_toml, figures, summary, default, tuned, outcome, seconds)
