"""Global sensitivity statistics of per-sample metrics against sampled quantities (NumPy, SciPy, SALib).

- `draw_columns` / `metric_columns`: a run's draws and metrics as named columns X (N, d), Y (N, m).
- `correlations`: Pearson, Spearman, partial rank correlation (PRCC) and standardized regression
  coefficients (SRC) of every output against every input, each with a bootstrap percentile interval.
- `sobol_design` / `sobol_indices`: SALib's Saltelli (Sobol-sequence) design over a box and the
  first-order and total Sobol indices of one output on it, with SALib's bootstrap intervals.
- `ishigami`: the Ishigami test function and its analytic indices (the check of this path).
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
from SALib.analyze import sobol as salib_sobol
from SALib.sample import sobol as salib_sample
from scipy import stats

from mmjax.domain.catalog import NOT_SUMMARIZED

MEASURES = ("pearson", "spearman", "prcc", "src")


def column_names(name: str, shape: tuple) -> list[str]:
    """Names of the scalars of an array of per-row `shape`: ``name`` or ``name[i]`` / ``name[i,j]``."""
    if not shape:
        return [name]
    return [f"{name}[{','.join(str(i) for i in idx)}]" for idx in np.ndindex(*shape)]


def draw_columns(draws: dict) -> tuple[list[str], np.ndarray]:
    """Draws {name: (N, ...)} as (names, X (N, d)); columns that never vary are left out."""
    names, cols = [], []
    for key in sorted(draws):
        a = np.asarray(draws[key], np.float64)
        flat = a.reshape(a.shape[0], -1)
        for j, col in enumerate(column_names(key, a.shape[1:])):
            x = flat[:, j]
            if np.nanmax(x) > np.nanmin(x):
                names.append(col), cols.append(x)
    return names, np.stack(cols, 1) if cols else np.zeros((0, 0))


def metric_columns(metrics: dict, channels) -> tuple[list[str], np.ndarray]:
    """Metrics {name: (N[, n])} as (names, Y (N, m)): ``name`` or ``name[channel]`` (not status, fail_time)."""
    names, cols = [], []
    for key in sorted(metrics):
        if key in NOT_SUMMARIZED:
            continue
        a = np.asarray(metrics[key], np.float64)
        if a.ndim == 1:
            names.append(key), cols.append(a)
        else:
            for j in range(a.shape[1]):
                names.append(f"{key}[{channels[j]}]"), cols.append(a[:, j])
    return names, np.stack(cols, 1)


# ----------------------------------------------------------------------------- correlations


def _ranks(a):
    return stats.rankdata(a, axis=0)


def _standardize(a):
    sd = a.std(0)
    return (a - a.mean(0)) / np.where(sd > 0, sd, np.nan)


def _measures(X, Y) -> dict[str, np.ndarray]:
    """Each measure (m, d) of outputs Y (N, m) against inputs X (N, d)."""
    N, d = X.shape
    Xs, Ys = _standardize(X), _standardize(Y)
    pearson = Ys.T @ Xs / N
    Rx, Ry = _standardize(_ranks(X)), _standardize(_ranks(Y))
    spearman = Ry.T @ Rx / N
    # PRCC: partial correlation of the ranks of x_j and y_k given the other inputs, from the inverse of the
    # rank correlation matrix of (X, y_k) (a tiny ridge keeps it invertible when y_k is a function of X)
    m = Y.shape[1]
    C = np.empty((m, d + 1, d + 1))
    C[:, :d, :d] = Rx.T @ Rx / N
    C[:, :d, d] = C[:, d, :d] = np.nan_to_num(spearman)
    C[:, d, d] = 1.0
    P = np.linalg.inv(C + 1e-9 * np.eye(d + 1))
    prcc = -P[:, :d, d] / np.sqrt(np.einsum("kii->ki", P)[:, :d] * P[:, d, d][:, None])
    prcc[~np.isfinite(spearman).all(1)] = np.nan
    # SRC: least-squares coefficients of the standardized linear model y = X b
    Xz = np.nan_to_num(Xs)
    src = np.linalg.solve(Xz.T @ Xz / N + 1e-12 * np.eye(d), np.nan_to_num(pearson).T).T
    src[~np.isfinite(Ys).all(0)] = np.nan
    return {"pearson": pearson, "spearman": spearman, "prcc": np.clip(prcc, -1, 1), "src": src}


@dataclasses.dataclass
class Correlations:
    """measure -> (m, d) value, lo, hi (bootstrap percentile interval at `confidence`) of outputs vs inputs;
    n_rows (m,): the rows each output's statistics are over (those where it is finite); n_used: the fewest."""

    inputs: list
    outputs: list
    value: dict
    lo: dict
    hi: dict
    n_rows: np.ndarray
    confidence: float
    resamples: int

    @property
    def n_used(self) -> int:
        return int(self.n_rows.min()) if len(self.n_rows) else 0


