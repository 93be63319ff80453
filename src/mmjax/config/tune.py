"""Validation of the ``[tune]`` section (gradient tuning of the gains; see `mmjax.jobs.tune`)."""

from __future__ import annotations

from typing import Any

from mmjax.config.schema import SEGMENT, ConfigError, check_value, step_count
from mmjax.domain.catalog import GAIN_NAMES
from mmjax.domain.choices import ObserverKind, Switching
from mmjax.domain.stability import first_violation

TUNABLE = GAIN_NAMES  # c1, k, h, eta, phi, L0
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

# key -> (kind, default, choices); vectors are per channel
_SCHEMA: dict[str, tuple] = {
    "gains": ("list", ["c1", "k", "L0"], TUNABLE),
    "per_channel": ("bool", True, None),
    "switching": ("str", "auto", TRAIN_SWITCHING),
    "mode": ("str", "auto", MODE_CHOICES),
    "checkpoint_every": (SEGMENT, "auto", None),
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
    steps = step_count(horizon, sim["dt"], "tune.horizon")
    if transient >= horizon:
        raise ConfigError(f"tune.transient: must be shorter than the training horizon {horizon} s")
    if sim["mode"] == "sampled" and steps % sim["control_period"]:
        raise ConfigError(f"tune.horizon: its {steps} steps must be a multiple of "
                          f"simulation.control_period = {sim['control_period']}")  # fmt: skip
    out["horizon"], out["transient"] = horizon, transient
    check_tune_start(out, cfg, model)
    return out


def check_tune_start(spec: dict, cfg: dict, model) -> None:
    """The checks of ``[tune]`` against the rest of the config (observer, starting gains); run by
    `check_tune` and again by the tune job (a config without ``[tune]``, e.g. SMC alone or a sweep
    across the stability boundary, validates for the other jobs)."""
    out = spec
    if "L0" in out["gains"] and cfg["observer"]["kind"] != ObserverKind.NDO:
        raise ConfigError("tune.gains: L0 is tuned but observer.kind = 'none'; set observer.kind = 'ndo' "
                          "or drop L0")  # fmt: skip
    ctrl = cfg["controller"]
    for g in ("k", "eta"):
        if g in out["gains"] and not all(x > 0 for x in ctrl[g]):
            raise ConfigError(f"tune.gains: {g} is log-parameterized and must start positive; "
                              f"controller.{g} = {ctrl[g]}")  # fmt: skip
    bad = first_violation(ctrl["c1"], ctrl["k"], ctrl["h"])
    if bad is not None:
        raise ConfigError(f"controller: tuning must start inside the stability condition h (c1 + k) > 1/4, "
                          f"which fails on channel {bad}; the tuner keeps it by reparameterization")  # fmt: skip
