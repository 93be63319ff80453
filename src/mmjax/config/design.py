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

import numpy as np

from mmjax.config.sweep import Axis, sweep_axes
from mmjax.domain.catalog import GAIN_NAMES, SCALE_NAMES
from mmjax.domain.stability import stability_margin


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


def make_design(sweep: dict, channels) -> SweepDesign:
    """The design points of a validated config's ``[sweep]`` section (deterministic in sweep.seed)."""
    axes = sweep_axes(sweep, channels)
    if sweep["design"] == "grid":
        mesh = np.meshgrid(*[np.asarray(a.values, np.float64) for a in axes], indexing="ij")
        values = np.stack([m.reshape(-1) for m in mesh], axis=1)
        return SweepDesign("grid", axes, values, tuple(len(a.values) for a in axes))
    u = _unit_cube(sweep["design"], sweep["points"], len(axes), sweep["seed"])
    cols = []
    for j, a in enumerate(axes):
        lo, hi = a.range
        if a.scale == "log":
            cols.append(np.exp(math.log(lo) + u[:, j] * (math.log(hi) - math.log(lo))))
        else:
            cols.append(lo + u[:, j] * (hi - lo))
    return SweepDesign(sweep["design"], axes, np.stack(cols, axis=1).astype(np.float64), None)


def point_tables(base_gains: dict, unit_L0, axes, values: np.ndarray) -> tuple[dict, dict, np.ndarray]:
    """Gains, uncertainty scales and stability margins of design points `values` (M, d).

    base_gains: name -> (n,) the config's gains; unit_L0: (n,) L0 of bandwidth 1 rad/s
    (a bandwidth axis sets L0 = bandwidth · unit_L0). Returns (gains[name] (M, n), scales[name] (M,),
    margin (M,) = min over channels of h (c1 + k) − 1/4); what no axis sets is the config's.
    """
    m = values.shape[0]
    gains = {g: np.tile(np.asarray(base_gains[g], np.float64), (m, 1)) for g in GAIN_NAMES}
    scales = {s: np.ones(m, np.float64) for s in SCALE_NAMES}
    for j, a in enumerate(axes):
        v = values[:, j]
        if a.name == "bandwidth":
            gains["L0"] = v[:, None] * np.asarray(unit_L0, np.float64)[None, :]
        elif a.name in GAIN_NAMES:
            if a.channel is None:
                gains[a.name][:] = v[:, None]
            else:
                gains[a.name][:, a.channel] = v
        else:
            scales[a.name] = v.copy()
    margin = np.min(stability_margin(gains["c1"], gains["k"], gains["h"]), axis=-1)
    return gains, scales, margin