def _with_intervals(X, Y, resamples, confidence, rng):
    value = _measures(X, Y)
    boots = {k: [] for k in MEASURES}
    for _ in range(resamples):
        idx = rng.integers(0, len(X), len(X))
        for k, v in _measures(X[idx], Y[idx]).items():
            boots[k].append(v)
    a = (1 - confidence) / 2
    lo = {k: np.nanquantile(np.stack(v), a, axis=0) for k, v in boots.items()}
    hi = {k: np.nanquantile(np.stack(v), 1 - a, axis=0) for k, v in boots.items()}
    return value, lo, hi


def correlations(X, Y, inputs, outputs, resamples: int = 200, confidence: float = 0.95, seed: int = 0) -> Correlations:
    """Every measure of `MEASURES` of each output column against each input column, with bootstrap intervals.

    Each output is taken over the rows where it is finite (a diverged sample has NaN metrics, a sample
    that never settles an infinite settling time); outputs finite on the same rows are computed together.
    """
    X, Y = np.asarray(X, np.float64), np.asarray(Y, np.float64)
    m, d = Y.shape[1], X.shape[1]
    rows_ok = np.isfinite(X).all(1)
    finite = np.isfinite(Y) & rows_ok[:, None]
    value, lo, hi = ({k: np.full((m, d), np.nan) for k in MEASURES} for _ in range(3))
    groups: dict[bytes, list[int]] = {}
    for j in range(m):
        groups.setdefault(np.packbits(finite[:, j]).tobytes(), []).append(j)
    rng = np.random.default_rng(seed)
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        for cols in groups.values():
            rows = finite[:, cols[0]]
            if rows.sum() < 3:
                continue
            v, l, h = _with_intervals(X[rows], Y[rows][:, cols], resamples, confidence, rng)
            for k in MEASURES:
                value[k][cols], lo[k][cols], hi[k][cols] = v[k], l[k], h[k]
    return Correlations(list(inputs), list(outputs), value, lo, hi, finite.sum(0), confidence, resamples)


# ----------------------------------------------------------------------------- Sobol indices


def salib_problem(names, lo, hi) -> dict:
    """The SALib problem dict of a box: names, bounds [lo, hi] per input."""
    bounds = [[float(a), float(b)] for a, b in zip(lo, hi, strict=True)]
    return {"num_vars": len(names), "names": list(names), "bounds": bounds}


def sobol_design(names, lo, hi, base_samples: int, seed: int = 0) -> np.ndarray:
    """SALib's Saltelli design (scrambled Sobol sequence, no second order): (base_samples·(d + 2), d) points
    in the box [lo, hi]; base_samples must be a power of 2."""
    return salib_sample.sample(salib_problem(names, lo, hi), base_samples, calc_second_order=False, seed=seed)


@dataclasses.dataclass
class SobolIndices:
    """First-order S1 and total ST indices (d,) with the half-widths of their intervals (S ± conf)."""

    names: list
    S1: np.ndarray
    S1_conf: np.ndarray
    ST: np.ndarray
    ST_conf: np.ndarray
    n_nonfinite: int


def sobol_indices(names, lo, hi, y, resamples: int = 200, confidence: float = 0.95, seed: int = 0) -> SobolIndices:
    """Sobol indices of outputs `y` (one per point of `sobol_design`, in its order).

    A non-finite output (a diverged sample) is replaced by the largest finite one (the worst: every
    metric is bigger-is-worse) and counted in ``n_nonfinite``.
    """
    y = np.asarray(y, np.float64).copy()
    bad = ~np.isfinite(y)
    if bad.all():
        raise ValueError("sobol_indices: no finite output")
    y[bad] = np.max(y[~bad])
    # SALib seeds its bootstrap only for a truthy seed (seed 0 would draw afresh on every call): a seed >= 1
    # derived from ours keeps the intervals reproducible for every seed
    boot_seed = int(np.random.default_rng(seed).integers(1, 2**31))
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        r = salib_sobol.analyze(
            salib_problem(names, lo, hi),
            y,
            calc_second_order=False,
            num_resamples=resamples,
            conf_level=confidence,
            seed=boot_seed,
        )
    return SobolIndices(list(names), *(np.asarray(r[k]) for k in ("S1", "S1_conf", "ST", "ST_conf")), int(bad.sum()))


def ishigami(X, a: float = 7.0, b: float = 0.1) -> np.ndarray:
    """Ishigami function sin x1 + a sin² x2 + b x3⁴ sin x1 on [−π, π]³, X (N, 3)."""
    return np.sin(X[:, 0]) + a * np.sin(X[:, 1]) ** 2 + b * X[:, 2] ** 4 * np.sin(X[:, 0])


def ishigami_indices(a: float = 7.0, b: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Analytic (S1, ST) of the Ishigami function."""
    pi = math.pi
    v1 = 0.5 * (1 + b * pi**4 / 5) ** 2
    v2 = a**2 / 8
    v13 = b**2 * pi**8 * (1 / 18 - 1 / 50)
    v = v1 + v2 + v13
    return np.array([v1, v2, 0.0]) / v, np.array([v1 + v13, v2, v13]) / v
