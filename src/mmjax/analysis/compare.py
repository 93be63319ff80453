"""Paired comparison of two variants run on the same Monte Carlo samples (common random numbers).

Row i of variant a and row i of variant b saw the same random draws, so they are compared row by row:

- `mcnemar_exact`: do the two variants fail on different samples more often one way than the other?
- `paired_difference`: mean and percentile differences b − a of one metric, with paired bootstrap intervals.
- `compare_tables`: both for every metric the two runs share, and P(failure) of each (Clopper–Pearson).

Sign convention: every difference is b − a; with "bigger is worse" metrics a negative value means b is better.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
from scipy import stats as sps

from mmjax.analysis.failure import FailureEstimate, clopper_pearson
from mmjax.analysis.statistics import PERCENTILES, metric_order

BOOT_ELEMENTS = 1 << 22  # resampled values per bootstrap chunk (and array): a few tens of MB at most


class McNemar(NamedTuple):
    """Failure counts of paired samples and the exact two-sided McNemar p-value."""

    a_only: int  # a fails, b does not
    b_only: int  # b fails, a does not
    both: int
    neither: int
    p_value: float


class Estimate(NamedTuple):
    """A point estimate and its bootstrap interval [lo, hi]."""

    value: float
    lo: float
    hi: float


class PairedDifference(NamedTuple):
    """Differences b − a of one metric over the rows finite in both (`n_used` of them, `n_dropped` left out).

    mean: mean(b − a). percentiles: q -> percentile_q(b) − percentile_q(a). Intervals: paired bootstrap
    percentile intervals at `confidence`.
    """

    mean: Estimate
    percentiles: dict[float, Estimate]
    n_used: int
    n_dropped: int
    confidence: float


def _mask(x, name: str) -> np.ndarray:
    x = np.asarray(x)
    if x.dtype != bool or x.ndim != 1:
        raise ValueError(f"{name}: expected a boolean array of shape (N,), got dtype {x.dtype} and shape {x.shape}")
    return x


def mcnemar_exact(fail_a, fail_b) -> McNemar:
    """Exact two-sided McNemar test of two boolean (N,) failure indicators on the same samples.

    p = min(1, 2·BinomCDF(min(a_only, b_only); a_only + b_only, 1/2)), the two-sided exact binomial test
    of the discordant pairs; 1 when there are none.
    """
    a, b = _mask(fail_a, "fail_a"), _mask(fail_b, "fail_b")
    if a.shape != b.shape:
        raise ValueError(f"fail_a and fail_b must have the same length, got {a.size} and {b.size}")
    a_only, b_only = int(np.sum(a & ~b)), int(np.sum(~a & b))
    n = a_only + b_only
    p = 1.0 if n == 0 else min(1.0, 2.0 * float(sps.binom.cdf(min(a_only, b_only), n, 0.5)))
    return McNemar(a_only, b_only, int(np.sum(a & b)), int(np.sum(~a & ~b)), p)


def _statistics(a: np.ndarray, b: np.ndarray, qs: Sequence[float]) -> np.ndarray:
    """(1 + len(qs), ...) mean(b − a) and the percentile differences, over the last axis."""
    mean = np.mean(b - a, axis=-1)
    return np.concatenate([mean[None], np.percentile(b, qs, axis=-1) - np.percentile(a, qs, axis=-1)])


def paired_difference(
    a,
    b,
    percentiles: Sequence[float] = PERCENTILES,
    n_boot: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> PairedDifference:
    """Mean and percentile differences b − a of one metric, a and b (N,) on the same samples.

    Rows where a or b is not finite (diverged, never settled) are dropped and counted: compare failures
    with `mcnemar_exact`. Each bootstrap replicate resamples row indices once and applies them to both a
    and b (`numpy.random.default_rng(seed)`, vectorized in chunks of `BOOT_ELEMENTS`). Estimates are NaN
    when no row is usable.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.ndim != 1 or a.shape != b.shape:
        raise ValueError(f"a and b must be (N,) arrays of the same length, got shapes {a.shape} and {b.shape}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if n_boot < 1:
        raise ValueError(f"n_boot must be at least 1, got {n_boot}")
    keep = np.isfinite(a) & np.isfinite(b)
    a, b, n = a[keep], b[keep], int(keep.sum())
    qs = [float(q) for q in percentiles]
    if n == 0:
        nan = Estimate(np.nan, np.nan, np.nan)
        return PairedDifference(nan, dict.fromkeys(qs, nan), 0, int(keep.size), confidence)
    point = _statistics(a, b, qs)
    rng = np.random.default_rng(seed)
    chunk = max(1, BOOT_ELEMENTS // n)
    reps = []
    for start in range(0, n_boot, chunk):
        idx = rng.integers(0, n, size=(min(chunk, n_boot - start), n))
        reps.append(_statistics(a[idx], b[idx], qs))
    tail = 50.0 * (1.0 - confidence)
    lo, hi = np.percentile(np.concatenate(reps, axis=1), [tail, 100.0 - tail], axis=1)
    est = [Estimate(float(p), float(low), float(high)) for p, low, high in zip(point, lo, hi, strict=True)]
    return PairedDifference(est[0], dict(zip(qs, est[1:], strict=True)), n, int(keep.size - n), confidence)


def compare_tables(
    metrics_a: Mapping[str, np.ndarray],
    metrics_b: Mapping[str, np.ndarray],
    fail_a,
    fail_b,
    confidence: float = 0.95,
    **kw,
) -> dict:
    """The paired comparison of two runs on the same N samples.

    metrics_a, metrics_b: name -> (N,) or (N, n_channels) array; every metric in both (but `status` and
    `fail_time`, in `metric_order`) is compared, a per-channel one per channel as ``"name[j]"`` (j the
    channel index). fail_a, fail_b: boolean (N,) failure indicators (e.g. `failure_mask`). kw: passed to
    `paired_difference` (percentiles, n_boot, seed).

    Returns {"differences": {key: PairedDifference}, "mcnemar": McNemar,
    "failure_a": FailureEstimate, "failure_b": FailureEstimate} (Clopper–Pearson at `confidence`).
    """
    test = mcnemar_exact(fail_a, fail_b)
    n = np.asarray(fail_a).size
    if n == 0:
        raise ValueError("compare_tables: the runs have no samples")
    diffs = {}
    for name in metric_order(set(metrics_a) & set(metrics_b)):
        va, vb = np.asarray(metrics_a[name], float), np.asarray(metrics_b[name], float)
        if va.shape != vb.shape or va.shape[0] != n or va.ndim not in (1, 2):
            raise ValueError(f"metric {name!r}: shapes {va.shape} and {vb.shape}; expected both ({n},) or ({n}, n)")
        if va.ndim == 1:
            diffs[name] = paired_difference(va, vb, confidence=confidence, **kw)
        else:
            for j in range(va.shape[1]):
                diffs[f"{name}[{j}]"] = paired_difference(va[:, j], vb[:, j], confidence=confidence, **kw)

    def failure(fail) -> FailureEstimate:
        k = int(np.sum(fail))
        return FailureEstimate(k, n, k / n, *clopper_pearson(k, n, confidence))

    return {"differences": diffs, "mcnemar": test, "failure_a": failure(fail_a), "failure_b": failure(fail_b)}
