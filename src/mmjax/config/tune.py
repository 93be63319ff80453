"""Validation of the ``[tune]`` section (gradient tuning of the gains; see `mmjax.jobs.tune`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from mmjax.config.schema import NONE, SEGMENT, ConfigError, Key, check_value, step_count
from mmjax.domain.choices import Switching
from mmjax.domain.params import NONNEGATIVE, POSITIVE

MODES = ("forward", "reverse")
MODE_CHOICES = ("auto", *MODES)
REDUCTIONS = ("mean", "cvar")
WINDOWS = ("late", "all")
SCHEDULES = ("constant", "cosine", "exponential")
TRAIN_SWITCHING = ("auto", Switching.SAT.value, Switching.TANH.value)  # auto: sign -> tanh, else kept
# Gradient mode. Measured on cart2link (benchmarks/bench_tune.py, 12 samples × 4,000 steps, 2 CPU
# cores, session 6): a reverse-mode gradient (the checkpointed adjoint, mmjax.core.adjoint) costs 5.5
# forward rollouts whatever the number P of tuned scalars (4.6 with every carry kept), a forward-mode
# one about 1.4 + P: 4.4 (P = 3), 10.2 (P = 9), 14.6 (P = 12): they cross near P = 4. "auto" (the
# default) takes forward mode up to AUTO_FORWARD_MAX tuned scalars (its memory is also independent
# of the horizon), reverse above.
DEFAULT_MODE = "reverse"  # of a `Problem` built by hand
AUTO_FORWARD_MAX = 4

# key -> Key(kind, default, choices, unit, meaning); vectors are per channel
TUNE_SCHEMA: dict[str, Key] = {
    "gains": Key("list", None, None, NONE, "the tuned parameters (default: the laws' own choice; SMC + NDO c1, k, L0)"),
    "per_channel": Key("bool", True, None, NONE, "one factor per channel of a per-channel gain (false: one for all)"),
    "switching": Key("str", "auto", TRAIN_SWITCHING, NONE, "the switching function in training (auto: sign -> tanh)"),
    "mode": Key("str", "auto", MODE_CHOICES, NONE, "gradient mode (auto: forward up to 4 tuned scalars, else reverse)"),
    "checkpoint_every": Key(SEGMENT, "auto", None, "steps", "adjoint segment length (auto: fit 4 MiB per sample)"),
    "steps": Key("int", 200, None, "steps", "optimizer steps"),
    "steps_per_call": Key("int", 10, None, "steps", "optimizer steps per jitted call"),
    "learning_rate": Key("pos", 0.05, None, NONE, "Adam's learning rate on the log-gains"),
    "schedule": Key("str", "cosine", SCHEDULES, NONE, "learning-rate schedule over the steps"),
    "final_lr_factor": Key("pos", 0.1, None, NONE, "the schedule's final learning rate / its first"),
    "warmup_steps": Key("int0", 0, None, "steps", "linear warm-up of the learning rate"),
    "clip_norm": Key("pos", 1.0, None, NONE, "clip of the gradient's global norm"),
    "max_factor": Key("pos", 20.0, None, NONE, "each gain's free part stays within ×/÷ this of its start"),
    "reduce": Key("str", "cvar", REDUCTIONS, NONE, "the loss over the batch: mean, or CVaR of the bad tail"),
    "cvar_level": Key("pos", 0.8, None, NONE, "α of the CVaR: the mean of the worst 1 − α of the samples"),
    "window": Key("str", "late", WINDOWS, NONE, "tracking integral after the transient (late) or over the run"),
    # the objective per sample is in the unit of its tracking term ∫ z1ᵀ W z1 dt: (unit of q)² s
    "W": Key("vec_nonneg", 1.0, None, NONE, "per-channel weights of the tracking term ∫ z1ᵀ W z1 dt"),
    "rho": Key("nonneg", 0.0, None, "(q/τ)²", "weight of ∫ τᵀτ dt (q, τ: their units)"),
    "chattering_weight": Key("nonneg", 0.0, None, "q² s/τ", "weight of the chattering summed over channels"),
    "obs_error_weight": Key("nonneg", 0.0, None, "(q/τ)²", "weight of ∫ |d_lumped − d̂|² dt"),
    "robustness_weight": Key(
        "nonneg", 0.0, None, "q² s/ρ", "weight of −robustness of mc.requirement (maximize its lower tail under cvar)"
    ),
    "peak_tau_limit": Key("nonneg", 0.0, None, NONE, "peak |τ| hinge at this multiple of its start (0: none)"),
    "peak_tau_weight": Key("nonneg", 1000.0, None, NONE, "weight of the peak-torque hinge"),
    "train_samples": Key("int", 16, None, "samples", "training samples [0, train_samples)"),
    "val_samples": Key("int", 256, None, "samples", "held-out validation samples of the default and tuned gains"),
    "val_curve_samples": Key("int", 16, None, "samples", "validation samples of the loss curve"),
    "val_offset": Key("int", 1_000_000, None, NONE, "index of the first validation sample"),
    "horizon": Key("pos", None, None, "s", "training horizon (default: simulation.horizon)"),
    "transient": Key("nonneg", None, None, "s", "training transient (default: simulation.transient, ≤ horizon / 2)"),
}
_KINDS = {
    "pos": "positive float",
    "nonneg": "non-negative float",
    "vec_nonneg": "non-negative float or list of n non-negative floats",
}


def tunable(laws) -> list[str]:
    """The names ``tune.gains`` may list: the tunable parameters of the controller and observer, in order."""
    return [p.name for p in laws.params if p.tunable]


def default_tuned(laws) -> list[str]:
    """What ``tune.gains`` means when not given: each law's `tune_default` (else all its tunable ones)."""
    out = []
    for law in (laws.controller, laws.observer):
        own = [p.name for p in law.params if p.tunable]
        out += [g for g in own if g in law.tune_default] if law.tune_default else own
    return out


