"""Validation of the ``[worst]`` and ``[sensitivity]`` sections (`mmjax.jobs.worst`, `mmjax.jobs.sensitivity`).

A target is ``"<metric>"`` or ``"<metric>[<channel>]"`` (a per-channel metric without a channel
means its largest channel), or ``"failure"``: the failure surrogate of ``mc.failure``, a signed margin
scaled by the threshold (1 + (x − t)/|t| for ``>``, 1 + (t − x)/|t| for ``<``; a unit scale at t = 0),
> 1 exactly where the spec says the sample fails, for any threshold sign.
For a compound ``mc.failure`` (``and`` / ``or`` / parentheses over comparisons) the surrogate is
the max of the terms' surrogates over an ``or`` and their min over an ``and``, again > 1 exactly
where the spec fails; the max / min are exact, not a log-sum-exp, so the
gradient ascent follows the branch that decides the spec
(`mmjax.analysis.failure.failure_surrogate`).
"""

from __future__ import annotations

import re

from mmjax.config.schema import (
    AUTO_INT_NONNEG,
    BOOL,
    INT_NONNEG,
    INT_POS,
    NONE,
    NONNEG,
    POS,
    SEGMENT,
    STR,
    STRLIST,
    ConfigError,
    Key,
    check_table,
    step_count,
)
from mmjax.domain.catalog import PER_CHANNEL_METRICS, POSE_METRICS, SPEC_METRICS
from mmjax.domain.choices import Switching

SEARCH_SWITCHING = ("auto", Switching.SAT.value, Switching.TANH.value)  # auto: sign -> tanh, else kept
FAILURE_TARGET = "failure"
SCREEN_PER_COORDINATE, SCREEN_MAX = 16, 1024  # worst.screen = "auto": 16·d rounded up to a power of 2, at most 1024
_TARGET_RE = re.compile(r"^\s*([A-Za-z_]\w*)\s*(?:\[\s*([A-Za-z_][\w.]*|\d+)\s*\])?\s*$")

# key -> Key(kind, default, choices, unit, meaning)
WORST_SCHEMA: dict[str, Key] = {
    "metric": Key(STR, "rms_total_late", None, NONE, "what is maximized: a metric, metric[channel] or failure"),
    "starts": Key(INT_POS, 32, None, "starts", "gradient ascents run at once"),
    "corner_starts": Key(INT_NONNEG, 8, None, "starts", "of them from corners of the box"),
    "sobol_starts": Key(INT_NONNEG, 8, None, "starts", "of them from Sobol points (the rest: the best screened)"),
    "screen": Key(AUTO_INT_NONNEG, "auto", None, "points", "Sobol screening points (auto: 16 per coordinate, ≤ 1024)"),
    "steps": Key(INT_POS, 40, None, "steps", "ascent steps of every start"),
    "learning_rate": Key(POS, 0.05, None, NONE, "Adam's first step in box coordinates u ∈ [0, 1]^d (cosine decay)"),
    "polish_steps": Key(INT_NONNEG, 20, None, "steps", "ascent steps polishing the best start"),
    "steps_per_call": Key(INT_POS, 10, None, "steps", "ascent steps per jitted call"),
    "polish_learning_rate": Key(POS, 0.01, None, NONE, "Adam's step of the polish"),
    "switching": Key(STR, "auto", SEARCH_SWITCHING, NONE, "the switching function of the ascent (auto: sign -> tanh)"),
    "mode": Key(STR, "auto", ("auto", "forward", "reverse"), NONE, "gradient mode (auto: forward up to 4 coordinates)"),
    "horizon": Key(POS, None, None, "s", "the search's horizon (default: simulation.horizon)"),
    "transient": Key(NONNEG, None, None, "s", "the search's transient (default: simulation.transient, ≤ horizon / 2)"),
    "checkpoint_every": Key(SEGMENT, "auto", None, "steps", "adjoint segment length of reverse mode"),
    "converge_tol": Key(POS, 0.02, None, NONE, "a start converged when it ends within this relative gap of the worst"),
    "baseline": Key(BOOL, True, None, NONE, "also run random samples for the search's wall time"),
}
SENSITIVITY_SCHEMA: dict[str, Key] = {
    "base_samples": Key(INT_POS, 64, None, "samples", "N of the Saltelli design (a power of 2): N·(d + 2) runs"),
    "metrics": Key(STRLIST, ["rms_total_late"], None, NONE, "the metrics of the Sobol indices and correlations"),
    "resamples": Key(INT_POS, 100, None, "resamples", "bootstrap resamples of the intervals"),
    "confidence": Key(POS, 0.95, None, NONE, "confidence level of the intervals"),
    "gradient_samples": Key(INT_NONNEG, 16, None, "samples", "samples of the exact local gradients (0: none)"),
    "gradient_metrics": Key(STRLIST, ["rms_total_late", "rms_tau"], None, NONE, "the targets of the gradients"),
    "switching": Key(STR, "auto", SEARCH_SWITCHING, NONE, "switching function of the gradients (auto: sign -> tanh)"),
}


