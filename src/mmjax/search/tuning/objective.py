"""The tuning objective: per-sample cost from the rollout metrics, reduced over the batch (mean or CVaR).

Per sample ``J = ∫ z1ᵀ W z1 dt + ρ ∫ τᵀ τ dt + w_c Σ chattering + w_o ∫ |d_lumped − d̂|² dt − w_r r``,
read off the finalized rollout metrics (``∫ z1_i² dt = T·rms_z1_i²`` etc.; r: the STL robustness of
``mc.requirement``); over the batch the mean or the CVaR at a level α (the mean of the worst (1 − α)
fraction: tune for the bad tail). With W = 0 and the others 0, the CVaR of −w_r r is −w_r times the mean of
the lowest (1 − α) robustness values: minimizing it maximizes the robustness's lower tail.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class Objective:
    """Static weights of the per-sample cost and of its batch reduction (hashable).

    W: per-channel weights of ∫ z1_i² dt; rho: weight of ∫ τᵀτ dt (whole run);
    chattering_weight: of Σ_i chattering_i (mean |Δτ_i| per step); obs_error_weight: of
    ∫ |d_lumped − d̂|² dt; robustness_weight: of −robustness (``mc.requirement``); window: ``"late"`` (after
    the transient) or ``"all"`` for the tracking and observer-error integrals; reduce: ``"mean"`` or
    ``"cvar"`` (at cvar_level);
    peak_tau_limit > 0 turns on the peak-torque hinge (relative to the start), weight peak_tau_weight.
    """

    W: tuple = (1.0,)
    rho: float = 0.0
    chattering_weight: float = 0.0
    obs_error_weight: float = 0.0
    robustness_weight: float = 0.0
    window: str = "late"
    reduce: str = "cvar"
    cvar_level: float = 0.8
    peak_tau_limit: float = 0.0
    peak_tau_weight: float = 1000.0

    @classmethod
    def from_section(cls, tune) -> Objective:
        """From the resolved ``[tune]`` section (`mmjax.config.sections.TuneSection`)."""
        return cls(**{f.name: getattr(tune, f.name) for f in dataclasses.fields(cls)})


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
    if obj.robustness_weight:
        terms["robustness"] = -obj.robustness_weight * metrics["robustness"]
    return terms


def normalizer(R0, obj: Objective):
    """What the loss divides the reduced objective by: its value R0 at the start gains, which is positive
    unless the objective has a robustness term; then |R0| (1 where R0 = 0), so that the loss still falls
    as the objective does."""
    if not obj.robustness_weight:
        return R0
    a = jnp.abs(R0)
    return jnp.where(a > 0, a, jnp.ones_like(a))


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
