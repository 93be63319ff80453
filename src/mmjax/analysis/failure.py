"""Failure probability of a batch: which samples fail a spec, P(failure) with its Clopper–Pearson interval.

A sample fails when it meets the `FailureSpec`, when its metric is not
finite, or when it diverged or went non-finite (whatever the spec says).
For a compound spec (`FailureExpr`: ``and`` / ``or`` over comparisons)
each comparison's mask (its metric not finite counting as failing) is
combined with logical and / or, and a diverged or non-finite sample still
fails. The interval is `scipy.stats.binomtest(...).proportion_ci(method="exact")`.

The failure surrogate (`failure_surrogate`, what the worst-case search, the rare-event job and the
sensitivity targets climb for ``failure``) is a signed, scaled margin per comparison (`margin`):

    s = 1 + (x − t) / |t|   for ``>`` / ``>=``,     s = 1 + (t − x) / |t|   for ``<`` / ``<=``

with |t| replaced by the unit scale `ZERO_THRESHOLD_SCALE` (1, in the metric's SI unit) where the threshold
t is 0. So s > 1 exactly where a strict comparison holds (s ≥ 1 for ``>=`` / ``<=``), for either comparison
and any threshold sign; s is finite (and differentiable) for every finite metric; a metric that is not finite
(±inf, NaN) gives s = +inf, failing under ``<`` as under ``>``, as in the mask. For ``>`` with t > 0 it is
computed as x / t (the same number, bit for bit what the ratio surrogate of earlier versions stored). A
per-channel metric without a channel: the largest channel's s (any channel failing fails). Compound specs:
the max of the terms' s at an ``or``, their min at an ``and``, > 1 exactly where the expression fails, since
max / min of values compared with 1 are the or / and of the comparisons. The max / min are exact, not
smoothed: gradient ascent through them follows the branch that is largest (``or``) or smallest (``and``),
which is the branch that decides the spec.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
from scipy import stats as _sps

from mmjax.domain.catalog import PER_CHANNEL_METRICS
from mmjax.domain.choices import Status
from mmjax.domain.specs import Failure, FailureSpec, parse_failure

Channels = Sequence[str] | None


def failure_mask(spec: Failure, metrics: Mapping[str, np.ndarray], channels: Channels = None) -> np.ndarray:
    """Boolean (N,) array: True where the sample fails (a `FailureSpec` or a compound `FailureExpr`)."""
    if isinstance(spec, FailureSpec):
        cond = comparison_mask(spec, metrics, channels)
    else:
        cond = spec.fold(lambda c: comparison_mask(c, metrics, channels), _all_of, _any_of)
    if "status" in metrics:
        s = np.asarray(metrics["status"]).reshape(-1)
        cond = cond | (s == Status.DIVERGED) | (s == Status.NON_FINITE)
    return cond


def _all_of(masks):
    return np.logical_and.reduce(masks)


def _any_of(masks):
    return np.logical_or.reduce(masks)


def comparison_mask(spec: FailureSpec, metrics: Mapping[str, np.ndarray], channels: Channels = None) -> np.ndarray:
    """Boolean (N,) array: True where one comparison holds or its metric is not finite (status aside)."""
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
    return cond


ZERO_THRESHOLD_SCALE = 1.0  # the margin's scale where a threshold is 0: one SI unit of the metric (`margin`)


def margin(c: FailureSpec, x, xp=np):
    """The scaled, signed margin of one comparison `c` at metric values x (any shape): 1 + (x − t)/|t| for ``>``,
    1 + (t − x)/|t| for ``<`` (|t| -> `ZERO_THRESHOLD_SCALE` at t = 0), > 1 exactly where a strict comparison
    holds; +inf where x is not finite (with a gradient of 0 there: the double-where trick)."""
    t = float(c.threshold)
    finite = xp.isfinite(x)
    x = xp.where(finite, x, 0.0)
    scale = abs(t) if t != 0 else ZERO_THRESHOLD_SCALE
    sign = (t > 0) - (t < 0)  # t / scale: 1, 0 or −1
    if c.op in (">", ">="):
        s = x / t if t > 0 else x / scale + (1 - sign)  # t > 0: 1 + (x − t)/t = x/t
    else:
        s = (1 + sign) - x / scale
    return xp.where(finite, s, xp.inf)


def failure_surrogate(spec: Failure, metrics: Mapping, xp=np):
    """The failure surrogate of `spec` on `metrics` (one sample or a batch: leading axes kept), > 1 exactly where
    the spec fails, finite for finite metrics: per comparison its `margin`, a per-channel metric without a
    channel its largest channel's; max over an ``or``, min over an ``and`` (see the module). Channels must be
    indices (`resolve` the spec first). xp: the array namespace (`numpy`, or `jax.numpy` inside a traced
    function)."""

    def leaf(c: FailureSpec):
        if isinstance(c.channel, str):
            raise ValueError(f"failure spec {c.text!r}: resolve the channel name {c.channel!r} to an index first")
        x = metrics[c.metric]
        if c.metric in PER_CHANNEL_METRICS and c.channel is not None:
            x = x[..., c.channel]
        s = margin(c, x, xp)
        return xp.max(s, axis=-1) if c.metric in PER_CHANNEL_METRICS and c.channel is None else s

    return spec.fold(leaf, lambda rs: functools.reduce(xp.minimum, rs), lambda rs: functools.reduce(xp.maximum, rs))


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
    spec: str | Failure,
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
    spec = parse_failure(spec) if isinstance(spec, str) else spec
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
