"""Validation of the ``[rare]`` section (`mmjax.jobs.rare`): rare failure probabilities of ``mc.failure``.

``method``: ``"subset"`` (subset simulation, Au & Beck 2001, with adaptive conditional sampling,
Papaioannou et al. 2015), ``"importance"`` (importance sampling with a Gaussian mixture fitted by
multi-level cross-entropy, reported only when its weights pass their diagnostics) or ``"both"`` (the
two, their intervals compared). ``max_rollouts``: each method's budget (0: none). The estimators work in
standard normal space z ∈ R^d, one coordinate per box coordinate (`mmjax.engine.box.UncertaintyBox`),
mapped to the inputs through each one's own marginal (`mmjax.search.rare_event.normal_map`), so they
estimate P(``mc.failure``) of the same distribution a Monte Carlo run draws from. Sensor noise drawn per
sample (``uncertainty.q_noise`` ...) is no box coordinate: `check_rare_inputs` refuses it.

The default ``method = "both"``, from the validation (``benchmarks/validate_rare.py``, its table in
docs/guide/rare-events.md): subset simulation's intervals cover the truth about as often as they claim on every case
(two failure regions, 1e-6, a shell no few Gaussians cover), with a CoV of 0.2–0.35; importance sampling
is about ten times more precise where it holds and says "not converged" where it cannot. Neither checks
itself: together, the mixture starts from subset simulation's failure samples (about one cross-entropy
iteration) and disjoint intervals are flagged (exit 5), for about 4 times subset simulation's rollouts.
"""

from __future__ import annotations

from mmjax.config.schema import AUTO_INT_POS, BOOL, INT_NONNEG, INT_POS, NONE, POS, STR, ConfigError, Key, check_table

RARE_METHODS = ("both", "subset", "importance")
RARE_STARTS = ("auto", "origin", "subset")  # where the cross-entropy iterations start (see RARE_SCHEMA)
SENSOR_NOISE_KEYS = ("q_noise", "qd_noise", "q_markov", "qd_markov")

# key -> Key(kind, default, choices, unit, meaning)
RARE_SCHEMA: dict[str, Key] = {
    "method": Key(
        STR, "both", RARE_METHODS, NONE, "subset simulation, importance sampling, or both (they check each other)"
    ),
    "samples_per_level": Key(INT_POS, 1000, None, "samples", "N of subset simulation, every level"),
    "p0": Key(POS, 0.1, None, NONE, "conditional probability of each intermediate level"),
    "max_levels": Key(INT_POS, 12, None, "levels", "at most this many levels of subset simulation"),
    "target_acceptance": Key(POS, 0.44, None, NONE, "acceptance rate the conditional sampling adapts toward"),
    "ce_samples": Key(INT_POS, 1000, None, "samples", "samples of each cross-entropy iteration"),
    "ce_rho": Key(POS, 0.1, None, NONE, "elite fraction of each cross-entropy iteration"),
    "ce_iterations": Key(INT_POS, 12, None, "iterations", "at most this many cross-entropy iterations"),
    "ce_std": Key(BOOL, False, None, NONE, "also fit each component's std per coordinate (false: the means, std 1)"),
    "ce_components": Key(INT_POS, 4, None, "components", "at most, in the cross-entropy's Gaussian mixture (BIC)"),
    "final_samples": Key(INT_POS, 10000, None, "samples", "of the final importance-sampling estimate (≤ max_rollouts)"),
    "start": Key(STR, "auto", RARE_STARTS, NONE, "cross-entropy start (auto: fit to subset's failures if both)"),
    "min_ess_fraction": Key(POS, 0.01, None, NONE, "an IS estimate needs ESS / final samples ≥ this"),
    "max_weight_share": Key(POS, 0.05, None, NONE, "an IS estimate needs its largest weight ≤ this share of the sum"),
    "max_cov_ratio": Key(POS, 1.5, None, NONE, "an IS estimate's first-half CoV at most this × the whole's prediction"),
    "max_rollouts": Key(INT_NONNEG, 0, None, "rollouts", "each method's budget of rollouts (0: none)"),
    "confidence": Key(POS, 0.95, None, NONE, "confidence level of the intervals"),
    "seed": Key(INT_NONNEG, 0, None, NONE, "added to run.seed"),
    "chunk_size": Key(AUTO_INT_POS, "auto", None, "samples", "rows per device and call (auto: one Markov step)"),
}


