"""Training: optax optimizer, many accept/reject steps per jitted call, the tuning loop.

- `make_optimizer`: ``optax.apply_if_finite(optax.chain(clip_by_global_norm, scale_by_adam,
  scale_by_learning_rate(schedule)))``.
- `train_function`: many optimizer steps per jitted call (``lax.scan`` over steps). Each step
  computes the Adam step from the gradient at the current point, evaluates loss and gradient at
  the candidate and accepts it only if both are finite and no training sample diverged;
  otherwise the candidate is discarded and the next step is halved (it grows back by ×2 on
  every accepted step, up to the full step). One gradient evaluation per optimizer step.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mmjax.config.section_types import TuneSection
from mmjax.engine.interrupts import interruptible, raise_if_interrupted
from mmjax.engine.programs import compile_cached, eval_shape_cached
from mmjax.search.tuning.loss import (
    Problem,
    Reference,
    loss_fn,
    make_reference,
    unset_reference,
    validation_loss,
    value_and_grad,
)


def make_optimizer(tune: TuneSection) -> optax.GradientTransformation:
    """Clip by global norm → Adam → learning-rate schedule (optional linear warmup); non-finite updates skipped."""
    lr, final, warm = tune.learning_rate, tune.final_lr_factor, tune.warmup_steps
    steps = tune.steps - warm
    if tune.schedule == "constant":
        sched = optax.constant_schedule(lr)
    elif tune.schedule == "cosine":
        sched = optax.cosine_decay_schedule(lr, steps, alpha=final)
    else:
        sched = optax.exponential_decay(lr, transition_steps=steps, decay_rate=final)
    if warm:
        sched = optax.join_schedules([optax.linear_schedule(lr / warm, lr, warm), sched], [warm])
    tx = optax.chain(
        optax.clip_by_global_norm(tune.clip_norm),
        optax.scale_by_adam(),
        optax.scale_by_learning_rate(sched),
    )
    return optax.apply_if_finite(tx, max_consecutive_errors=tune.steps)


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


def init_state(problem: Problem, optimizer, gains0: dict, scenarios) -> TrainState:
    """State whose first candidate is the start θ = 0 (nothing evaluated yet: loss and ref NaN)."""
    theta = problem.param.init(gains0)
    ref = unset_reference(scenarios)
    # aux's structure from the loss alone: tracing the gradient for it would take seconds
    forward = dataclasses.replace(problem, mode="forward")
    fn = functools.partial(loss_fn, forward)
    _, aux = eval_shape_cached(fn, (theta, gains0, scenarios, ref), forward, "tune-aux")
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
            hist = dict(
                loss=loss,
                objective=aux["objective"],
                peak_penalty=aux["peak_penalty"],
                grad_norm=_norm(grad),
                accepted=ok,
                step_scale=state.step_scale,
                theta=theta,
            )
            return new, hist

        return jax.lax.scan(one, state, None, length=steps_per_call)

    return run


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
    gains: dict
    theta: dict
    history: TuneHistory


@dataclasses.dataclass
class Checkpoint:
    """Where training stands after `done` optimizer steps: the `TrainState` leaves, the per-call histories,
    the validation curve so far and the training seconds (what `tune_gains` needs to go on)."""

    done: int
    state_leaves: list
    hists: list
    val: tuple  # (steps, losses, objectives)
    t_run: float


def tune_gains(
    problem: Problem,
    tune: TuneSection,
    gains0: dict,
    train,
    val=None,
    progress=None,
    resume: Checkpoint | None = None,
    checkpoint=None,
) -> TuneOutcome:
    """Tune `gains0` on the training scenarios `train` (batched, leading axis B).

    Args:
        problem: closed loop (with the training switching law), objective, parameterization, mode.
        tune: the resolved ``[tune]`` section (steps, steps_per_call, optimizer settings).
        gains0: starting gains; train, val: batched scenarios (val: for the validation loss curve).
        progress: optional callable(step, loss, val_loss) after every jitted call.
        resume: a `Checkpoint` to go on from (the same problem and spec); checkpoint: optional
            callable(Checkpoint) after every jitted call (e.g. to save it).
    Returns:
        `TuneOutcome` with the tuned gains (the last accepted point), θ and the histories.
    Raises:
        ValueError: when the loss at the starting gains is not finite or a training sample diverges there.
    """
    opt = make_optimizer(tune)
    t0 = time.perf_counter()
    state = init_state(problem, opt, gains0, train)
    k = tune.steps_per_call
    # the optimizer's settings come from tune: (problem, tune, k) is all the program depends on
    run = compile_cached(train_function(problem, opt, k), (state, gains0, train), (problem, tune, k), "tune-train")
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

    hists, t_run, done = [], 0.0, 0
    if resume is not None:
        treedef = jax.tree_util.tree_structure(state)
        state = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(x) for x in resume.state_leaves])
        hists, t_run, done = list(resume.hists), resume.t_run, resume.done
        vsteps, vl, vo = (list(x) for x in resume.val)
    else:
        validate_now(0, state.theta)
    with interruptible():  # a Ctrl-C is acted on after the jitted call in flight
        while done < tune.steps:
            t = time.perf_counter()
            state, h = jax.block_until_ready(run(state, gains0, train))
            t_run += time.perf_counter() - t
            hists.append(jax.tree_util.tree_map(np.asarray, h))
            if done == 0 and not hists[0]["accepted"][0]:
                raise ValueError(
                    "tune: the loss at the starting gains is not finite or a training sample "
                    "diverges there; start from gains that run (mmjax mc) first"
                )
            done += k
            v = validate_now(done - 1, state.theta)
            if checkpoint is not None:
                leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(state)]
                checkpoint(Checkpoint(done, leaves, hists, (vsteps, vl, vo), t_run))
            if progress is not None:
                progress(done, float(h["loss"][-1]), v)
            raise_if_interrupted()  # a Ctrl-C during the call: stop here, the checkpoint written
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
        gains={g: np.asarray(v) for g, v in gains_hist.items()},
        val_step=np.asarray(vsteps, np.int64),
        val_loss=np.asarray(vl),
        val_objective=np.asarray(vo),
        seconds_per_step=t_run / max(done, 1),
        compile_seconds=compile_s,
    )
    return TuneOutcome(problem.param.gains(state.theta, gains0), state.theta, history)
