"""Two small languages over per-sample metrics: failure specs and per-point statistics.

- `FailureSpec`: ``"<metric>[<channel>] <op> <threshold>"``, e.g.
  ``"rms_total_late > 1e-3"`` or ``"rms_z1_late[theta2] > 1e-4"``; evaluated
  on a batch by `mmjax.analysis.failure.failure_mask`.
- `FailureExpr`: ``and`` / ``or`` and parentheses over comparisons, e.g.
  ``"rms_z1_late[theta2] > 1e-4 or peak_tau[theta1] > 60"``. `parse_failure`
  reads either (a single comparison gives the `FailureSpec` of today)::

      expression := term ("or" term)*
      term       := factor ("and" factor)*
      factor     := comparison | "(" expression ")"

  ``and`` binds tighter than ``or``; the keywords are case-insensitive.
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

    @property
    def comparisons(self) -> tuple[FailureSpec, ...]:
        """The comparisons of the spec: itself."""
        return (self,)

    def fold(self, leaf, all_of, any_of):
        """``leaf(self)``: a comparison is a leaf of `FailureExpr.fold`."""
        return leaf(self)

    def label(self, channels: Channels = None) -> str:
        """``"<metric>"`` or ``"<metric>[<channel name>]"`` (the index where the names are not given)."""
        if self.channel is None:
            return self.metric
        ch = channels[self.channel] if isinstance(self.channel, int) and channels is not None else self.channel
        return f"{self.metric}[{ch}]"


KEYWORDS = ("and", "or")


@dataclasses.dataclass(frozen=True)
class FailureExpr:
    """``and`` / ``or`` of failure conditions: a sample fails when all (``and``) or any (``or``) of
    `terms` say it fails. terms: two or more, each a `FailureSpec` or a `FailureExpr` of the other op.

    Whatever the expression, a diverged or non-finite sample fails, and a comparison whose metric is
    not finite counts as failing (as for a single `FailureSpec`).
    """

    op: str  # "and" | "or"
    terms: tuple[FailureSpec | FailureExpr, ...]

    def __post_init__(self):
        if self.op not in KEYWORDS:
            raise ValueError(f"failure expression: op must be one of {', '.join(KEYWORDS)}, got {self.op!r}")
        if len(self.terms) < 2:
            raise ValueError(f"failure expression: {self.op!r} needs two or more terms, got {len(self.terms)}")
        object.__setattr__(self, "terms", tuple(self.terms))

    @property
    def text(self) -> str:
        return f" {self.op} ".join(t.text if isinstance(t, FailureSpec) else f"({t.text})" for t in self.terms)

    def __str__(self) -> str:
        return self.text

    @property
    def comparisons(self) -> tuple[FailureSpec, ...]:
        """Every comparison, left to right."""
        return tuple(c for t in self.terms for c in t.comparisons)

    def fold(self, leaf, all_of, any_of):
        """The expression evaluated bottom-up: ``leaf(comparison)`` at every comparison, ``all_of([values])``
        at an ``and``, ``any_of([values])`` at an ``or`` (masks: logical and / or; the failure surrogate:
        min / max)."""
        values = [t.fold(leaf, all_of, any_of) for t in self.terms]
        return all_of(values) if self.op == "and" else any_of(values)

    def resolve(self, channels: Channels, n_channels: int | None = None) -> FailureExpr:
        """The same expression with every channel an index checked against the channels."""
        return FailureExpr(self.op, tuple(t.resolve(channels, n_channels) for t in self.terms))


Failure = FailureSpec | FailureExpr
_KEYWORD_RE = re.compile(r"(and|or)(?![\w.])", re.IGNORECASE)


def _tokens(text: str) -> list[tuple[str, str, int]]:
    """(kind, text, position): kind "(" ")" "and" "or" or "cmp" (the text between them, stripped)."""
    out: list[tuple[str, str, int]] = []
    start, depth = None, 0

    def flush(end):
        nonlocal start
        if start is not None:
            out.append(("cmp", text[start:end].strip(), start))
            start = None

    i = 0
    while i < len(text):
        c = text[i]
        if depth == 0 and c in "()":
            flush(i)
            out.append((c, c, i))
            i += 1
            continue
        m = _KEYWORD_RE.match(text, i) if depth == 0 else None
        if m and (i == 0 or not (text[i - 1].isalnum() or text[i - 1] in "_.")):
            flush(i)
            out.append((m[1].lower(), m[1], i))
            i = m.end()
            continue
        depth += (c == "[") - (c == "]" and depth > 0)
        if start is None and not c.isspace():
            start = i
        i += 1
    flush(len(text))
    return out


def _join(op: str, terms: list) -> Failure:
    if len(terms) == 1:
        return terms[0]
    flat = [x for t in terms for x in (t.terms if isinstance(t, FailureExpr) and t.op == op else (t,))]
    return FailureExpr(op, tuple(flat))


def _without_prefix(message: str, *shown: str) -> str:
    for s in shown:
        prefix = f"failure spec {s!r}: "
        if message.startswith(prefix):
            return message[len(prefix) :]
    return message


class _Parser:
    """Recursive descent over `_tokens`; errors name the spec text and the position."""

    def __init__(self, text: str, tokens, channels: Channels):
        self.text, self.tokens, self.channels, self.i = text, tokens, channels, 0

    def error(self, what: str, at: int):
        before = self.text[:at].strip()
        where = f"position {at}" + (f", after {before!r}" if before else "")
        raise ValueError(f"failure spec {self.text!r}: {what} at {where}")

    def peek(self):
        return self.tokens[self.i] if self.i < len(self.tokens) else None

    def parse(self) -> Failure:
        out = self.expression()
        tok = self.peek()
        if tok is not None:
            self.error(f"expected 'and', 'or' or the end, got {tok[1]!r}", tok[2])
        return out

    def expression(self) -> Failure:
        terms = [self.term()]
        while (tok := self.peek()) is not None and tok[0] == "or":
            self.i += 1
            terms.append(self.term())
        return _join("or", terms)

    def term(self) -> Failure:
        terms = [self.factor()]
        while (tok := self.peek()) is not None and tok[0] == "and":
            self.i += 1
            terms.append(self.factor())
        return _join("and", terms)

    def factor(self) -> Failure:
        tok = self.peek()
        if tok is None:
            self.error("expected a comparison or '(', got the end", len(self.text.rstrip()))
        kind, piece, at = tok
        if kind == "cmp":
            self.i += 1
            return self.comparison(piece, at)
        if kind == "(":
            self.i += 1
            out = self.expression()
            close = self.peek()
            if close is None or close[0] != ")":
                got = "the end" if close is None else repr(close[1])
                self.error(
                    f"expected ')' to close the '(' at position {at}, got {got}",
                    len(self.text.rstrip()) if close is None else close[2],
                )
            self.i += 1
            return out
        self.error(f"expected a comparison or '(', got {piece!r}", at)

    def comparison(self, piece: str, at: int) -> FailureSpec:
        shown = [piece]
        try:
            spec = FailureSpec.parse(piece)
            shown.append(spec.text)
            return spec.resolve(self.channels) if self.channels is not None else spec
        except ValueError as e:
            inner = _without_prefix(str(e), *shown)
            raise ValueError(f"failure spec {self.text!r}: comparison {piece!r} at position {at}: {inner}") from None


def parse_failure(text: str | Failure, channels: Channels = None) -> Failure:
    """Parse a failure spec: one comparison (a `FailureSpec`, exactly as `FailureSpec.parse`) or ``and`` /
    ``or`` / parentheses over comparisons (a `FailureExpr`); see the module docstring for the grammar.

    With `channels` given, channel names are checked (and turned into indices) now.
    """
    if isinstance(text, (FailureSpec, FailureExpr)):
        return text.resolve(channels) if channels is not None else text
    s = str(text)
    tokens = _tokens(s)
    if all(kind == "cmp" for kind, _, _ in tokens):  # one comparison (or none): today's parser and messages
        return FailureSpec.parse(s, channels)
    return _Parser(s, tokens, channels).parse()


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
