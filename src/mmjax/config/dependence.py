"""Validation of dependent inputs and of the beta, triangular and data marginals of ``[uncertainty]``.

- ``params.<name> = {dist = "beta", rel, a, b}``, ``{dist = "triangular", rel, mode}``,
  ``{dist = "data", values = [...]}``: the marginals `check_marginal` resolves (drawn in
  `mmjax.engine.dependence`).
- ``[uncertainty.correlation]``: ``kind = "rank"`` (Spearman) or ``"gaussian"`` (Pearson of the
  normal scores), and either ``pairs = [["m1", "J1", 0.8], ...]`` (unlisted pairs 0) or
  ``names = [...]`` with a full symmetric ``matrix``. Resolved to ``{kind, names, matrix}``.
  Names: drawn scalars (a parameter whose dist is not fixed, or ``payload``).

`copula_matrix` turns the requested matrix into the Gaussian copula's: ρ = 2 sin(π ρ_s / 6) for
``rank`` (exact for a Gaussian copula), as given for ``gaussian``; that matrix must be positive
definite (the error gives its smallest eigenvalue). NumPy only.
"""

from __future__ import annotations

import math

import numpy as np

from mmjax.config.schema import NONE, STR, STRLIST, ConfigError, Key, check_value

NEW_MARGINALS = ("beta", "triangular", "data")
MARGINAL_KEYS = {"a": "beta", "b": "beta", "mode": "triangular", "values": "data"}
CORRELATION_KINDS = ("rank", "gaussian")
# [uncertainty.correlation]: key -> Key(kind, default, choices, unit, meaning); pairs or names + matrix
CORRELATION_KEYS: dict[str, Key] = {
    "kind": Key(STR, "rank", CORRELATION_KINDS, NONE, "rank: Spearman's ρ; gaussian: Pearson's of the normal scores"),
    "pairs": Key("list of [name, name, ρ]", None, None, NONE, "the correlated pairs (unlisted pairs: 0)"),
    "names": Key(STRLIST, None, None, NONE, "the correlated inputs, with matrix"),
    "matrix": Key("list of lists of floats", None, None, NONE, "their full correlation matrix"),
}
BETA_MAX_SHAPE = 1000.0  # a, b: `mmjax.core.marginals.betainc_fixed`'s terms are accurate up to here


def _rel(key: str, spec, dist: str) -> float:
    if "rel" not in spec:
        raise ConfigError(f"{key}.rel: required for dist = {dist!r} (relative half-range)")
    rel = check_value(f"{key}.rel", spec["rel"], "non-negative float", None, None)
    if rel >= 1:
        raise ConfigError(f"{key}.rel: must be < 1 so the parameter stays positive, got {rel}")
    return rel


def check_marginal(key: str, dist: str, spec) -> dict:
    """The resolved keys of a ``beta`` / ``triangular`` / ``data`` marginal (none for the other dists);
    refuses a key of one of these marginals given with another dist. `key`: ``uncertainty.params.<name>``."""
    for k, owner in MARGINAL_KEYS.items():
        if k in spec and dist != owner:
            raise ConfigError(f"{key}.{k}: only for dist = {owner!r}, got dist = {dist!r}")
    if dist == "beta":
        out = {"rel": _rel(key, spec, dist)}
        for k in ("a", "b"):
            if k not in spec:
                raise ConfigError(f"{key}.{k}: required for dist = 'beta' (shape parameter > 0)")
            out[k] = check_value(f"{key}.{k}", spec[k], "positive float", None, None)
            if out[k] > BETA_MAX_SHAPE:
                raise ConfigError(f"{key}.{k}: at most {BETA_MAX_SHAPE:g} (the beta quantile's accuracy), got {out[k]}")
        return out
    if dist == "triangular":
        rel = _rel(key, spec, dist)
        mode = check_value(f"{key}.mode", spec.get("mode", 0.0), "float", None, None)
        if abs(mode) > rel:
            raise ConfigError(f"{key}.mode: the mode's relative offset must lie in [-rel, rel] = [{-rel}, {rel}], "
                              f"got {mode}")  # fmt: skip
        return {"rel": rel, "mode": mode}
    if dist == "data":
        v = spec.get("values")
        if not isinstance(v, list | tuple) or len(v) < 2:
            raise ConfigError(f"{key}.values: required for dist = 'data': a list of at least 2 identified "
                              f"values (SI, > 0), got {v!r}")  # fmt: skip
        values = [check_value(f"{key}.values[{i}]", x, "positive float", None, None) for i, x in enumerate(v)]
        if min(values) == max(values):
            raise ConfigError(f"{key}.values: all values are equal ({values[0]}); use dist = 'fixed'")
        return {"values": values}
    return {}


