"""Gradient-based gain tuning through the closed-loop rollout (optax), over a batch of perturbed plants.

- `objective`: per-sample cost from the rollout metrics, mean or CVaR over the batch.
- `parameterization`: gains ↔ θ, log-parameterized, h (c1 + k) > ¼ kept by reparameterization.
- `loss`: the `Problem`, the normalized loss with the peak-torque hinge, gradients in reverse
  (checkpointed) or forward mode.
- `training`: the optax chain and the accept/reject training loop.
- `job`: the ``tune`` job (training, validation, results files).
"""

from mmjax.jobs.tune.job import TuneRun, make_problem, resolve_mode, run_tune
from mmjax.jobs.tune.loss import Problem, Reference, evaluate, loss_fn, make_reference, value_and_grad
from mmjax.jobs.tune.objective import Objective, cvar, reduce_costs, sample_costs
from mmjax.jobs.tune.parameterization import GainParam
from mmjax.jobs.tune.training import TuneHistory, TuneOutcome, make_optimizer, train_function, tune_gains

__all__ = [
    "GainParam",
    "Objective",
    "Problem",
    "Reference",
    "TuneHistory",
    "TuneOutcome",
    "TuneRun",
    "cvar",
    "evaluate",
    "loss_fn",
    "make_optimizer",
    "make_problem",
    "make_reference",
    "reduce_costs",
    "resolve_mode",
    "run_tune",
    "sample_costs",
    "train_function",
    "tune_gains",
    "value_and_grad",
]
