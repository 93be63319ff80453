"""Design points of a resolved ``[sweep]`` section: grid, random and quasi-Monte Carlo designs (NumPy, SciPy).

``grid`` is the product of the axes' values (results keep the grid shape);
``random`` draws ``points`` uniform (or log-uniform) values per axis;
``lhs``, ``sobol``, ``halton`` are `scipy.stats.qmc` designs over the axes'
ranges. Deterministic in ``sweep.seed``.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable

import numpy as np

from mmjax.config.frozen import thaw
from mmjax.config.section_types import SweepSection
from mmjax.config.sweep import Axis, check_axis
from mmjax.domain.catalog import SCALE_NAMES
from mmjax.domain.params import LawContext, Param, resolve_values


@dataclasses.dataclass(frozen=True)
class SweepDesign:
    """The design points: values (P, d) in axis order; grid_shape for a grid (C order), else None."""

    kind: str
    axes: tuple[Axis, ...]
    values: np.ndarray
    grid_shape: tuple[int, ...] | None

    @property
    def n_points(self) -> int:
        return int(self.values.shape[0])

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of the point dimensions in the results file: the grid, or (P,)."""
        return self.grid_shape if self.grid_shape is not None else (self.n_points,)

    def column(self, key: str) -> np.ndarray:
        return self.values[:, [a.key for a in self.axes].index(key)]


def _unit_cube(kind: str, n: int, d: int, seed: int) -> np.ndarray:
    if kind == "random":
        return np.random.default_rng(seed).random((n, d))
    from scipy.stats import qmc

    engine = {"lhs": qmc.LatinHypercube, "sobol": qmc.Sobol, "halton": qmc.Halton}[kind]
    try:
        eng = engine(d=d, rng=np.random.default_rng(seed))
    except TypeError:  # scipy < 1.15 names it seed
        eng = engine(d=d, seed=np.random.default_rng(seed))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # Sobol: "balance properties" for n not 2^m
        return eng.random(n)


def make_design(sweep: SweepSection, channels, params: tuple[Param, ...]) -> SweepDesign:
    """The design points of a validated config's ``[sweep]`` section (deterministic in sweep.seed);
    params: the laws' parameters (the gain axes)."""
    axes = tuple(check_axis(i, thaw(a), sweep.design, None, channels, params) for i, a in enumerate(sweep.axes))
    if sweep.design == "grid":
        mesh = np.meshgrid(*[np.asarray(a.values, np.float64) for a in axes], indexing="ij")
        values = np.stack([m.reshape(-1) for m in mesh], axis=1)
        return SweepDesign("grid", axes, values, tuple(len(a.values) for a in axes))
    u = _unit_cube(sweep.design, sweep.points, len(axes), sweep.seed)
    cols = []
    for j, a in enumerate(axes):
        lo, hi = a.range
        if a.scale == "log":
            cols.append(np.exp(math.log(lo) + u[:, j] * (math.log(hi) - math.log(lo))))
        else:
            cols.append(lo + u[:, j] * (hi - lo))
    return SweepDesign(sweep.design, axes, np.stack(cols, axis=1).astype(np.float64), None)


def point_tables(
    base_values: dict,
    params: tuple[Param, ...],
    context: LawContext,
    axes,
    values: np.ndarray,
    margin: Callable | None = None,
) -> tuple[dict, dict, np.ndarray]:
    """Law parameters, uncertainty scales and stability margins of design points `values` (M, d).

    base_values: the config's values of `params` (None for a derived default, resolved at every point:
    a bandwidth axis sets the NDO's L0 = bandwidth · diag M̂(q0)); context: what derived defaults read.
    margin: the law's stability margin (`Controller.margin`), None for none.
    Returns (gains[name] (M, n) or (M,), scales[name] (M,), margin (M,): min over channels, +inf
    without a condition); what no axis sets is the config's.
    """
    m = values.shape[0]
    scales = {s: np.ones(m, np.float64) for s in SCALE_NAMES}
    by_name = {p.name: p for p in params}
    points = []
    for row in values:
        v = dict(base_values)
        for j, a in enumerate(axes):
            if a.is_scale:
                continue
            if a.channel is None:
                v[a.name] = [float(row[j])] * context.n if by_name[a.name].per_channel else float(row[j])
            else:
                v[a.name] = [float(row[j]) if c == a.channel else x for c, x in enumerate(v[a.name])]
        points.append(resolve_values(params, v, context))
    gains = {p.name: np.stack([np.asarray(pt[p.name], np.float64) for pt in points]) for p in params}
    for j, a in enumerate(axes):
        if a.is_scale:
            scales[a.name] = values[:, j].copy()
    margins = np.full(m, np.inf) if margin is None else np.min(margin(gains), axis=-1)
    return gains, scales, margins