def copula_matrix(kind: str, matrix) -> np.ndarray:
    """The Gaussian copula's correlation matrix (k, k) of a requested one (``rank``: 2 sin(π ρ_s / 6))."""
    m = np.asarray(matrix, np.float64)
    if kind == "rank":
        m = 2 * np.sin(math.pi * m / 6)  # 1 stays 1 on the diagonal
    return m


def _entry(key: str, v) -> float:
    rho = check_value(key, v, "float", None, None)
    if not -1 < rho < 1:
        raise ConfigError(f"{key}: a correlation must lie in (-1, 1), got {rho}")
    return rho


def check_correlation(raw, params: dict, payload) -> dict:
    """Validate ``[uncertainty.correlation]`` against the resolved params and payload; returns
    ``{kind, names, matrix}`` (matrix: the requested one, full and symmetric, as lists)."""
    key = "uncertainty.correlation"
    if not isinstance(raw, dict):
        raise ConfigError(f"{key}: expected a table, got {raw!r}")
    for k in raw:
        if k not in CORRELATION_KEYS:
            raise ConfigError(f"{key}.{k}: unknown key; allowed: {sorted(CORRELATION_KEYS)}")
    kind = check_value(f"{key}.kind", raw.get("kind", CORRELATION_KEYS["kind"].default), STR, CORRELATION_KINDS, None)
    drawn = [n for n, s in params.items() if s["dist"] != "fixed"]
    if payload is not None and payload[1] > payload[0]:
        drawn.append("payload")

    def known(k, name):
        if not isinstance(name, str) or name not in drawn:
            raise ConfigError(f"{k}: {name!r} is not a drawn scalar; allowed: {sorted(drawn)} (parameters with "
                              "a dist other than 'fixed', and payload)")  # fmt: skip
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
        if not (isinstance(m, list | tuple) and len(m) == k and all(isinstance(r, list | tuple) and len(r) == k
                                                                     for r in m)):  # fmt: skip
            raise ConfigError(f"{key}.matrix: expected {k} rows of {k} numbers (one per name), got {m!r}")
        matrix = [[check_value(f"{key}.matrix[{i}][{j}]", x, "float", None, None) for j, x in enumerate(r)]
                  for i, r in enumerate(m)]  # fmt: skip
        for i in range(k):
            if matrix[i][i] != 1:
                raise ConfigError(f"{key}.matrix[{i}][{i}]: the diagonal must be 1, got {matrix[i][i]}")
            for j in range(i):
                if matrix[i][j] != matrix[j][i]:
                    raise ConfigError(f"{key}.matrix[{i}][{j}]: the matrix must be symmetric, got {matrix[i][j]} "
                                      f"and [{j}][{i}] = {matrix[j][i]}")  # fmt: skip
                _entry(f"{key}.matrix[{i}][{j}]", matrix[i][j])
    if len(names) < 2:
        raise ConfigError(f"{key}: needs at least two names, got {names}")
    lam = float(np.linalg.eigvalsh(copula_matrix(kind, matrix)).min())
    if lam <= 1e-10:
        what = "the Gaussian copula's matrix 2 sin(π ρ/6)" if kind == "rank" else "the matrix"
        raise ConfigError(f"{key}: {what} is not positive definite (smallest eigenvalue {lam:.3g}); "
                          "weaken the correlations")  # fmt: skip
    return {"kind": kind, "names": names, "matrix": matrix}


__all__ = ["BETA_MAX_SHAPE", "CORRELATION_KEYS", "CORRELATION_KINDS", "MARGINAL_KEYS", "NEW_MARGINALS",
           "check_correlation", "check_marginal", "copula_matrix"]  # fmt: skip
