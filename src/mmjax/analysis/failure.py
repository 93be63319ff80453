"""Failure probability of a batch: which samples fail a spec, P(failure) with its Clopper–Pearson interval.

A sample fails when it meets the `FailureSpec`, when its metric is not
finite, or when it diverged or went non-finite (whatever the spec says).
The interval is `scipy.stats.binomtest(...).proportion_ci(method="exact")`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
from scipy import stats as _sps

from mmjax.domain.choices import Status
from mmjax.domain.specs import FailureSpec

Channels = Sequence[str] | None


def failure_mask(spec: FailureSpec, metrics: Mapping[str, np.ndarray], channels: Channels = None) -> np.ndarray:
    """Boolean (N,) array: True where the sample fails."""
    if spec.metric not in metrics:
        raise ValueError(
            f"failure spec {spec.text!r}: metric {spec.metric!r} not in the results; available: {sorted(metrics)}"
        )
    v = np.asarray(metrics[spec.metric], dtype=float)
    if v.ndim == 2:
        resolved = spec.resolve(channels, v.shape[1])
        if resolved.channel is not None:
            v = v[:, resolved.channel]
    elif v.ndim != 1:
        raise ValueError(f"metric {spec.metric!r} has shape {v.shape}; expected (N,) or (N, n_channels)")
    cond = spec.holds(v) | ~np.isfinite(v)
    if cond.ndim == 2:
        cond = cond.any(axis=1)
    if "status" in metrics:
        s = np.asarray(metrics["status"]).reshape(-1)
        cond = cond | (s == Status.DIVERGED) | (s == Status.NON_FINITE)
    return cond


class FailureEstimate(NamedTuple):
    """k failures among n samples, p_hat = k/n, [lo, hi] Clopper–Pearson interval."""

    k: int
    n: int
    p_hat: float
    lo: float
    hi: float


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper–Pearson) two-sided interval for a binomial proportion k/n."""
    ci = _sps.binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="exact")
    return float(ci.low), float(ci.high)


def failure_probability(
    metrics: Mapping[str, np.ndarray],
    spec: str | FailureSpec,
    confidence: float = 0.95,
    channels: Channels = None,
) -> FailureEstimate:
    """Estimate P(failure) over the batch with a Clopper–Pearson interval.

    Returns `FailureEstimate(k, n, p_hat, lo, hi)` (a named tuple); [lo, hi]
    is the two-sided interval at `confidence`. Diverged or non-finite
    samples (status 1 or 2) count as failures whatever the spec says.
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    spec = FailureSpec.parse(spec) if isinstance(spec, str) else spec
    fail = failure_mask(spec, metrics, channels)
    n = int(fail.size)
    if n == 0:
        raise ValueError("failure_probability: the batch has no samples")
    k = int(np.sum(fail))
    lo, hi = clopper_pearson(k, n, confidence)
    return FailureEstimate(k=k, n=n, p_hat=k / n, lo=lo, hi=hi)


def worst_sample(
    metrics: Mapping[str, np.ndarray],
    name: str,
    channel: int | str | None = None,
    channels: Channels = None,
) -> int:
    """Index of the sample with the largest finite value of metric `name`.

    For a per-channel metric without `channel`, the worst over all channels.
    `channel` is an index or a name (with `channels`). −1 if no value is finite.
    """
    if name not in metrics:
        raise ValueError(f"metric {name!r} not in the results; available: {sorted(metrics)}")
    v = np.asarray(metrics[name], dtype=float)
    if v.ndim == 2:
        if channel is not None:
            if isinstance(channel, str):
                names = [str(c) for c in channels] if channels else None
                if names is None or channel not in names:
                    raise ValueError(
                        f"unknown channel {channel!r} for {name!r}; allowed: "
                        f"{', '.join(names) if names else '(no channel names given)'} "
                        f"or an index 0..{v.shape[1] - 1}"
                    )
                channel = names.index(channel)
            if not 0 <= channel < v.shape[1]:
                raise ValueError(f"channel index {channel} out of range for {name!r} ({v.shape[1]} channels)")
            v = v[:, channel]
        else:
            v = np.where(np.isfinite(v), v, -np.inf).max(axis=1)
    elif channel is not None:
        raise ValueError(f"metric {name!r} is one value per sample and takes no channel")
    finite = np.isfinite(v)
    if not finite.any():
        return -1
    return int(np.flatnonzero(finite)[np.argmax(v[finite])])
