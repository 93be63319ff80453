"""Batch statistics of per-sample metrics (host side: NumPy and SciPy only).

The input everywhere is a metrics dict ``name -> array`` as produced by a
Monte Carlo run: shape (N,) for scalar metrics and (N, n_channels) for
per-channel ones, names from `mmjax.metrics.METRIC_INFO`. For every metric a
bigger value is worse.

- `summarize` gives mean, std, percentiles (p50, p90, p95, p99), max and the
  index of the worst sample per metric and channel, from the finite values
  only, with the non-finite ones counted.
- `result_counts` counts the per-sample result codes (ok / diverged / ...).
- `FailureSpec` parses a failure spec such as ``"rms_z1_late[theta2] > 1e-4"``
  and `failure_probability` estimates P(failure) with a Clopper–Pearson
  interval (`scipy.stats.binomtest(...).proportion_ci(method="exact")`).
- `worst_sample` gives the index of the sample to replay with full trajectories.
"""

from __future__ import annotations

import dataclasses
import operator
import re
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
from scipy import stats as _sps

from mmjax.core.metrics import DIVERGED, METRIC_INFO, NON_FINITE, RESULT_CODES

# Metrics that are not summarized with percentiles: the result code is a
# category (see `result_counts`) and the failure time is NaN for good samples.
NOT_SUMMARIZED = frozenset({"status", "fail_time"})

# Metrics with one value per channel (arrays of shape (N, n_channels)); the
# others are one value per sample. Checked against METRIC_INFO in the tests.
PER_CHANNEL_METRICS = frozenset(
    {
        "rms_z1",
        "rms_z1_late",
        "max_z1_late",
        "rms_tau",
        "peak_tau",
        "chattering",
        "rms_obs_error",
        "rms_obs_error_late",
    }
)

# Metrics a failure spec may use: everything but the result code and the
# failure time (diverged / non-finite samples always count as failures).
SPEC_METRICS = tuple(m for m in METRIC_INFO if m not in NOT_SUMMARIZED)

PERCENTILES = (50, 90, 95, 99)

Channels = Sequence[str] | None
Units = Mapping[str, str | Sequence[str]] | None


# --------------------------------------------------------------------------- units


def metric_units(q_units: Sequence[str], tau_units: Sequence[str]) -> dict[str, str | tuple]:
    """Units of every metric in METRIC_INFO from the channel units.

    q_units: unit of each coordinate (e.g. ("m", "rad", "rad"));
    tau_units: unit of each input (e.g. ("N", "N·m", "N·m")).
    Per-channel metrics get a tuple (one unit per channel); scalar metrics
    combining channels get the common unit, or the distinct units joined
    ("m, rad") when they differ.
    """
    kinds = {"q": tuple(q_units), "tau": tuple(tau_units)}
    out: dict[str, str | tuple] = {}
    for name, (kind, _) in METRIC_INFO.items():
        if kind in kinds:
            per = kinds[kind]
            if name in PER_CHANNEL_METRICS:
                out[name] = per
            else:
                out[name] = ", ".join(dict.fromkeys(per))
        else:
            out[name] = "" if kind == "1" else kind
    return out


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


def summarize_column(x, *, metric: str = "", channel=None, channel_index=None, unit="") -> SummaryRow:
    """`SummaryRow` of one (N,) array (finite values only, non-finite counted)."""
    x = np.asarray(x, dtype=float).reshape(-1)
    finite = np.isfinite(x)
    xf = x[finite]
    n_f = int(xf.size)
    if n_f == 0:
        nan = float("nan")
        stats = dict(mean=nan, std=nan, p50=nan, p90=nan, p95=nan, p99=nan, max=nan)
        worst = -1
    else:
        pct = np.percentile(xf, PERCENTILES)
        stats = dict(
            mean=float(np.mean(xf)),
            std=float(np.std(xf, ddof=1)) if n_f > 1 else float("nan"),
            **{f"p{p}": float(v) for p, v in zip(PERCENTILES, pct, strict=True)},
            max=float(np.max(xf)),
        )
        worst = int(np.flatnonzero(finite)[np.argmax(xf)])
    return SummaryRow(
        metric=metric,
        channel=channel,
        channel_index=channel_index,
        unit=unit,
        worst_index=worst,
        n_finite=n_f,
        n_nonfinite=int(x.size - n_f),
        **stats,
    )


