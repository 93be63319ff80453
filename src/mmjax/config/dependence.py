"""Dependent inputs: ``[uncertainty.correlation]``, validated and resolved to a `Correlation` value.

``kind = "rank"`` (Spearman) or ``"gaussian"`` (Pearson of the normal scores), and either
``pairs = [["m1", "J1", 0.8], ...]`` (unlisted pairs 0) or ``names = [...]`` with a full symmetric
``matrix``. Resolved to ``{kind, names, matrix}``. Names: drawn scalars (a parameter whose dist is not
fixed, or ``payload``). The marginals themselves (beta, triangular, data, ...) are `mmjax.config.marginals`.

`copula_matrix` turns the requested matrix into the Gaussian copula's: for ``rank``, ρ = 2 sin(π ρ_s / 6)
between continuous marginals (exact for a Gaussian copula); a ``data`` marginal has ties, and its rank
correlation (Spearman's ρ with mid-ranks, the population value a large sample's `scipy.stats.spearmanr`
tends to) is smaller at the same ρ, so there ρ is the root of the exact discrete formula
(`rank_correlation`), and a ρ_s above what the ties allow is refused. ``gaussian``: as given. The
copula's matrix must be positive definite (the error gives its smallest eigenvalue). NumPy only.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping, Sequence
from statistics import NormalDist

import numpy as np

from mmjax.config.marginals import Marginal, Range
from mmjax.config.schema import NONE, STR, STRLIST, ConfigError, Key, check_value

CORRELATION_KINDS = ("rank", "gaussian")
# [uncertainty.correlation]: key -> Key(kind, default, choices, unit, meaning); pairs or names + matrix
CORRELATION_KEYS: dict[str, Key] = {
    "kind": Key(STR, "rank", CORRELATION_KINDS, NONE, "rank: Spearman's ρ; gaussian: Pearson's of the normal scores"),
    "pairs": Key("list of [name, name, ρ]", None, None, NONE, "the correlated pairs (unlisted pairs: 0)"),
    "names": Key(STRLIST, None, None, NONE, "the correlated inputs, with matrix"),
    "matrix": Key("list of lists of floats", None, None, NONE, "their full correlation matrix"),
}


RANK_NODES = 64  # Gauss–Legendre nodes of `rank_correlation`'s integral over the copula parameter
RANK_MAX_PARAMETER = 1 - 1e-9  # the copula parameter |ρ| stays below this (the matrix must stay definite)


def _jumps(levels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(normal-score thresholds t_k, jumps J_k) of a discrete marginal's mid-distribution function of the score:
    G(z) = c_{k−1} + p_k / 2 on (t_{k−1}, t_k], t_k = Φ⁻¹(c_k), J_k = (p_k + p_{k+1}) / 2."""
    c = np.cumsum(levels)[:-1]
    return np.array([NormalDist().inv_cdf(float(x)) for x in c]), (levels[:-1] + levels[1:]) / 2


def rank_correlation(rho: float, a: np.ndarray | None, b: np.ndarray | None) -> float:
    """Spearman's ρ_s (mid-ranks, in population) of two inputs joined by a Gaussian copula of parameter `rho`;
    a, b: the `Marginal.ties` of their marginals (None: continuous, ρ_s = (6/π) asin(ρ/2)).

    ρ_s = Cov(G_a(Z_a), G_b(Z_b)) / (σ_a σ_b) with G the mid-distribution function of the normal score
    (Φ for a continuous marginal, a step function for data; σ² = (1 − Σ p_k³) / 12). By Price's theorem
    dCov/ds = E[G_a'(Z_a) G_b'(Z_b)] at copula parameter s, in closed form (G' = φ, or jumps at the
    thresholds), integrated over s = sin θ, θ ∈ [0, asin ρ], by `RANK_NODES`-point Gauss–Legendre."""
    if a is None and b is None:
        return 6 / math.pi * math.asin(rho / 2)
    if a is None:
        a, b = b, a
    ta, ja = _jumps(a)
    x, w = np.polynomial.legendre.leggauss(RANK_NODES)
    top = math.asin(float(np.clip(rho, -1.0, 1.0)))
    theta = top * (x + 1) / 2
    s, ds = np.sin(theta), np.cos(theta) * w * top / 2  # ds/dθ = cos θ
    s2 = s[:, None] ** 2
    if b is None:  # E[δ(Z_a − t) φ(Z_b)] = φ(t) E[φ(Z_b) | Z_a = t], Z_b | t ~ N(s t, 1 − s²)
        rate = (
            ja
            * np.exp(-(ta**2) / 2)
            / math.sqrt(2 * math.pi)
            * np.exp(-s2 * ta**2 / (2 * (2 - s2)))
            / np.sqrt(2 * math.pi * (2 - s2))
        )
        var_b = 1 / 12
    else:  # E[δ(Z_a − t) δ(Z_b − u)] = φ₂(t, u; s); times √(1 − s²) = cos θ, which ds already carries
        tb, jb = _jumps(b)
        t, u = ta[None, :, None], tb[None, None, :]
        s3, c3 = s[:, None, None], np.cos(theta)[:, None, None]
        dens = np.exp(-(t**2 - 2 * s3 * t * u + u**2) / (2 * c3**2)) / (2 * math.pi)
        rate = (ja[None, :, None] * jb[None, None, :] * dens).sum(axis=2)
        ds = w * top / 2  # the cos θ of ds cancels φ₂'s 1 / √(1 − s²)
        var_b = (1 - np.sum(b**3)) / 12
    cov = float(np.sum(rate.sum(axis=1) * ds))
    return cov / math.sqrt((1 - np.sum(a**3)) / 12 * var_b)


