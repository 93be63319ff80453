"""mmjax: JAX-vectorized Monte Carlo robustness analysis of SMC + NDO on mobile manipulators.

The Python API (the CLI calls only these)::

    import mmjax
    sim = mmjax.simulate()                                   # the paper's scenario
    mc = mmjax.monte_carlo("sweeps/mc_paper_mass20_payload_multisine.toml", samples=256)
    mc.failure["ndo"]                                        # P(failure) with its Clopper–Pearson interval
    sw = mmjax.sweep("sweeps/sweep_c1_k.toml", samples=64)
    tn = mmjax.tune("sweeps/tune_paper_mass20_payload_multisine.toml")
    wc = mmjax.worst_case("sweeps/worst_paper_mass20_payload.toml")   # the worst plant in the box
    sa = mmjax.sensitivity(mc.path)                          # correlations (or a config: Sobol, gradients)
    cm = mmjax.compare("compare_paper_laws", samples=256)     # five laws on the same samples, McNemar
    mmjax.report(mc.path); mmjax.load(mc.path)

Layers (imports run one way, checked by tests/test_architecture.py):
``domain`` (vocabulary, stdlib only) and ``runtime`` → ``core`` (numerics, JAX)
and ``config`` (validation, no JAX) → ``analysis`` (statistics, NumPy/SciPy) →
``store`` (HDF5) → ``engine`` (run spec, samplers, batch runner) → ``search`` (gradient
searches: tuning, worst case) → ``jobs`` (simulate, Monte Carlo, sweep, tune, worst, sensitivity)
and ``reports`` (figures, tables) → ``results`` / ``api`` → ``cli``.
"""

from mmjax import notebook  # the tutorials' set-up: mmjax.notebook.setup, show
from mmjax.api import (
    assemble,
    compare,
    configure,
    float64_scope,
    load,
    merge,
    monte_carlo,
    rare_event,
    repair,
    replay,
    report,
    sensitivity,
    simulate,
    sweep,
    tune,
    verify,
    worst_case,
)
from mmjax.config import ConfigError
from mmjax.core.law import Controller, Observer, register_controller, register_observer
from mmjax.core.models import Model, get_model, lagrangian_model, register_model, robot
from mmjax.domain.params import Option, Param
from mmjax.engine.spec import RunSpec, validate
from mmjax.runtime import VERSION as __version__  # noqa: F401  (mmjax.__version__)

__all__ = [
    "ConfigError",
    "Controller",
    "Model",
    "Observer",
    "Option",
    "Param",
    "assemble",
    "compare",
    "configure",
    "float64_scope",
    "notebook",
    "RunSpec",
    "get_model",
    "lagrangian_model",
    "load",
    "merge",
    "monte_carlo",
    "rare_event",
    "register_controller",
    "register_model",
    "register_observer",
    "repair",
    "robot",
    "replay",
    "report",
    "sensitivity",
    "simulate",
    "sweep",
    "tune",
    "validate",
    "verify",
    "worst_case",
]