def _ordered_names(metrics: Mapping, metric_names: Sequence[str] | None) -> list[str]:
    if metric_names is not None:
        missing = [m for m in metric_names if m not in metrics]
        if missing:
            raise ValueError(f"metrics {missing} not in the results; available: {sorted(metrics)}")
        return list(metric_names)
    known = [m for m in METRIC_INFO if m in metrics]
    extra = sorted(m for m in metrics if m not in METRIC_INFO)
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
    for name in _ordered_names(metrics, metric_names):
        for ch, j, col in _columns(name, metrics[name], channels):
            rows.append(summarize_column(col, metric=name, channel=ch, channel_index=j, unit=unit_of(units, name, j)))
    return rows


def result_counts(status) -> dict[str, int]:
    """Number of samples per result code, e.g. {"ok": 97, "diverged": 2, "non_finite": 0, ...}.

    Codes outside `mmjax.metrics.RESULT_CODES` are counted as ``"code_<c>"``.
    """
    s = np.asarray(status).reshape(-1).astype(int)
    counts = {name: int(np.sum(s == code)) for name, code in RESULT_CODES.items()}
    for c in np.unique(s[~np.isin(s, list(RESULT_CODES.values()))]):
        counts[f"code_{int(c)}"] = int(np.sum(s == c))
    return counts


# --------------------------------------------------------------------------- failure specs

_OPS = {">": operator.gt, ">=": operator.ge, "<": operator.lt, "<=": operator.le}
_SPEC_RE = re.compile(
    r"^\s*(?P<metric>[A-Za-z_]\w*)\s*"
    r"(?:\[\s*(?P<channel>[^\[\]]*?)\s*\])?\s*"
    r"(?P<op>[<>=!]+)\s*"
    r"(?P<threshold>\S+)\s*$"
)
_SPEC_FORM = (
    "expected '<metric>[<channel>] <op> <threshold>' with op one of > >= < <= and the "
    "optional [<channel>] a channel name or index, e.g. 'rms_total_late > 1e-3' or "
    "'rms_z1_late[theta2] > 1e-4'"
)