def rank_parameter(rho_s: float, a: np.ndarray | None, b: np.ndarray | None, key: str = "") -> float:
    """The Gaussian copula parameter whose `rank_correlation` is `rho_s` (bisection; 2 sin(π ρ_s / 6) when both
    marginals are continuous). ConfigError (naming `key`) when ties keep |ρ_s| out of reach."""
    if a is None and b is None:
        return 2 * math.sin(math.pi * rho_s / 6)
    reach = rank_correlation(math.copysign(RANK_MAX_PARAMETER, rho_s), a, b)
    if abs(rho_s) > abs(reach):
        raise ConfigError(
            f"{key}: a rank correlation of {rho_s:g} is out of reach with the ties of a 'data' "
            f"marginal (its repeated ranks): at most {abs(reach):.4f} in magnitude here"
        )
    lo, hi = (0.0, RANK_MAX_PARAMETER) if rho_s >= 0 else (-RANK_MAX_PARAMETER, 0.0)
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if rank_correlation(mid, a, b) < rho_s else (lo, mid)
    return (lo + hi) / 2


def copula_matrix(
    kind: str, matrix, marginals: Sequence[Marginal | None] = (), names: Sequence[str] = ()
) -> np.ndarray:
    """The Gaussian copula's correlation matrix (k, k) of a requested one: ``rank``: 2 sin(π ρ_s / 6), or where
    either input has ties (a ``data`` marginal; `marginals`: the `Marginal` per name, None or a `Range` for the
    payload) the parameter that gives ρ_s with them (`rank_parameter`; `names` for its error); ``gaussian``:
    as given."""
    m = np.asarray(matrix, np.float64)
    if kind != "rank":
        return m
    out = 2 * np.sin(math.pi * m / 6)  # 1 stays 1 on the diagonal
    levels = [None if s is None else s.ties for s in marginals]
    levels += [None] * (len(m) - len(levels))
    for i, j in zip(*np.triu_indices(len(m), 1), strict=True):
        if (levels[i] is not None or levels[j] is not None) and m[i, j]:
            pair = f" ({names[i]}, {names[j]})" if names else ""
            out[i, j] = out[j, i] = rank_parameter(
                float(m[i, j]), levels[i], levels[j], "uncertainty.correlation" + pair
            )
    return out


def draw_name(name: str) -> str:
    """The draw (results-file column) of a correlated input: ``payload`` or ``param_<name>``."""
    return "payload" if name == "payload" else f"param_{name}"


@dataclasses.dataclass(frozen=True, eq=False)
class Correlation:
    """A resolved ``[uncertainty.correlation]``: kind, names (k,), the requested matrix (k, k) and each name's
    marginal (the payload's `Range`); the copula's matrix and its Cholesky factor computed once."""

    kind: str
    names: tuple[str, ...]
    matrix: tuple[tuple[float, ...], ...]
    marginals: tuple[Marginal, ...]

    @classmethod
    def of(cls, resolved: Mapping, marginals: Mapping[str, Marginal], payload: Marginal | None) -> Correlation:
        """From ``{kind, names, matrix}`` and the drawn marginals {name: marginal} and payload."""
        names = tuple(resolved["names"])
        return cls(
            resolved["kind"],
            names,
            tuple(tuple(float(x) for x in r) for r in resolved["matrix"]),
            tuple(payload if n == "payload" else marginals[n] for n in names),
        )

    @functools.cached_property
    def copula(self) -> np.ndarray:
        """The Gaussian copula's matrix (k, k) (`copula_matrix`)."""
        return copula_matrix(self.kind, self.matrix, self.marginals, self.names)

    @functools.cached_property
    def cholesky(self) -> np.ndarray:
        """The lower Cholesky factor (k, k) of `copula`."""
        return np.linalg.cholesky(self.copula)

    @property
    def draws(self) -> tuple[str, ...]:
        """The draw of each name (`draw_name`)."""
        return tuple(draw_name(n) for n in self.names)