def check_rare(raw, cfg, model, laws=None) -> dict:
    """Validate ``[rare]``; returns the resolved section, the defaults when absent."""
    out = check_table("rare", raw, RARE_SCHEMA)
    n, p0 = out["samples_per_level"], out["p0"]
    if not 0 < p0 <= 0.5:
        raise ConfigError(f"rare.p0: must be in (0, 0.5], got {p0}")
    chains = round(n * p0)
    if abs(n * p0 - chains) > 1e-9 or chains < 2 or n % chains:
        raise ConfigError(
            f"rare.samples_per_level: {n} x rare.p0 = {n * p0:g} must be a whole number of chains "
            f"(at least 2) that divides {n}"
        )
    if not 0 < out["target_acceptance"] < 1:
        raise ConfigError(f"rare.target_acceptance: must be in (0, 1), got {out['target_acceptance']}")
    if not 0 < out["ce_rho"] <= 0.5 or out["ce_samples"] * out["ce_rho"] < 2:
        raise ConfigError(
            f"rare.ce_rho: must be in (0, 0.5] with at least 2 elites of rare.ce_samples, got {out['ce_rho']}"
        )
    if not 0 < out["confidence"] < 1:
        raise ConfigError(f"rare.confidence: must be in (0, 1), got {out['confidence']}")
    for k, hi in (("min_ess_fraction", 1.0), ("max_weight_share", 1.0)):
        if not out[k] <= hi:
            raise ConfigError(f"rare.{k}: must be in (0, 1], got {out[k]}")
    if not out["max_cov_ratio"] > 1:
        raise ConfigError(f"rare.max_cov_ratio: must be above 1, got {out['max_cov_ratio']}")
    budget, least = out["max_rollouts"], rollouts_needed(out)
    if budget and budget < least:
        raise ConfigError(
            f"rare.max_rollouts: {budget} is below the {least} rollouts method = {out['method']!r} "
            "needs at least (samples_per_level for subset simulation, 2 x ce_samples for importance "
            "sampling: an iteration and a final sample); 0 for no budget"
        )
    if out["start"] == "subset" and out["method"] != "both":
        raise ConfigError(
            f"rare.start: 'subset' starts the cross-entropy iterations from subset simulation's "
            f"failures, which needs rare.method = 'both', not {out['method']!r}"
        )
    return out


def rollouts_needed(section) -> int:
    """The least ``max_rollouts`` that each method of ``rare.method`` can keep: subset simulation's first level,
    importance sampling's first cross-entropy iteration and a final sample as large."""
    need = [section["samples_per_level"]] if section["method"] in ("both", "subset") else []
    return max(need + ([2 * section["ce_samples"]] if section["method"] in ("both", "importance") else []))


def check_rare_inputs(cfg) -> None:
    """Refuse, in one line naming the key, what the normal-space map of `mmjax.jobs.rare` cannot represent:
    sensor noise drawn per sample from a key (it is no box coordinate). `cfg`: a resolved `Config`."""
    unc = cfg.uncertainty
    for k in SENSOR_NOISE_KEYS:
        if k in unc and any(float(x) != 0 for x in (unc[k] if isinstance(unc[k], (list, tuple)) else [unc[k]])):
            raise ConfigError(
                f"uncertainty.{k}: rare estimates P(failure) over the box coordinates of "
                "[uncertainty] (parameters, payload, friction, offsets, disturbances, delays, biases); "
                "sensor noise drawn per sample is not one: set it to 0 for mmjax rare"
            )