def parse_target(key: str, text: str, channels, failure: str | None = None) -> tuple[str, int | None]:
    """(metric, channel index or None) of a target string; ``"failure"`` gives ("failure", None)."""
    if text == FAILURE_TARGET:
        if failure is None:
            raise ConfigError(f"{key}: 'failure' needs mc.failure")
        return FAILURE_TARGET, None
    m = _TARGET_RE.match(str(text))
    if not m:
        raise ConfigError(f"{key}: cannot parse {text!r}; expected '<metric>', '<metric>[<channel>]' or 'failure'")
    metric, ch = m[1], m[2]
    if metric not in SPEC_METRICS:
        raise ConfigError(f"{key}: unknown metric {metric!r}; allowed: {', '.join(SPEC_METRICS)} or 'failure'")
    if ch is None:
        return metric, None
    if metric not in PER_CHANNEL_METRICS:
        raise ConfigError(f"{key}: {metric!r} is one value per sample and takes no [channel]")
    names = list(channels)
    if ch.isdigit():
        if int(ch) >= len(names):
            raise ConfigError(f"{key}: channel index {ch} out of range 0..{len(names) - 1}")
        return metric, int(ch)
    if ch not in names:
        raise ConfigError(f"{key}: unknown channel {ch!r}; allowed: {', '.join(names)}")
    return metric, names.index(ch)


def _window(name: str, out: dict, cfg: dict) -> None:
    sim = cfg["simulation"]
    horizon = out["horizon"] if out["horizon"] is not None else sim["horizon"]
    transient = out["transient"] if out["transient"] is not None else min(sim["transient"], horizon / 2)
    steps = step_count(horizon, sim["dt"], f"{name}.horizon")
    if transient >= horizon:
        raise ConfigError(f"{name}.transient: must be shorter than the search horizon {horizon} s")
    if sim["mode"] == "sampled" and steps % sim["control_period"]:
        raise ConfigError(f"{name}.horizon: its {steps} steps must be a multiple of simulation.control_period")
    out["horizon"], out["transient"] = horizon, transient


def screen_size(screen: int | str, d: int) -> int:
    """The size of the screening design over d box coordinates: ``worst.screen``, or for ``"auto"``
    SCREEN_PER_COORDINATE·d rounded up to a power of 2 (a balanced Sobol design), at most SCREEN_MAX."""
    if screen != "auto":
        return int(screen)
    return min(1 << max(SCREEN_PER_COORDINATE * d - 1, 0).bit_length(), SCREEN_MAX)


def _check_target(key, text, cfg, model):
    metric, _ = parse_target(key, text, model.channels, cfg["mc"]["failure"])
    if metric in POSE_METRICS and not model.n_pose:
        raise ConfigError(f"{key}: {metric!r} needs a model with a pose; {model.name} has none")


def check_worst(raw, cfg, model, laws=None) -> dict:
    """Validate ``[worst]``; returns the resolved section, the defaults when absent."""
    out = check_table("worst", raw, WORST_SCHEMA)
    _check_target("worst.metric", out["metric"], cfg, model)
    if out["corner_starts"] + out["sobol_starts"] > out["starts"]:
        raise ConfigError(f"worst.corner_starts + worst.sobol_starts must be <= worst.starts = {out['starts']}")
    for k in ("steps", "polish_steps"):
        if out[k] % out["steps_per_call"]:
            raise ConfigError(f"worst.{k}: must be a multiple of worst.steps_per_call = {out['steps_per_call']}")
    if out["converge_tol"] >= 1:
        raise ConfigError(f"worst.converge_tol: a relative tolerance in (0, 1), got {out['converge_tol']}")
    _window("worst", out, cfg)
    return out


def check_sensitivity(raw, cfg, model, laws=None) -> dict:
    """Validate ``[sensitivity]``; returns the resolved section, the defaults when absent."""
    out = check_table("sensitivity", raw, SENSITIVITY_SCHEMA)
    n = out["base_samples"]
    if n & (n - 1):
        raise ConfigError(f"sensitivity.base_samples: must be a power of 2 (Sobol sequence), got {n}")
    if not 0 < out["confidence"] < 1:
        raise ConfigError(f"sensitivity.confidence: must be in (0, 1), got {out['confidence']}")
    for i, t in enumerate(out["metrics"]):
        _check_target(f"sensitivity.metrics[{i}]", t, cfg, model)
    for i, t in enumerate(out["gradient_metrics"]):
        _check_target(f"sensitivity.gradient_metrics[{i}]", t, cfg, model)
    return out
