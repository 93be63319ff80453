"""Sequential answers about a failure probability: "is P(failure) below `bound`?", and "is P(failure) known
closely enough?", checked after each batch of samples, stopping as soon as the answer is known.

A test is a pair of boundaries on the failure count k at each look (the sample count n at a batch's end):

    decide "P < bound"  where k ≤ accept(n),     "P ≥ bound"  where k ≥ reject(n),     else draw the next batch

and "undecided at max_rollouts" when the last look decides neither. Error probabilities, with
α = β = 1 − confidence unless set:

- α: deciding "P ≥ bound" when P is small (a false alarm);
- β: deciding "P < bound" when P is large (a missed failure: what the confidence of a claim "P < bound" is).

`Sprt`: Wald's sequential probability ratio test (Wald 1945) of p0 = bound·(1 − δ) against p1 = bound·(1 + δ)
(δ: the relative indifference region), on the log-likelihood ratio of k failures in n samples

    LLR(k, n) = k ln(p1/p0) + (n − k) ln((1 − p1)/(1 − p0)),

"P ≥ bound" where LLR ≥ ln((1 − β)/α), "P < bound" where LLR ≤ ln(β/(1 − α)). Wald's inequality bounds its
errors by α/(1 − β) at every p ≤ p0 and β/(1 − α) at every p ≥ p1, also when it looks only at batch ends and is cut
off at max_rollouts (a decision is made only where the ratio has crossed its boundary). Inside (p0, p1) either
answer may come: that is the price of stopping early, and why δ is stated with every decision.

`SequentialClopperPearson`: no indifference region. At each of the K looks (K = ⌈max_rollouts / batch⌉, fixed
before the run) the one-sided Clopper–Pearson bounds at levels β/K (upper) and α/K (lower), Bonferroni over the
looks (a union bound: valid under optional stopping at any of them): "P < bound" where the upper bound is below
`bound`, "P ≥ bound" where the lower bound is at or above it. Its errors are at most β at every p ≥ bound and α
at every p < bound; it never stops inside a small neighbourhood of the bound, and pays for the looks with about
ln K / ln(1/β) more samples than a fixed-size test.

A fixed-size one-sided Clopper–Pearson test at confidence c = 1 − β decides "P < bound" from n samples with k
failures where the upper bound B⁻¹(c; k + 1, n − k) < bound (B⁻¹: the Beta quantile); with no failure that is
1 − (1 − c)^{1/n} < bound, i.e. n > ln(1 − c) / ln(1 − bound): `fixed_size_n` (4,603 for 1e-3 at 99 %).

`precise_enough`: the stopping rule of a Monte Carlo run (``mc.half_width``, ``mc.target_cov``): the Clopper–
Pearson interval's half-width, or the estimate's coefficient of variation √((1 − p̂)/(n p̂)), below a target.

Every bound is `mmjax.analysis.failure.clopper_pearson` (a one-sided bound at level γ is the two-sided
interval's end at confidence 1 − 2γ). Pure NumPy / SciPy.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
from scipy import stats as _sps

from mmjax.analysis.failure import clopper_pearson
from mmjax.domain.choices import SequentialMethod, values

BELOW, ABOVE, UNDECIDED = "P < bound", "P ≥ bound", "undecided at max_rollouts"
DECISIONS = {-1: BELOW, 1: ABOVE, 0: UNDECIDED}  # decision code -> text
METHODS = values(SequentialMethod)


def upper_bound(k: int, n: int, level: float) -> float:
    """One-sided Clopper–Pearson upper bound of k failures in n samples at error `level` (P(p > bound) ≤ level)."""
    return clopper_pearson(k, n, 1 - 2 * level)[1]


def lower_bound(k: int, n: int, level: float) -> float:
    """One-sided Clopper–Pearson lower bound of k failures in n samples at error `level`."""
    return clopper_pearson(k, n, 1 - 2 * level)[0]


def check_test(bound: float, alpha: float, beta: float, indifference: float | None = None) -> None:
    """ValueError naming the argument if a test's bound, error levels or indifference are out of range."""
    if not 0 < bound < 1:
        raise ValueError(f"bound: must be in (0, 1), got {bound}")
    for name, v in (("alpha", alpha), ("beta", beta)):
        if not 0 < v < 0.5:
            raise ValueError(f"{name}: must be in (0, 0.5), got {v}")
    if indifference is not None:
        if not 0 < indifference < 1:
            raise ValueError(f"indifference: must be in (0, 1), got {indifference}")
        if bound * (1 + indifference) >= 1:
            p1 = bound * (1 + indifference)
            raise ValueError(f"indifference: p1 = bound·(1 + {indifference}) = {p1} must be below 1")