@dataclasses.dataclass(frozen=True)
class FailureSpec:
    """A failure condition: failure when ``<metric>[<channel>] <op> <threshold>``.

    channel: None (scalar metric, or a per-channel metric failing when any
    channel meets the condition), a channel index (int) or a channel name
    (str, resolved against the channel names when evaluated). A sample whose
    status is diverged or non-finite (codes 1, 2), or whose metric value is
    not finite, always counts as a failure.
    """

    metric: str
    op: str
    threshold: float
    channel: int | str | None = None

    def __post_init__(self):
        if self.metric not in SPEC_METRICS:
            raise ValueError(
                f"failure spec {self.text!r}: unknown metric {self.metric!r}; allowed: {', '.join(SPEC_METRICS)}"
            )
        if self.op not in _OPS:
            raise ValueError(f"failure spec {self.text!r}: bad operator {self.op!r}; allowed: {' '.join(_OPS)}")
        if self.channel is not None and self.metric not in PER_CHANNEL_METRICS:
            raise ValueError(
                f"failure spec {self.text!r}: {self.metric!r} is one value per sample and "
                f"takes no [channel]; per-channel metrics: {', '.join(sorted(PER_CHANNEL_METRICS))}"
            )
        if isinstance(self.channel, int) and self.channel < 0:
            raise ValueError(f"failure spec {self.text!r}: channel index must be ≥ 0")
        if not np.isfinite(self.threshold):
            raise ValueError(f"failure spec {self.text!r}: threshold must be a finite number")

    @property
    def text(self) -> str:
        ch = "" if self.channel is None else f"[{self.channel}]"
        return f"{self.metric}{ch} {self.op} {self.threshold:g}"

    def __str__(self) -> str:
        return self.text

    @classmethod
    def parse(cls, text: str, channels: Channels = None) -> FailureSpec:
        """Parse ``"<metric>[<channel>] <op> <threshold>"``.

        With `channels` given, a channel name is checked (and turned into its
        index) now; without, it is resolved when the spec is evaluated.
        """
        if isinstance(text, FailureSpec):
            return text.resolve(channels) if channels is not None else text
        m = _SPEC_RE.match(str(text))
        if not m:
            raise ValueError(f"failure spec {text!r}: cannot parse; {_SPEC_FORM}")
        metric, op, thr, ch = m["metric"], m["op"], m["threshold"], m["channel"]
        if metric not in SPEC_METRICS:
            raise ValueError(f"failure spec {text!r}: unknown metric {metric!r}; allowed: {', '.join(SPEC_METRICS)}")
        if op not in _OPS:
            raise ValueError(f"failure spec {text!r}: bad operator {op!r}; allowed: {' '.join(_OPS)}")
        try:
            threshold = float(thr)
        except ValueError:
            raise ValueError(f"failure spec {text!r}: threshold {thr!r} is not a number; {_SPEC_FORM}") from None
        channel: int | str | None
        if ch is None:
            channel = None
        elif ch == "":
            raise ValueError(f"failure spec {text!r}: empty [channel]; {_SPEC_FORM}")
        elif re.fullmatch(r"\d+", ch):
            channel = int(ch)
        elif re.fullmatch(r"[A-Za-z_][\w.]*", ch):
            channel = ch
        else:
            raise ValueError(
                f"failure spec {text!r}: bad channel {ch!r}; a channel is a name "
                f"(letters, digits, _) or a non-negative index"
            )
        spec = cls(metric=metric, op=op, threshold=threshold, channel=channel)
        return spec.resolve(channels) if channels is not None else spec

    def resolve(self, channels: Channels, n_channels: int | None = None) -> FailureSpec:
        """The same spec with the channel as an index checked against the channels."""
        if self.channel is None:
            return self
        names = None if channels is None else [str(c) for c in channels]
        n = n_channels if n_channels is not None else (None if names is None else len(names))
        if isinstance(self.channel, str):
            if names is None:
                raise ValueError(
                    f"failure spec {self.text!r}: channel name {self.channel!r} needs the "
                    f"channel names (pass channels=...) or use an index"
                )
            if self.channel not in names:
                raise ValueError(
                    f"failure spec {self.text!r}: unknown channel {self.channel!r}; "
                    f"allowed: {', '.join(names)} or an index 0..{len(names) - 1}"
                )
            idx = names.index(self.channel)
        else:
            idx = self.channel
        if n is not None and idx >= n:
            allowed = f"names {', '.join(names)} or " if names else ""
            raise ValueError(
                f"failure spec {self.text!r}: channel index {idx} out of range; allowed: {allowed}an index 0..{n - 1}"
            )
        return dataclasses.replace(self, channel=idx)

    def mask(self, metrics: Mapping[str, np.ndarray], channels: Channels = None) -> np.ndarray:
        """Boolean (N,) array: True where the sample fails."""
        if self.metric not in metrics:
            raise ValueError(
                f"failure spec {self.text!r}: metric {self.metric!r} not in the results; available: {sorted(metrics)}"
            )
        v = np.asarray(metrics[self.metric], dtype=float)
        if v.ndim == 2:
            spec = self.resolve(channels, v.shape[1])
            if spec.channel is not None:
                v = v[:, spec.channel]
        elif v.ndim != 1:
            raise ValueError(f"metric {self.metric!r} has shape {v.shape}; expected (N,) or (N, n_channels)")
        cond = _OPS[self.op](v, self.threshold) | ~np.isfinite(v)
        if cond.ndim == 2:
            cond = cond.any(axis=1)
        if "status" in metrics:
            s = np.asarray(metrics["status"]).reshape(-1)
            cond = cond | (s == DIVERGED) | (s == NON_FINITE)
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
    fail = spec.mask(metrics, channels)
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
                names = _channel_names(v.shape[1], channels, name) if channels else None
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
