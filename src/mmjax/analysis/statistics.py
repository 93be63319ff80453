"""Batch statistics of per-sample metrics (host side: NumPy only).

The input is a metrics dict ``name -> array`` as a Monte Carlo run gives it:
(N,) for scalar metrics and (N, n_channels) for per-channel ones. For every
metric a bigger value is worse.

- `batch_statistics`: the one computation of mean, std, p50, p90, p95, p99
  and max (`STATISTICS`) over the finite values of a batch axis; every
  results file, table and summary uses it.
- `worst_index`: the sample with the largest finite value.
- `summarize`: one `SummaryRow` per metric and channel, with counts.
- `result_counts`: samples per result code (`mmjax.domain.choices.Status`).
- `unresolved`: the samples whose angle moved past `ANGLE_STEP_BOUND` in one step.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Mapping, Sequence

import numpy as np

from mmjax.domain.catalog import (  # noqa: F401  (re-exported: the batch vocabulary)
    ANGLE_STEP_BOUND,
    METRIC_INFO,
    NOT_SUMMARIZED,
    PER_CHANNEL_METRICS,
    PERCENTILES,
    SPEC_METRICS,
    STATISTICS,
    metric_units,
)
from mmjax.domain.choices import Status

Channels = Sequence[str] | None
Units = Mapping[str, str | Sequence[str]] | None


# --------------------------------------------------------------------------- units


def unit_of(units: Units, name: str, channel_index: int | None) -> str:
    """The unit string of metric `name` (on `channel_index`) from a `units` mapping.

    A mapping value is either one string (all channels) or one string per
    channel. Missing entries give "s" for times, "" otherwise.
    """
    u = None if units is None else units.get(name)
    if u is None:
        return "s" if METRIC_INFO.get(name, ("",))[0] == "s" else ""
    if isinstance(u, str):
        return u
    if channel_index is None:
        return ", ".join(dict.fromkeys(str(x) for x in u))
    return str(u[channel_index])


# --------------------------------------------------------------------------- summaries


@dataclasses.dataclass(frozen=True)
class SummaryRow:
    """Statistics of one metric on one channel over a batch of N samples.

    All statistics are over the finite values only (`n_finite` of them);
    `n_nonfinite` counts NaN and ±inf. `std` is the sample standard deviation
    (ddof=1); `worst_index` is the sample index (0..N−1) of the largest finite
    value, −1 if there is none. `channel` is None for scalar metrics.
    """

    metric: str
    channel: str | None
    channel_index: int | None
    unit: str
    mean: float
    std: float
    p50: float
    p90: float
    p95: float
    p99: float
    max: float
    worst_index: int
    n_finite: int
    n_nonfinite: int

    @property
    def label(self) -> str:
        """``metric`` or ``metric[channel]``."""
        return self.metric if self.channel is None else f"{self.metric}[{self.channel}]"


def _channel_names(n: int, channels: Channels, name: str) -> list[str]:
    if channels is None:
        return [str(i) for i in range(n)]
    if len(channels) != n:
        raise ValueError(
            f"metric {name!r} has {n} channels but {len(channels)} channel names were given ({tuple(channels)})"
        )
    return [str(c) for c in channels]


def _columns(name: str, values, channels: Channels):
    """Yield (channel name | None, channel index | None, (N,) float array)."""
    a = np.asarray(values)
    if a.ndim == 1:
        yield None, None, a.astype(float, copy=False)
    elif a.ndim == 2:
        for j, c in enumerate(_channel_names(a.shape[1], channels, name)):
            yield c, j, a[:, j].astype(float, copy=False)
    else:
        raise ValueError(f"metric {name!r} has shape {a.shape}; expected (N,) or (N, n_channels)")


def batch_statistics(x, axis: int = 0) -> np.ndarray:
    """(7, ...) `STATISTICS` (mean, std (ddof=1), p50, p90, p95, p99, max) over the finite values of `axis`.

    NaN where a column has no finite value (std also where it has one).
    """
    x = np.moveaxis(np.asarray(x, np.float64), axis, 0)
    finite = np.where(np.isfinite(x), x, np.nan)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.stack(
            [
                np.nanmean(finite, 0),
                np.nanstd(finite, 0, ddof=1),
                *np.nanpercentile(finite, PERCENTILES, axis=0),
                np.nanmax(finite, 0),
            ]
        )


def worst_index(x, axis: int = 0) -> np.ndarray:
    """Index along `axis` of the largest finite value; −1 where none is finite."""
    x = np.asarray(x, np.float64)
    finite = np.isfinite(x)
    idx = np.argmax(np.where(finite, x, -np.inf), axis=axis).astype(np.int64)
    return np.where(finite.any(axis=axis), idx, -1)


def summarize_column(x, *, metric: str = "", channel=None, channel_index=None, unit="") -> SummaryRow:
    """`SummaryRow` of one (N,) array (finite values only, non-finite counted)."""
    x = np.asarray(x, dtype=float).reshape(-1)
    finite = np.isfinite(x)
    n_f = int(finite.sum())
    values = dict(zip(STATISTICS, (float(v) for v in batch_statistics(x)), strict=True))
    return SummaryRow(
        metric=metric,
        channel=channel,
        channel_index=channel_index,
        unit=unit,
        worst_index=int(worst_index(x)),
        n_finite=n_f,
        n_nonfinite=int(x.size - n_f),
        **values,
    )


def metric_order(present, metric_names: Sequence[str] | None = None) -> list[str]:
    """The metrics to summarize, in order: `metric_names` (each must be `present`), or every present one
    in `METRIC_INFO` order (unknown names last, sorted) but status and fail_time."""
    present = set(present)
    if metric_names is not None:
        missing = [m for m in metric_names if m not in present]
        if missing:
            raise ValueError(f"metrics {missing} not in the results; available: {sorted(present - NOT_SUMMARIZED)}")
        return list(metric_names)
    known = [m for m in METRIC_INFO if m in present]
    extra = sorted(present - set(METRIC_INFO))
    return [m for m in known + extra if m not in NOT_SUMMARIZED]


def summarize(
    metrics: Mapping[str, np.ndarray],
    channels: Channels = None,
    *,
    units: Units = None,
    metric_names: Sequence[str] | None = None,
) -> list[SummaryRow]:
    """Percentile table of a batch: one `SummaryRow` per metric and channel.

    metrics: name -> (N,) or (N, n_channels) array. channels: channel names
    (default "0", "1", ...). units: name -> unit string or one per channel.
    metric_names: which metrics, in order (default: every metric present, in
    METRIC_INFO order, except `status` and `fail_time`; see `result_counts`).
    """
    rows = []
    for name in metric_order(metrics, metric_names):
        for ch, j, col in _columns(name, metrics[name], channels):
            rows.append(summarize_column(col, metric=name, channel=ch, channel_index=j, unit=unit_of(units, name, j)))
    return rows


def result_counts(status) -> dict[str, int]:
    """Number of samples per result code, e.g. {"ok": 97, "diverged": 2, "non_finite": 0, "saturated": 1}.

    Codes that are not a `Status` (−1: not run yet) are counted as ``"code_<c>"``.
    """
    s = np.asarray(status).reshape(-1).astype(int)
    counts = {st.label: int(np.sum(s == st)) for st in Status}
    for c in np.unique(s[~np.isin(s, [int(st) for st in Status])]):
        counts[f"code_{int(c)}"] = int(np.sum(s == c))
    return counts


def unresolved(max_angle_step) -> np.ndarray:
    """(N,) bool: the sample moved an angle more than `ANGLE_STEP_BOUND` (rad) in one step (its
    ``max_angle_step``): the fixed-step integration does not resolve its trajectory past that step."""
    return np.asarray(max_angle_step, np.float64).reshape(-1) > ANGLE_STEP_BOUND
