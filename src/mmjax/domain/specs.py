"""Two small languages over per-sample metrics: failure specs and per-point statistics.

- `FailureSpec`: ``"<metric>[<channel>] <op> <threshold>"``, e.g.
  ``"rms_total_late > 1e-3"`` or ``"rms_z1_late[theta2] > 1e-4"``; evaluated
  on a batch by `mmjax.analysis.failure.failure_mask`.
- `Statistic`: ``"failure"`` or ``"<stat>(<metric>[<channel>])"``, e.g.
  ``"p95(rms_total_late)"``: what a sweep maps and optimizes.

Parsing is pure Python (config validation uses it without NumPy or JAX).
"""

from __future__ import annotations

import dataclasses
import math
import operator
import re
from collections.abc import Sequence

from mmjax.domain.catalog import NOT_SUMMARIZED, PER_CHANNEL_METRICS, SPEC_METRICS, STATISTICS

Channels = Sequence[str] | None

OPERATORS = {">": operator.gt, ">=": operator.ge, "<": operator.lt, "<=": operator.le}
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
        if self.op not in OPERATORS:
            raise ValueError(f"failure spec {self.text!r}: bad operator {self.op!r}; allowed: {' '.join(OPERATORS)}")
        if self.channel is not None and self.metric not in PER_CHANNEL_METRICS:
            raise ValueError(
                f"failure spec {self.text!r}: {self.metric!r} is one value per sample and "
                f"takes no [channel]; per-channel metrics: {', '.join(sorted(PER_CHANNEL_METRICS))}"
            )
        if isinstance(self.channel, int) and self.channel < 0:
            raise ValueError(f"failure spec {self.text!r}: channel index must be ≥ 0")
        if not math.isfinite(self.threshold):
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
        if op not in OPERATORS:
            raise ValueError(f"failure spec {text!r}: bad operator {op!r}; allowed: {' '.join(OPERATORS)}")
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

    def holds(self, values):
        """``values <op> threshold`` elementwise (floats or NumPy arrays)."""
        return OPERATORS[self.op](values, self.threshold)


@dataclasses.dataclass(frozen=True)
class Statistic:
    """A per-point statistic: ``failure`` (P(failure spec)) or ``<stat>(<metric>[<channel>])``.

    stat: one of mean, std, p50, p90, p95, p99, max (over the point's samples);
    a per-channel metric without a channel takes the worst channel (the largest
    per-channel statistic). Bigger is worse for every statistic.
    """

    stat: str  # "failure" or one of results.STATISTICS
    metric: str | None = None
    channel: int | None = None
    channel_name: str | None = None

    @property
    def text(self) -> str:
        if self.stat == "failure":
            return "failure"
        ch = "" if self.channel_name is None else f"[{self.channel_name}]"
        return f"{self.stat}({self.metric}{ch})"

    @property
    def slug(self) -> str:
        """A file-name friendly form: p95_rms_total_late, failure, max_peak_tau_theta1."""
        return re.sub(r"[^A-Za-z0-9]+", "_", self.text).strip("_")

    @classmethod
    def parse(cls, text: str, channels) -> Statistic:
        form = (
            "expected 'failure' or '<stat>(<metric>)' / '<stat>(<metric>[<channel>])' with stat one of "
            f"{', '.join(STATISTICS)}, e.g. 'p95(rms_total_late)' or 'max(peak_tau[theta1])'"
        )
        if not isinstance(text, str):
            raise ValueError(f"{text!r}: {form}")
        t = text.strip()
        if t == "failure":
            return cls("failure")
        m = re.fullmatch(r"(\w+)\(\s*(\w+)\s*(?:\[\s*([\w.]+)\s*\])?\s*\)", t)
        if not m:
            raise ValueError(f"{text!r}: {form}")
        stat, metric, ch = m.groups()
        if stat not in STATISTICS:
            raise ValueError(f"{text!r}: unknown statistic {stat!r}; allowed: {', '.join(STATISTICS)}")
        if metric not in SPEC_METRICS or metric in NOT_SUMMARIZED:
            raise ValueError(f"{text!r}: unknown metric {metric!r}; allowed: {', '.join(SPEC_METRICS)}")
        if ch is None:
            return cls(stat, metric)
        if metric not in PER_CHANNEL_METRICS:
            raise ValueError(f"{text!r}: {metric!r} is one value per sample and takes no [channel]")
        names = [str(c) for c in channels]
        if ch in names:
            idx = names.index(ch)
        elif ch.isdigit() and int(ch) < len(names):
            idx = int(ch)
        else:
            raise ValueError(f"{text!r}: unknown channel {ch!r}; allowed: {', '.join(names)} or 0..{len(names) - 1}")
        return cls(stat, metric, idx, names[idx])
