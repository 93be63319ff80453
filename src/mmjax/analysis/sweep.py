"""Per-point analysis of a sweep: statistics and P(failure) per point, statistic values, the best point.

Inputs are flat over the design points: metrics[name] (P, N, ...) and the
(P, N) mask of finished samples.
"""

from __future__ import annotations

import warnings

import numpy as np

from mmjax.analysis.failure import clopper_pearson, failure_mask
from mmjax.analysis.statistics import batch_statistics, worst_index
from mmjax.domain.catalog import NOT_SUMMARIZED, STATISTICS
from mmjax.domain.specs import Statistic, parse_failure


def point_statistics(metrics: dict, done: np.ndarray) -> tuple[dict, dict]:
    """Statistics and worst-sample indices per point.

    metrics[name]: (P, N, ...) per-sample metrics; done: (P, N) bool, finished samples.
    Returns (stats[name] (P, 7, ...), worst[name] (P, ...)) over the finished samples.
    """
    stats, worst = {}, {}
    for k, x in metrics.items():
        if k in NOT_SUMMARIZED:
            continue
        mask = done.reshape(done.shape + (1,) * (x.ndim - 2))
        xs = np.moveaxis(np.where(mask, x, np.nan), 1, 0)  # (N, P, ...)
        stats[k] = np.moveaxis(batch_statistics(xs), 0, 1)
        worst[k] = worst_index(xs)
    return stats, worst


def point_failures(metrics: dict, done: np.ndarray, spec: str, confidence: float, channels) -> dict:
    """P(failure) per point: k, n (finished samples), p = k/n and its Clopper–Pearson interval, each (P,)."""
    p_, n_ = done.shape
    flat = {k: v.reshape(p_ * n_, *v.shape[2:]) for k, v in metrics.items()}
    fail = failure_mask(parse_failure(spec, channels=channels), flat, channels).reshape(p_, n_) & done
    k = fail.sum(1)
    n = done.sum(1)
    lo, hi = np.full(p_, np.nan), np.full(p_, np.nan)
    for i in np.flatnonzero(n):
        lo[i], hi[i] = clopper_pearson(int(k[i]), int(n[i]), confidence)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.where(n > 0, k / np.maximum(n, 1), np.nan)
    return {"k": k.astype(np.int64), "n": n.astype(np.int64), "p": p, "ci_low": lo, "ci_high": hi}


def statistic_values(stats: dict, failure: dict, statistic: Statistic) -> np.ndarray:
    """(P,) values of `statistic` from per-point stats[name] (P, 7, ...) and failure['p'] (P,).

    A per-channel metric without a channel gives the worst channel.
    """
    if statistic.stat == "failure":
        return np.asarray(failure["p"], np.float64)
    s = stats[statistic.metric][:, STATISTICS.index(statistic.stat)]
    if s.ndim == 2:
        if statistic.channel is not None:
            return s[:, statistic.channel]
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanmax(s, axis=1)
    return s


def best_point(values: np.ndarray, eligible: np.ndarray, tiebreak: np.ndarray | None = None) -> int:
    """Index of the smallest finite value among `eligible` points (ties broken by `tiebreak`); −1 if none."""
    ok = eligible & np.isfinite(values)
    if not ok.any():
        return -1
    idx = np.flatnonzero(ok)
    keys = [values[idx]] if tiebreak is None else [np.nan_to_num(tiebreak[idx], nan=np.inf), values[idx]]
    return int(idx[np.lexsort(keys)[0]])


def best_over_gains(
    values: np.ndarray, eligible: np.ndarray, shape, is_scale, tiebreak: np.ndarray | None = None
) -> int:
    """The best point of a grid: the gain setting whose worst value over the uncertainty-scale axes is smallest.

    values, eligible, tiebreak: (P,) over the grid `shape` (C order); is_scale: per axis, whether it
    is an uncertainty scale (a larger scale is not a better choice, so those axes are worst-cased, not
    optimized). Returns the flat index of that gain setting at its worst scale values; −1 when no
    gain setting is eligible at every scale, or when no axis is a gain.
    """
    if all(is_scale):
        return -1
    scale_axes = tuple(i for i, sc in enumerate(is_scale) if sc)
    v = np.where(eligible & np.isfinite(values), values, np.nan).reshape(shape)
    gain_shape = tuple(n for n, sc in zip(shape, is_scale, strict=True) if not sc)
    worst = v.max(axis=scale_axes) if scale_axes else v  # NaN anywhere (not run, unstable) rules a setting out
    tb = None
    if tiebreak is not None:
        t = np.asarray(tiebreak, float).reshape(shape)
        tb = (t.max(axis=scale_axes) if scale_axes else t).ravel()
    combo = best_point(worst.ravel(), np.isfinite(worst.ravel()), tb)
    if combo < 0:
        return -1
    g_multi = list(np.unravel_index(combo, gain_shape))
    at = v[tuple(slice(None) if sc else g_multi.pop(0) for sc in is_scale)]  # over the scale axes, at this setting
    s_multi = list(np.unravel_index(int(np.argmax(at)), at.shape)) if scale_axes else []
    g_multi = list(np.unravel_index(combo, gain_shape))
    full = tuple(s_multi.pop(0) if sc else g_multi.pop(0) for sc in is_scale)
    return int(np.ravel_multi_index(full, shape))


def design_best(grid_shape, is_scale, values, eligible, tiebreak=None) -> int:
    """`best_over_gains` for a grid (`grid_shape`), for a sampled design (None) the best of all eligible
    points; −1 when no axis is a gain. is_scale: per axis, whether it is an uncertainty scale."""
    if grid_shape is not None:
        return best_over_gains(values, eligible, grid_shape, is_scale, tiebreak)
    return -1 if all(is_scale) else best_point(values, eligible, tiebreak)
