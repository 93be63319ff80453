"""Requirements over time: bounded signal temporal logic (STL) on the recorded signals of one rollout.

A requirement (``mc.requirement``) reads like the papers', for example::

    G[1,10](abs(z1[theta2]) < 1e-3) and F[0,2](G[0,1](base_error < 0.05))

Grammar (keywords case-sensitive as written; times in seconds)::

    formula   := implies
    implies   := or ("->" implies)?                 a -> b  is  (not a) or b
    or        := and ("or" and)*
    and       := until ("and" until)*
    until     := unary ("U" interval until)?        U binds looser than not, G, F
    unary     := "not" unary | ("G" | "F") interval unary | "(" formula ")" | predicate
    interval  := "[" number "," number "]"          0 ≤ a ≤ b, both multiples of dt
    predicate := term op number                     op: < <= > >=
    term      := signal ("[" channel "]")? | "abs(" term ")"

``always`` / ``eventually`` / ``until`` are accepted for G / F / U. Signals (`SIGNALS`): q, qd (q̇),
z1 (q − q_d), tau, tau_cmd, d_hat, s, obs_error (d_lumped − d̂), and base_error (|(x, y) − (x_d, y_d)|,
models with a pose); a channel is a name or an index. A per-channel signal written without a channel means
*every* channel: the predicate's robustness is the minimum over the channels (``abs(z1) < c`` is c − max_k |z1_k|).

Robustness (Donzé & Maler 2010, discrete time at the rollout's dt, signals sampled at t_i = i·dt):
``x < c``, ``x <= c``: c − x; ``x > c``, ``x >= c``: x − c; not: −ρ; and / or: min / max;
G[a,b] φ at t: min over t' ∈ [t+a, t+b] of ρ(φ, t'); F[a,b]: the max;
φ U[a,b] ψ at t: max over t' ∈ [t+a, t+b] of min(ρ(ψ, t'), min over t'' ∈ [t, t') of ρ(φ, t''))
(φ on the half-open [t, t'), as discrete-time LTL and RTAMT). The requirement's robustness is ρ at t = 0:
negative exactly where the requirement is violated.

Only bounded operators are monitored: the whole formula must be decided inside the horizon
(`Requirement.horizon` ≤ the last sample's time), which `check_horizon` refuses otherwise. Parsing is pure
Python (config validation uses it without NumPy or JAX); the online monitor is `mmjax.core.monitor`.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Sequence

# signal -> (unit kind, meaning, per channel); the unit kinds of `mmjax.domain.catalog`
SIGNALS: dict[str, tuple[str, str, bool]] = {
    "q": ("q", "joint positions", True),
    "qd": ("qd", "joint velocities q̇", True),
    "z1": ("q", "tracking error q − q_d", True),
    "tau": ("tau", "applied control input (after saturation)", True),
    "tau_cmd": ("tau", "commanded control input (before saturation)", True),
    "d_hat": ("tau", "disturbance estimate d̂", True),
    "s": ("qd", "sliding variable", True),
    "obs_error": ("tau", "observer error d_lumped − d̂ (what the observer should see, less its estimate)", True),
    "base_error": ("m", "base position error |(x, y) − (x_d, y_d)| (models with a pose)", False),
}
POSE_SIGNALS = frozenset({"base_error"})
COMPARISONS = ("<", "<=", ">", ">=")
_TEMPORAL = {"G": "G", "always": "G", "F": "F", "eventually": "F"}
_UNTIL = ("U", "until")
_KEYWORDS = {"and", "or", "not", "abs", "U", "until", *_TEMPORAL}


# ----------------------------------------------------------------------------- formulas
@dataclasses.dataclass(frozen=True)
class Predicate:
    """``term op threshold``: signal, channel (None: every channel; int after `resolve`), absolute value."""

    signal: str
    op: str
    threshold: float
    channel: int | str | None = None
    absolute: bool = False

    @property
    def text(self) -> str:
        ch = "" if self.channel is None else f"[{self.channel}]"
        term = f"{self.signal}{ch}"
        return f"{'abs(' + term + ')' if self.absolute else term} {self.op} {self.threshold:g}"


@dataclasses.dataclass(frozen=True)
class Not:
    child: Formula

    @property
    def text(self) -> str:
        return f"not {_wrap(self.child)}"


@dataclasses.dataclass(frozen=True)
class And:
    children: tuple[Formula, ...]

    @property
    def text(self) -> str:
        return " and ".join(_wrap(c) for c in self.children)


@dataclasses.dataclass(frozen=True)
class Or:
    children: tuple[Formula, ...]

    @property
    def text(self) -> str:
        return " or ".join(_wrap(c) for c in self.children)


@dataclasses.dataclass(frozen=True)
class Always:
    """G[a,b] child; a, b in seconds."""

    a: float
    b: float
    child: Formula

    @property
    def text(self) -> str:
        return f"G[{self.a:g},{self.b:g}]({self.child.text})"


@dataclasses.dataclass(frozen=True)
class Eventually:
    """F[a,b] child; a, b in seconds."""

    a: float
    b: float
    child: Formula

    @property
    def text(self) -> str:
        return f"F[{self.a:g},{self.b:g}]({self.child.text})"


@dataclasses.dataclass(frozen=True)
class Until:
    """left U[a,b] right; a, b in seconds."""

    a: float
    b: float
    left: Formula
    right: Formula

    @property
    def text(self) -> str:
        return f"{_wrap(self.left)} U[{self.a:g},{self.b:g}] {_wrap(self.right)}"


Formula = Predicate | Not | And | Or | Always | Eventually | Until


def _wrap(f: Formula) -> str:
    return f.text if isinstance(f, (Predicate, Always, Eventually, Not)) else f"({f.text})"


def children(f: Formula) -> tuple[Formula, ...]:
    """The direct subformulas of f."""
    if isinstance(f, Predicate):
        return ()
    if isinstance(f, (Not, Always, Eventually)):
        return (f.child,)
    if isinstance(f, Until):
        return (f.left, f.right)
    return f.children


def predicates(f: Formula) -> tuple[Predicate, ...]:
    """Every predicate of f, left to right."""
    return (f,) if isinstance(f, Predicate) else tuple(p for c in children(f) for p in predicates(c))


def formula_horizon(f: Formula) -> float:
    """How far past t the robustness at t looks (s): b of the temporal operators, summed along the deepest path."""
    if isinstance(f, Predicate):
        return 0.0
    own = f.b if isinstance(f, (Always, Eventually, Until)) else 0.0
    return own + max(formula_horizon(c) for c in children(f))


def step_count(seconds: float, dt: float, text: str, what: str) -> int:
    """seconds / dt as a whole number of steps; ValueError naming the requirement if it is not one."""
    n = round(seconds / dt)
    if abs(n * dt - seconds) > 1e-9 * max(1.0, abs(seconds)):
        raise ValueError(
            f"requirement {text!r}: {what} {seconds:g} s is not a multiple of the step dt = {dt:g} s "
            f"(the monitor samples at dt)"
        )
    return n


@dataclasses.dataclass(frozen=True)
class Requirement:
    """A parsed requirement: its text as written and the formula (channels as indices once resolved)."""

    text: str
    formula: Formula

    def __str__(self) -> str:
        return self.text

    @property
    def horizon(self) -> float:
        """The time (s) of the last sample the robustness at t = 0 reads."""
        return formula_horizon(self.formula)

    @property
    def signals(self) -> tuple[str, ...]:
        """The signals the requirement reads, sorted."""
        return tuple(sorted({p.signal for p in predicates(self.formula)}))

    def check_horizon(self, dt: float, n_steps: int):
        """ValueError unless every bound is a multiple of dt and the formula is decided by the last sample
        (step n_steps − 1): a window past the horizon cannot be decided inside the rollout."""
        for f in _walk(self.formula):
            if isinstance(f, (Always, Eventually, Until)):
                step_count(f.a, dt, self.text, "bound")
                step_count(f.b, dt, self.text, "bound")
        steps = step_count(self.horizon, dt, self.text, "horizon")
        if steps > n_steps - 1:
            raise ValueError(
                f"requirement {self.text!r}: its windows reach t = {self.horizon:g} s, past the last sample at "
                f"{(n_steps - 1) * dt:g} s (horizon − dt): the monitor cannot decide it inside the rollout; "
                f"shorten the windows or lengthen simulation.horizon"
            )


def _walk(f: Formula):
    yield f
    for c in children(f):
        yield from _walk(c)


# ----------------------------------------------------------------------------- parser
_TOKEN_RE = re.compile(
    r"\s*(?:(?P<num>[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?inf\b)"
    r"|(?P<name>[A-Za-z_]\w*)|(?P<op>->|<=|>=|<|>|==|!=|=)|(?P<punct>[()\[\],])|(?P<bad>\S))"
)


def _tokenize(text: str) -> list[tuple[str, str, int]]:
    """(kind, text, column 0-based): kind num, name, op, one of ( ) [ ] , or end."""
    out, pos = [], 0
    while pos < len(text):
        m = _TOKEN_RE.match(text, pos)
        if m is None or m.end() == pos:  # only trailing blanks are left
            break
        kind = m.lastgroup
        tok, at = m[kind], m.start(kind)
        if kind == "bad":
            raise ValueError(f"requirement {text!r}: unexpected character {tok!r} at column {at + 1}")
        out.append((tok if kind == "punct" else kind, tok, at))
        pos = m.end()
    out.append(("end", "", len(text.rstrip())))
    return out


class _Parser:
    """Recursive descent over `_tokenize`; every error names the column (1-based) and what was expected."""

    def __init__(self, text: str, channels: Sequence[str] | None, has_pose: bool | None):
        self.text, self.channels, self.has_pose = text, channels, has_pose
        self.toks, self.i = _tokenize(text), 0

    def error(self, what: str, tok=None, why: str = ""):
        kind, piece, at = tok or self.peek()
        got = "the end" if kind == "end" else repr(piece)
        why = f": {why}" if why else ""
        raise ValueError(f"requirement {self.text!r}: expected {what} at column {at + 1}, got {got}{why}")

    def peek(self):
        return self.toks[self.i]

    def take(self, kind: str, what: str):
        tok = self.peek()
        if tok[0] != kind:
            self.error(what)
        self.i += 1
        return tok

    def is_name(self, *names) -> bool:
        kind, piece, _ = self.peek()
        return kind == "name" and piece in names

    def parse(self) -> Formula:
        if self.peek()[0] == "end":
            self.error("a formula")
        f = self.implies()
        if self.peek()[0] != "end":
            self.error("'and', 'or', '->', 'U[a,b]' or the end")
        return f

    def implies(self) -> Formula:
        left = self.disjunction()
        if self.peek()[:2] == ("op", "->"):
            self.i += 1
            return Or((Not(left), self.implies()))
        return left

    def disjunction(self) -> Formula:
        terms = [self.conjunction()]
        while self.is_name("or"):
            self.i += 1
            terms.append(self.conjunction())
        return terms[0] if len(terms) == 1 else Or(tuple(terms))

    def conjunction(self) -> Formula:
        terms = [self.until()]
        while self.is_name("and"):
            self.i += 1
            terms.append(self.until())
        return terms[0] if len(terms) == 1 else And(tuple(terms))

    def until(self) -> Formula:
        left = self.unary()
        if self.is_name(*_UNTIL):
            tok = self.peek()
            self.i += 1
            a, b = self.interval(tok)
            return Until(a, b, left, self.until())
        return left

    def unary(self) -> Formula:
        kind, piece, _ = tok = self.peek()
        if kind == "name" and piece == "not":
            self.i += 1
            return Not(self.unary())
        if kind == "name" and piece in _TEMPORAL:
            self.i += 1
            a, b = self.interval(tok)
            op = Always if _TEMPORAL[piece] == "G" else Eventually
            return op(a, b, self.unary())
        if kind == "(":
            self.i += 1
            f = self.implies()
            if self.peek()[0] != ")":
                self.error(f"')' (for the '(' at column {tok[2] + 1})")
            self.i += 1
            return f
        return self.predicate()

    def interval(self, op_tok) -> tuple[float, float]:
        name = op_tok[1]
        if self.peek()[0] != "[":
            self.error(
                f"'[a,b]' after {name!r}",
                why="an unbounded operator cannot be decided inside a finite rollout; the monitor takes "
                "bounded ones only (0 ≤ a ≤ b in seconds, within the horizon)",
            )
        self.i += 1
        a = self.number("the window's start a (s)")
        self.take(",", "',' between the window's bounds")
        b = self.number("the window's end b (s)")
        self.take("]", "']' to close the window")
        if not (math.isfinite(a) and math.isfinite(b)):
            raise ValueError(
                f"requirement {self.text!r}: window [{a:g},{b:g}] of {name!r} at column {op_tok[2] + 1} is "
                f"unbounded: the monitor decides bounded windows only (finite a ≤ b)"
            )
        if not 0 <= a <= b:
            raise ValueError(
                f"requirement {self.text!r}: window [{a:g},{b:g}] of {name!r} at column {op_tok[2] + 1}: "
                f"expected 0 ≤ a ≤ b (s)"
            )
        return a, b

    def number(self, what: str) -> float:
        kind, piece, _ = self.peek()
        if kind != "num":
            self.error(f"a number ({what})")
        self.i += 1
        return float(piece)

    def predicate(self) -> Predicate:
        start = self.peek()
        signal, channel, absolute = self.term()
        kind, op, at = self.peek()
        if kind != "op" or op not in COMPARISONS:
            self.error(f"a comparison ({' '.join(COMPARISONS)}) after {self.text[start[2] : at].strip()!r}")
        self.i += 1
        thr = self.number("the threshold")
        if not math.isfinite(thr):
            self.error("a finite threshold", self.toks[self.i - 1])
        return Predicate(signal, op, thr, channel, absolute)

    def term(self):
        kind, piece, at = tok = self.peek()
        if kind == "name" and piece == "abs":
            self.i += 1
            self.take("(", "'(' after 'abs'")
            signal, channel, _ = self.term()
            self.take(")", "')' to close 'abs('")
            return signal, channel, True
        if kind != "name" or piece in _KEYWORDS:
            self.error(f"a signal ({', '.join(SIGNALS)}), 'abs(', 'not', 'G[a,b]', 'F[a,b]' or '('")
        if piece not in SIGNALS:
            self.error(f"a signal: one of {', '.join(SIGNALS)}", tok)
        if piece in POSE_SIGNALS and self.has_pose is False:
            raise ValueError(f"requirement {self.text!r}: {piece!r} at column {at + 1} needs a model with a pose")
        self.i += 1
        channel = None
        if self.peek()[0] == "[":
            lb = self.peek()
            self.i += 1
            if not SIGNALS[piece][2]:
                self.error(f"a comparison: {piece!r} is one value per sample and takes no [channel]", lb)
            channel = self.channel()
            self.take("]", "']' after the channel")
        return piece, channel, False

    def channel(self) -> int | str:
        kind, piece, _ = tok = self.peek()
        names = None if self.channels is None else [str(c) for c in self.channels]
        allowed = "a channel name or index"
        if names is not None:
            allowed = f"a channel: {', '.join(names)} or 0..{len(names) - 1}"
        if kind == "num" and re.fullmatch(r"\d+", piece):
            idx = int(piece)
            if names is not None and idx >= len(names):
                self.error(allowed, tok)
        elif kind == "name":
            if names is None:
                self.i += 1
                return piece
            if piece not in names:
                self.error(allowed, tok)
            idx = names.index(piece)
        else:
            self.error(allowed, tok)
        self.i += 1
        return idx


def parse_requirement(
    text: str | Requirement, channels: Sequence[str] | None = None, has_pose: bool | None = None
) -> Requirement:
    """Parse a requirement (see the module docstring for the grammar).

    channels: the model's channel names: names are checked and turned into indices now (None: kept as
    written). has_pose: False refuses base_error (None: not checked). ValueError naming the column otherwise.
    """
    if isinstance(text, Requirement):
        text = text.text
    s = str(text)
    return Requirement(s, _Parser(s, channels, has_pose).parse())
