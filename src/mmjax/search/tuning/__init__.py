"""Gradient-based gain tuning through the closed-loop rollout (optax), over a batch of perturbed plants.

- `objective`: per-sample cost from the rollout metrics, mean or CVaR over the batch.
- `parameterization`: gains ↔ θ, log-parameterized, the law's stability condition kept by
  reparameterization.
- `loss`: the `Problem` (read off a run spec by `make_problem`), the normalized loss with the
  peak-torque hinge, gradients in reverse (checkpointed) or forward mode.
- `training`: the optax chain and the accept/reject training loop (`tune_gains`).

The ``tune`` job around it (samples, checkpoints, validation, results files) is `mmjax.jobs.tune`.
"""

from mmjax.search.tuning.loss import (
    Problem,
    Reference,
    evaluate,
    loss_fn,
    make_problem,
    make_reference,
    resolve_mode,
    value_and_grad,
)
from mmjax.search.tuning.objective import Objective, cvar, reduce_costs, sample_costs
from mmjax.search.tuning.parameterization import GainParam
from mmjax.search.tuning.training import TuneHistory, TuneOutcome, make_optimizer, train_function, tune_gains

__all__ = [
    "GainParam",
    "Objective",
    "Problem",
    "Reference",
    "TuneHistory",
    "TuneOutcome",
    "cvar",
    "evaluate",
    "loss_fn",
    "make_optimizer",
    "make_problem",
    "make_reference",
    "reduce_costs",
    "resolve_mode",
    "sample_costs",
    "train_function",
    "tune_gains",
    "value_and_grad",
]
