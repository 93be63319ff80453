"""Validation of the ``[verify]`` section (`mmjax.jobs.verify`): decide "P(failure) < bound" by a sequential test.

The samples are those a Monte Carlo run of the config draws (sample i from ``fold_in(key(run.seed), i)``, in chunks
of ``mc.chunk_size``), looked at chunk by chunk; the test (`mmjax.analysis.sequential`) stops at the first chunk
after which its answer is known, or at ``max_rollouts``. ``method = "sprt"``: Wald's SPRT of p0 = bound·(1 − δ)
against p1 = bound·(1 + δ), δ = ``indifference``; ``"clopper-pearson"``: one-sided Clopper–Pearson bounds,
Bonferroni over the chunks (no indifference region). α (deciding "P ≥ bound" when P is small) and β (deciding
"P < bound" when it is not) are ``1 − confidence`` unless set.
"""

from __future__ import annotations

from mmjax.config.schema import INT_NONNEG, NONE, POS, STR, ConfigError, Key, check_table
from mmjax.domain.choices import SequentialMethod, values

METHODS = values(SequentialMethod)

# key -> Key(kind, default, choices, unit, meaning)
VERIFY_SCHEMA: dict[str, Key] = {
    "failure": Key(STR, None, None, NONE, "the failure spec decided (unset: mc.failure); mmjax verify --spec"),
    "variant": Key(STR, None, None, NONE, "the variant whose P(failure) is decided (unset: the run's first)"),
    "bound": Key(POS, 1e-3, None, NONE, "decide whether P(failure) < bound; mmjax verify --bound"),
    "confidence": Key(POS, 0.99, None, NONE, "in (0.5, 1): α = β = 1 − confidence unless set; --confidence"),
    "method": Key(STR, "sprt", METHODS, NONE, "Wald's SPRT, or Clopper–Pearson bounds Bonferroni over the chunks"),
    "indifference": Key(POS, 0.5, None, NONE, "SPRT's relative indifference δ: p0 = bound·(1 − δ), p1 = bound·(1 + δ)"),
    "alpha": Key(POS, None, None, NONE, "P(decide 'P ≥ bound') when P is small (unset: 1 − confidence)"),
    "beta": Key(POS, None, None, NONE, "P(decide 'P < bound') when P is not (unset: 1 − confidence)"),
    "max_rollouts": Key(INT_NONNEG, 0, None, "rollouts", "stop undecided after this many samples (0: mc.samples)"),
}


def check_verify(raw, cfg, model, laws=None) -> dict:
    """Validate ``[verify]``; returns the resolved section, the defaults when absent (each error one line naming
    the key)."""
    out = check_table("verify", raw, VERIFY_SCHEMA)
    if not 0.5 < out["confidence"] < 1:
        raise ConfigError(f"verify.confidence: must be in (0.5, 1), got {out['confidence']}")
    if not 0 < out["bound"] < 1:
        raise ConfigError(f"verify.bound: must be in (0, 1), got {out['bound']}")
    for k in ("alpha", "beta"):
        if out[k] is not None and not out[k] < 0.5:
            raise ConfigError(f"verify.{k}: must be in (0, 0.5), got {out[k]}")
    d = out["indifference"]
    if not d < 1:
        raise ConfigError(f"verify.indifference: must be in (0, 1), got {d}")
    if out["bound"] * (1 + d) >= 1:
        raise ConfigError(f"verify.indifference: p1 = bound·(1 + {d}) = {out['bound'] * (1 + d):g} must be below 1")
    variants = [v["name"] for v in cfg["mc"]["variants"]] or list(cfg["mc"]["observers"])
    if out["variant"] is not None and out["variant"] not in variants:
        raise ConfigError(f"verify.variant: {out['variant']!r} is not a variant of this run; allowed: {variants}")
    return out