@dataclasses.dataclass(frozen=True)
class Sprt:
    """Wald's SPRT of p0 = bound·(1 − indifference) against p1 = bound·(1 + indifference) (see the module)."""

    bound: float
    alpha: float
    beta: float
    indifference: float = 0.5

    def __post_init__(self):
        check_test(self.bound, self.alpha, self.beta, self.indifference)

    method = "sprt"
    statistic_name = "log-likelihood ratio ln(L(p1)/L(p0))"

    @property
    def p0(self) -> float:
        return self.bound * (1 - self.indifference)

    @property
    def p1(self) -> float:
        return self.bound * (1 + self.indifference)

    @property
    def log_a(self) -> float:
        """The upper boundary of the LLR, ln((1 − β)/α): "P ≥ bound" at or above it."""
        return math.log((1 - self.beta) / self.alpha)

    @property
    def log_b(self) -> float:
        """The lower boundary of the LLR, ln(β/(1 − α)): "P < bound" at or below it."""
        return math.log(self.beta / (1 - self.alpha))

    def _slopes(self) -> tuple[float, float]:
        """(a, c): LLR = k·a + n·c, a = ln(p1/p0) − ln((1 − p1)/(1 − p0)) > 0, c = ln((1 − p1)/(1 − p0)) < 0."""
        c = math.log1p(-self.p1) - math.log1p(-self.p0)
        return math.log(self.p1 / self.p0) - c, c

    def statistic(self, k, n) -> np.ndarray:
        """LLR(k, n) (any shapes that broadcast)."""
        a, c = self._slopes()
        return np.asarray(k, float) * a + np.asarray(n, float) * c

    def boundaries(self, n: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """(accept, reject) int arrays at the looks `n`: "P < bound" where k ≤ accept (−1: not yet possible),
        "P ≥ bound" where k ≥ reject (> n: not possible)."""
        a, c = self._slopes()
        n = np.asarray(n, float)
        accept = np.floor((self.log_b - n * c) / a)
        reject = np.ceil((self.log_a - n * c) / a)
        return np.maximum(accept, -1).astype(np.int64), np.minimum(reject, n + 1).astype(np.int64)


@dataclasses.dataclass(frozen=True)
class SequentialClopperPearson:
    """Clopper–Pearson bounds at levels β/looks and α/looks at each of `looks` looks (see the module)."""

    bound: float
    alpha: float
    beta: float
    looks: int

    def __post_init__(self):
        check_test(self.bound, self.alpha, self.beta)
        if not (isinstance(self.looks, int | np.integer) and self.looks >= 1):
            raise ValueError(f"looks: must be a positive integer, got {self.looks!r}")

    method = "clopper-pearson"
    statistic_name = "one-sided Clopper–Pearson upper bound at level β/looks"

    def statistic(self, k, n) -> np.ndarray:
        """The upper bound at level β/looks of each (k, n)."""
        k, n = np.broadcast_arrays(np.asarray(k), np.asarray(n))
        level = self.beta / self.looks
        values = [upper_bound(int(a), int(b), level) for a, b in zip(k.ravel(), n.ravel(), strict=True)]
        return np.array(values).reshape(k.shape)

    def boundaries(self, n: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """(accept, reject) as `Sprt.boundaries`: the largest k whose upper bound (level γ = β/looks) is below the
        bound, the smallest k whose lower bound (level α/looks) is at or above it. By the duality of the
        Clopper–Pearson bounds with the binomial tails at p = bound (the upper bound of k is below it exactly
        where P(X ≤ k) < γ, the lower bound at or above it where P(X ≥ k) ≤ γ), from the binomial quantiles,
        without a root search (the tests check them against `upper_bound` / `lower_bound`)."""
        n = np.asarray(n, np.int64)
        accept = _sps.binom.ppf(self.beta / self.looks, n, self.bound) - 1
        reject = _sps.binom.isf(self.alpha / self.looks, n, self.bound) + 1
        return accept.astype(np.int64), np.minimum(reject, n + 1).astype(np.int64)


SequentialTest = Sprt | SequentialClopperPearson


def make_test(
    method: str,
    bound: float,
    confidence: float,
    indifference: float = 0.5,
    looks: int = 1,
    alpha: float | None = None,
    beta: float | None = None,
) -> SequentialTest:
    """The test `method` ("sprt" or "clopper-pearson") of "P < bound" with α = β = 1 − confidence unless given."""
    if not 0.5 < confidence < 1:
        raise ValueError(f"confidence: must be in (0.5, 1), got {confidence}")
    alpha = 1 - confidence if alpha is None else alpha
    beta = 1 - confidence if beta is None else beta
    if method == "sprt":
        return Sprt(bound, alpha, beta, indifference)
    if method == "clopper-pearson":
        return SequentialClopperPearson(bound, alpha, beta, looks)
    raise ValueError(f"method: {method!r} is not allowed; allowed: {list(METHODS)}")


@dataclasses.dataclass(frozen=True)
class Path:
    """A test run over looks: cumulative n and k at each look, its boundaries there, the decision code
    (−1 "P < bound", +1 "P ≥ bound", 0 undecided: `DECISIONS`) and the look it stopped at (the last if undecided)."""

    n: np.ndarray
    k: np.ndarray
    accept: np.ndarray
    reject: np.ndarray
    decision: int
    stop: int

    @property
    def text(self) -> str:
        return DECISIONS[self.decision]

    @property
    def n_used(self) -> int:
        return int(self.n[self.stop])

    @property
    def k_used(self) -> int:
        return int(self.k[self.stop])


def decide(test: SequentialTest, n, k) -> tuple[np.ndarray, np.ndarray]:
    """The decisions of many runs at once: `n` (L,) cumulative samples at the looks, `k` (..., L) cumulative
    failures of each run; returns (decision (...,) codes of `DECISIONS`, stop (...,) look index: the first look
    that decides, the last look where none does)."""
    accept, reject = test.boundaries(n)
    k = np.asarray(k)
    below, above = k <= accept, k >= reject
    decided = below | above
    any_ = decided.any(axis=-1)
    stop = np.where(any_, decided.argmax(axis=-1), k.shape[-1] - 1)
    at = lambda x: np.take_along_axis(x, stop[..., None], axis=-1)[..., 0]  # noqa: E731
    decision = np.where(at(below), -1, np.where(at(above), 1, 0))
    return decision.astype(np.int64), stop.astype(np.int64)


@dataclasses.dataclass
class Monitor:
    """A test fed batch by batch: `add(n_batch, k_batch)` after each batch returns whether it has decided;
    `path()` the looks so far. `boundaries` are computed look by look (the Clopper–Pearson ones by bisection)."""

    test: SequentialTest
    n: list = dataclasses.field(default_factory=list)
    k: list = dataclasses.field(default_factory=list)
    accept: list = dataclasses.field(default_factory=list)
    reject: list = dataclasses.field(default_factory=list)
    decision: int = 0

    def add(self, n_batch: int, k_batch: int) -> bool:
        if self.decision:
            raise ValueError("Monitor.add: the test has decided already")
        n = (self.n[-1] if self.n else 0) + int(n_batch)
        k = (self.k[-1] if self.k else 0) + int(k_batch)
        a, r = (int(x[0]) for x in self.test.boundaries([n]))
        self.n.append(n), self.k.append(k), self.accept.append(a), self.reject.append(r)
        self.decision = -1 if k <= a else (1 if k >= r else 0)
        return self.decision != 0

    def path(self) -> Path:
        arr = lambda x: np.asarray(x, np.int64)  # noqa: E731
        return Path(arr(self.n), arr(self.k), arr(self.accept), arr(self.reject), self.decision, len(self.n) - 1)


def fixed_size_n(bound: float, confidence: float, rate: float = 0.0, limit: int = 10**12) -> int | None:
    """The sample count a fixed-size one-sided Clopper–Pearson test at `confidence` needs to decide, seeing
    failures at `rate`: for rate < bound the least n with upper bound of ⌊rate·n⌋ failures below `bound`
    (rate 0: ⌊ln(1 − c)/ln(1 − bound)⌋ + 1, closed form), for rate > bound the least n whose lower bound of
    ⌊rate·n⌋ failures is at or above it (found by bisection on n); None at rate = bound or beyond `limit`."""
    if not 0 < bound < 1:
        raise ValueError(f"bound: must be in (0, 1), got {bound}")
    if not 0.5 < confidence < 1:
        raise ValueError(f"confidence: must be in (0.5, 1), got {confidence}")
    if rate == 0:
        return math.floor(math.log(1 - confidence) / math.log1p(-bound)) + 1
    if rate == bound or not 0 <= rate <= 1:
        return None
    level = 1 - confidence
    if rate < bound:
        ok = lambda m: upper_bound(math.floor(rate * m), m, level) < bound  # noqa: E731
    else:
        ok = lambda m: lower_bound(math.floor(rate * m), m, level) >= bound  # noqa: E731
    hi = 1
    while not ok(hi):
        hi *= 2
        if hi > limit:
            return None
    lo = hi // 2  # ok(hi); not ok(lo) unless lo = 0
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return hi


def precise_enough(
    k: int, n: int, confidence: float, half_width: float | None = None, target_cov: float | None = None
) -> bool:
    """Whether k failures in n samples pin P(failure) down as asked: the two-sided Clopper–Pearson interval at
    `confidence` narrower than 2·half_width, and the coefficient of variation √((1 − p̂)/(n p̂)) of p̂ = k/n
    below target_cov (infinite while k = 0); each only where given, both where both are (False if neither)."""
    if half_width is None and target_cov is None or n <= 0:
        return False
    ok = True
    if half_width is not None:
        lo, hi = clopper_pearson(k, n, confidence)
        ok = (hi - lo) / 2 < half_width
    if target_cov is not None:
        ok = ok and cov(k, n) < target_cov
    return ok


def cov(k: int, n: int) -> float:
    """The coefficient of variation of p̂ = k/n, √((1 − p̂)/(n p̂)) (inf for k = 0)."""
    return math.inf if k == 0 else math.sqrt((1 - k / n) / k)
