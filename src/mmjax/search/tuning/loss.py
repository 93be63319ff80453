"""The tuning problem and its loss: normalized objective plus the peak-torque hinge, its gradient
by reverse mode (``jax.value_and_grad``, checkpointed segments) or forward mode (``jax.jacfwd``).

`make_problem` reads the problem off a run spec's ``[tune]``: the training closed loop (training
horizon and smoothed switching law), the objective, the parameterization and the gradient mode.

The loss normalizers (objective and peak torques at the start) come from the first evaluation
inside the training scan (gradient stopped), so training compiles one program.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.config import ConfigError
from mmjax.config.section_types import TuneSection
from mmjax.config.tune import AUTO_FORWARD_MAX, DEFAULT_MODE, MODES
from mmjax.core.adjoint import AUTO
from mmjax.core.law import gradient_law
from mmjax.core.loop import System
from mmjax.core.rollout import rollout
from mmjax.domain.choices import Status
from mmjax.engine.programs import compile_cached
from mmjax.engine.sampling import SharedBatch
from mmjax.engine.spec import RunSpec
from mmjax.search import gradients
from mmjax.search.tuning.objective import Objective, normalizer, reduce_costs, sample_costs
from mmjax.search.tuning.parameterization import GainParam


class Reference(NamedTuple):
    """Normalizers of the loss from the starting gains: R0 (), peak0 (B, n)."""

    R0: jnp.ndarray
    peak0: jnp.ndarray


@dataclasses.dataclass(frozen=True)
class Problem:
    """Static description of a tuning problem: closed loop, objective, parameterization, gradient mode."""

    system: System
    objective: Objective
    param: GainParam
    mode: str = DEFAULT_MODE
    checkpoint_every: int | str = AUTO  # of the adjoint (mmjax.core.adjoint.auto_segment)

    @property
    def late(self) -> float:
        return (self.system.n_steps - self.system.transient_steps) * self.system.dt


def n_tuned(tune: TuneSection, n: int) -> int:
    """Number of tuned scalars: one per gain, or one per gain and channel."""
    return len(tune.gains) * (n if tune.per_channel else 1)


def resolve_mode(tune: TuneSection, n: int) -> str:
    """``tune.mode``, with ``auto`` resolved: forward mode up to AUTO_FORWARD_MAX tuned scalars."""
    if tune.mode != "auto":
        return tune.mode
    return "forward" if n_tuned(tune, n) <= AUTO_FORWARD_MAX else "reverse"


def make_problem(spec: RunSpec, mode: str | None = None) -> Problem:
    """The tuning problem of a run spec: the training closed loop (training horizon and switching
    law), objective, parameterization and gradient mode from ``[tune]``."""
    tune = spec.config.tune
    if tune is None:
        raise ConfigError(
            'tune: this config has no [tune] section; add one (e.g. gains = ["c1", "k", "L0"], '
            "steps = 200; see sweeps/tune_*.toml) to say what to tune and how"
        )
    system = spec.system(
        controller=gradient_law(spec.controller, tune.switching),
        horizon=tune.horizon,
        transient=tune.transient,
        gradient=True,
    )
    return Problem(
        system=system,
        objective=Objective.from_section(tune),
        param=GainParam.of(tune.gains, tune.per_channel, tune.max_factor, spec.controller, spec.law_params),
        mode=mode or resolve_mode(tune, spec.model.n),
        checkpoint_every=tune.checkpoint_every,
    )


def batch_metrics(system: System, scenarios, gains: dict, checkpoint_every: int | str | None = None) -> dict:
    """Rollout metrics of a batch of scenarios (a `SharedBatch`, or every leaf with leading axis B) under
    shared gains."""
    run = lambda s: rollout(system, s, gains, checkpoint_every=checkpoint_every).metrics  # noqa: E731
    if isinstance(scenarios, SharedBatch):
        return jax.vmap(run, in_axes=(scenarios.in_axes,), axis_size=scenarios.size)(scenarios.scenarios)
    return jax.vmap(run)(scenarios)


def _failed(metrics):
    return (metrics["status"] == Status.DIVERGED) | (metrics["status"] == Status.NON_FINITE)


def evaluate(problem: Problem, gains: dict, scenarios, checkpoint_every: int | str | None = None):
    """(R, J (B,), terms, metrics) at `gains`: the reduced objective before normalization."""
    m = batch_metrics(problem.system, scenarios, gains, checkpoint_every)
    terms = sample_costs(m, problem.objective, problem.system.horizon, problem.late)
    J = sum(terms.values())
    return reduce_costs(J, problem.objective), J, terms, m


def _reference(problem: Problem, gains0: dict, scenarios) -> Reference:
    R, _, _, m = evaluate(problem, gains0, scenarios)
    return Reference(R, m["peak_tau"])


def make_reference(problem: Problem, gains0: dict, scenarios) -> Reference:
    """Loss normalizers at the starting gains (a forward pass, compiled once per problem and batch)."""
    problem = dataclasses.replace(problem, mode="forward")
    run = compile_cached(functools.partial(_reference, problem), (gains0, scenarios), problem, "tune-reference")
    return run(gains0, scenarios)


def unset_reference(scenarios) -> Reference:
    """A `Reference` of NaNs: `loss_fn` then normalizes by the values at the point it evaluates."""
    if isinstance(scenarios, SharedBatch):
        q0 = scenarios.scenarios.q0
        shape = (scenarios.size, q0.shape[-1])
    else:
        q0 = scenarios.q0
        shape = q0.shape
    return Reference(jnp.asarray(jnp.nan, q0.dtype), jnp.full(shape, jnp.nan, q0.dtype))


def loss_fn(problem: Problem, theta: dict, gains0: dict, scenarios, ref: Reference):
    """Normalized loss and aux (objective, peak_penalty, n_failed, peak_ratio_max, ref).

    With an unset `ref` (NaN, see `unset_reference`) the normalizers are this evaluation's own values
    with their gradient stopped, so the loss is 1 (+ the hinge) there and the gradient is the one a
    constant reference would give; aux["ref"] returns them, so the training loop needs no separate
    (separately compiled) reference pass.
    """
    gains = problem.param.gains(theta, gains0)
    ck = problem.checkpoint_every if problem.mode == "reverse" else None
    R, J, terms, m = evaluate(problem, gains, scenarios, ck)
    fresh = jnp.isnan(ref.R0)
    ref = Reference(
        jnp.where(fresh, jax.lax.stop_gradient(R), ref.R0),
        jnp.where(fresh, jax.lax.stop_gradient(m["peak_tau"]), ref.peak0),
    )
    obj = problem.objective
    loss = R / normalizer(ref.R0, obj)
    aux = {"objective": loss}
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
    return gradients.value_and_grad(lambda th, g0, s, r: loss_fn(prob, th, g0, s, r), mode, has_aux=True)


def validation_loss(problem: Problem, gains: dict, scenarios, ref: Reference) -> tuple[float, float]:
    """(loss, objective) at `gains`, the same as `loss_fn` but through the compiled reference pass
    (shared with the training set's when the batch sizes match), the peak hinge on the host."""
    R, peak = jax.device_get(make_reference(problem, gains, scenarios))
    R0, peak0 = jax.device_get(ref)
    obj = problem.objective
    objective = float(R / normalizer(R0, obj))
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