def check_tune(raw, cfg, model, laws) -> dict:
    """Validate ``[tune]`` (before anything compiles); returns the resolved section, {} when there is
    none (a config without ``[tune]`` is not a tuning config; the resolved section validates to itself).

    Raises:
        ConfigError: naming the key and what is allowed.
    """
    if raw is None or raw == {}:
        return {}
    if not isinstance(raw, dict):
        raise ConfigError(f"tune: expected a table, got {raw!r}")
    raw = dict(raw)
    for k in raw:
        if k not in TUNE_SCHEMA:
            raise ConfigError(f"tune.{k}: unknown key; allowed: {sorted(TUNE_SCHEMA)}")
    out: dict[str, Any] = {}
    for k, spec in TUNE_SCHEMA.items():
        key, kind, choices = f"tune.{k}", spec.kind, spec.choices
        v = raw.get(k, spec.default)
        if kind == "list":
            choices = tunable(laws)
            v = default_tuned(laws) if v is None else v
            if not (isinstance(v, list) and v and all(isinstance(x, str) for x in v)):
                raise ConfigError(
                    f"{key}: expected a non-empty list of gain names, got {v!r}; allowed names: {list(choices)}"
                )
            for x in v:
                if x not in choices:
                    raise ConfigError(
                        f"{key}: {x!r} is not a tunable parameter of controller.law "
                        f"{laws.controller.name!r} with observer {laws.observer.name!r}; "
                        f"allowed: {list(choices)}"
                    )
            if len(set(v)) != len(v):
                raise ConfigError(f"{key}: duplicates in {v!r}")
            out[k] = [g for g in choices if g in v]  # canonical order
            continue
        if v is None:
            out[k] = None
            continue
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
        elif kind == SEGMENT:
            out[k] = check_value(key, v, SEGMENT, None, None)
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
        raise ConfigError(f"tune.steps_per_call: must divide tune.steps = {out['steps']}, got {out['steps_per_call']}")
    if out["val_curve_samples"] > out["val_samples"]:
        raise ConfigError(f"tune.val_curve_samples: must be <= tune.val_samples = {out['val_samples']}")
    if out["val_offset"] < out["train_samples"]:
        raise ConfigError(
            f"tune.val_offset: must be >= tune.train_samples = {out['train_samples']} so that "
            "training and validation samples are disjoint"
        )
    weights = ("rho", "chattering_weight", "obs_error_weight", "robustness_weight")
    if not any(out["W"]) and not any(out[w] for w in weights):
        raise ConfigError(
            "tune.W: the objective is empty; give a positive W, rho, chattering_weight, obs_error_weight or "
            "robustness_weight"
        )
    if out["robustness_weight"] and not cfg["mc"]["requirement"].strip():
        raise ConfigError("tune.robustness_weight: weighs the robustness of mc.requirement, which is not set")
    sim = cfg["simulation"]
    horizon = out["horizon"] if out["horizon"] is not None else sim["horizon"]
    transient = out["transient"] if out["transient"] is not None else min(sim["transient"], horizon / 2)
    steps = step_count(horizon, sim["dt"], "tune.horizon")
    if transient >= horizon:
        raise ConfigError(f"tune.transient: must be shorter than the training horizon {horizon} s")
    if sim["mode"] == "sampled" and steps % sim["control_period"]:
        raise ConfigError(
            f"tune.horizon: its {steps} steps must be a multiple of simulation.control_period = {sim['control_period']}"
        )
    law = laws.controller
    if "switching" not in {o.name for o in law.options} and out["switching"] != "auto":
        raise ConfigError(f"tune.switching: controller.law {law.name!r} has no switching option; leave it 'auto'")
    out["horizon"], out["transient"] = horizon, transient
    check_tune_start(out, cfg, laws)
    return out


def check_tune_start(spec: dict, cfg: dict, laws) -> None:
    """The checks of ``[tune]`` against the starting values (the laws' sections); run by `check_tune`
    (a config without ``[tune]``, e.g. a sweep across the stability boundary, validates for the other
    jobs). Log-parameterized parameters must start positive, and the law's stability condition hold."""
    sections = {"controller": cfg["controller"], "observer": cfg["observer"]}
    declared = {p.name: p for p in laws.params}
    for g in spec["gains"]:
        home = "controller" if g in sections["controller"] else "observer"
        v = sections[home].get(g)
        if declared[g].sign in (POSITIVE, NONNEGATIVE) and v is not None and not np.all(np.asarray(v) > 0):
            raise ConfigError(f"tune.gains: {g} is log-parameterized and must start positive; {home}.{g} = {v}")
    law = laws.controller
    if law.margin is not None:
        values = {
            p.name: np.asarray(cfg["controller"][p.name], float)
            for p in law.params
            if cfg["controller"].get(p.name) is not None
        }
        bad = np.flatnonzero(~(np.asarray(law.margin(values)) > 0))
        if bad.size:
            raise ConfigError(
                f"controller: tuning must start inside the stability condition of law "
                f"{law.name!r} ({law.condition}), which fails on channel {int(bad[0])}; the "
                "tuner keeps it by reparameterization"
            )