def _entry(key: str, v) -> float:
    rho = check_value(key, v, "float", None, None)
    if not -1 < rho < 1:
        raise ConfigError(f"{key}: a correlation must lie in (-1, 1), got {rho}")
    return rho


def check_correlation(raw, params: Mapping[str, Marginal], payload: Range | None) -> dict:
    """Validate ``[uncertainty.correlation]`` against the drawn parameters {name: marginal} and the payload's
    range; returns ``{kind, names, matrix}`` (matrix: the requested one, full and symmetric, as lists)."""
    key = "uncertainty.correlation"
    if not isinstance(raw, dict):
        raise ConfigError(f"{key}: expected a table, got {raw!r}")
    for k in raw:
        if k not in CORRELATION_KEYS:
            raise ConfigError(f"{key}.{k}: unknown key; allowed: {sorted(CORRELATION_KEYS)}")
    kind = check_value(f"{key}.kind", raw.get("kind", CORRELATION_KEYS["kind"].default), STR, CORRELATION_KINDS, None)
    drawn = list(params)
    if payload is not None and payload.hi > payload.lo:
        drawn.append("payload")

    def known(k, name):
        if not isinstance(name, str) or name not in drawn:
            raise ConfigError(
                f"{k}: {name!r} is not a drawn scalar; allowed: {sorted(drawn)} (parameters with "
                "a dist other than 'fixed', and payload)"
            )
        return name

    if ("pairs" in raw) == ("names" in raw or "matrix" in raw):
        raise ConfigError(f"{key}: give either pairs = [[name, name, rho], ...] or names = [...] with matrix")
    if "pairs" in raw:
        pairs = raw["pairs"]
        if not isinstance(pairs, list | tuple) or not pairs:
            raise ConfigError(f"{key}.pairs: expected a non-empty list of [name, name, rho], got {pairs!r}")
        names: list[str] = []
        entries = {}
        for i, p in enumerate(pairs):
            k = f"{key}.pairs[{i}]"
            if not isinstance(p, list | tuple) or len(p) != 3:
                raise ConfigError(f"{k}: expected [name, name, rho], got {p!r}")
            a, b = known(k, p[0]), known(k, p[1])
            if a == b:
                raise ConfigError(f"{k}: a pair needs two different names, got {a!r} twice")
            if frozenset((a, b)) in entries:
                raise ConfigError(f"{k}: the pair ({a}, {b}) is given twice")
            entries[frozenset((a, b))] = _entry(f"{k}[2]", p[2])
            names += [n for n in (a, b) if n not in names]
        matrix = [[1.0 if a == b else entries.get(frozenset((a, b)), 0.0) for b in names] for a in names]
    else:
        if "names" not in raw or "matrix" not in raw:
            raise ConfigError(f"{key}: names and matrix go together")
        names = check_value(f"{key}.names", raw["names"], "list of strings", None, None)
        names = [known(f"{key}.names", n) for n in names]
        k = len(names)
        m = raw["matrix"]
        if not (
            isinstance(m, list | tuple) and len(m) == k and all(isinstance(r, list | tuple) and len(r) == k for r in m)
        ):
            raise ConfigError(f"{key}.matrix: expected {k} rows of {k} numbers (one per name), got {m!r}")
        matrix = [
            [check_value(f"{key}.matrix[{i}][{j}]", x, "float", None, None) for j, x in enumerate(r)]
            for i, r in enumerate(m)
        ]
        for i in range(k):
            if matrix[i][i] != 1:
                raise ConfigError(f"{key}.matrix[{i}][{i}]: the diagonal must be 1, got {matrix[i][i]}")
            for j in range(i):
                if matrix[i][j] != matrix[j][i]:
                    raise ConfigError(
                        f"{key}.matrix[{i}][{j}]: the matrix must be symmetric, got {matrix[i][j]} "
                        f"and [{j}][{i}] = {matrix[j][i]}"
                    )
                _entry(f"{key}.matrix[{i}][{j}]", matrix[i][j])
    if len(names) < 2:
        raise ConfigError(f"{key}: needs at least two names, got {names}")
    marginals = [params.get(n) if n != "payload" else payload for n in names]
    lam = float(np.linalg.eigvalsh(copula_matrix(kind, matrix, marginals, names)).min())
    if lam <= 1e-10:
        what = "the Gaussian copula's matrix 2 sin(π ρ/6)" if kind == "rank" else "the matrix"
        raise ConfigError(
            f"{key}: {what} is not positive definite (smallest eigenvalue {lam:.3g}); weaken the correlations"
        )
    return {"kind": kind, "names": names, "matrix": matrix}


__all__ = [
    "CORRELATION_KEYS",
    "CORRELATION_KINDS",
    "Correlation",
    "check_correlation",
    "copula_matrix",
    "draw_name",
    "rank_correlation",
    "rank_parameter",
]
