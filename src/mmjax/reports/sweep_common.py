"""What the sweep figures, tables and summary share: statistic titles, number and held-axes text,
the config's own point, the best grid point, lines along a grid axis, figure paths."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from mmjax.analysis.statistics import unit_of
from mmjax.config.sweep import Axis
from mmjax.domain.catalog import PER_CHANNEL_METRICS
from mmjax.domain.specs import Statistic
from mmjax.store.laws import read_laws
from mmjax.store.sweep import SweepData, read_sweep

STAT_WORDS = {"mean": "mean", "std": "std", "p50": "median", "p90": "p90", "p95": "p95", "p99": "p99", "max": "max"}


def as_sweep(data: SweepData | str | Path, per_sample: bool = True) -> SweepData:
    """`data` itself when already read, else the sweep file it names, read."""
    return data if isinstance(data, SweepData) else read_sweep(data, per_sample=per_sample)


def format_value(x: float) -> str:
    """A number as the sweep reports print it: 2–3 significant digits, '—' when not finite."""
    if not np.isfinite(x):
        return "—"
    return f"{x:.2g}" if abs(x) < 1e-2 or abs(x) >= 1e3 else f"{x:.3g}"


def held_text(held: dict) -> str:
    """'c1 = 5, h = 0.2': the values at which the other axes are held."""
    return ", ".join(f"{k} = {format_value(v)}" for k, v in held.items())


def statistic_title(data: SweepData, st: Statistic) -> str:
    """Human words for a statistic, with units: 'p95 of rms_total_late [m, rad]'."""
    if st.stat == "failure":
        return f"P(failure), failure = {data.cfg.mc.failure}"
    unit = unit_of(data.channel_info.metric_units(), st.metric, st.channel)
    where = "" if st.channel_name is None else f"[{st.channel_name}]"
    if st.channel is None and st.metric in PER_CHANNEL_METRICS:
        where = " (worst channel)"
    elif st.metric not in PER_CHANNEL_METRICS and ", " in unit:  # channels of different units added up
        unit = f"{unit} added"
    return f"{STAT_WORDS[st.stat]} of {st.metric}{where}" + (f" [{unit}]" if unit else "")


def config_value(data: SweepData, a: Axis) -> float | None:
    """The config's own value on axis `a` (None when channels differ for a shared gain axis)."""
    if a.is_scale:
        return 1.0
    cfg = data.cfg
    controller, observer = read_laws(data.attrs).of(cfg)
    sections = {**cfg.controller.values, **cfg.observer.values}
    if any(a.name in p.derived_from and sections.get(p.name) is not None for p in controller.params + observer.params):
        return None  # a parameter it would set is given: the axis' config value has no effect
    v = np.atleast_1d(np.asarray(data.config_gains[a.name] if a.name in data.config_gains else sections[a.name]))
    if a.channel is not None:
        return float(v[a.channel])
    return float(v[0]) if np.allclose(v, v[0]) else None


def best_grid_index(data: SweepData, variant: str) -> tuple:
    """The grid multi-index of `variant`'s best point (the first point when it has none)."""
    ib = data.best.get(variant, {}).get("point", -1)
    ib = 0 if ib is None or ib < 0 else int(ib)
    return np.unravel_index(ib, data.design.grid_shape)


def lines_along(data: SweepData, j: int):
    """For a grid: [(held values dict, flat point indices along axis j)], one per combination of the other axes."""
    d = data.design
    idx = np.arange(d.n_points).reshape(d.grid_shape)
    others = [i for i in range(len(d.axes)) if i != j]
    out = []
    for combo in itertools.product(*[range(d.grid_shape[i]) for i in others]):
        sel = [slice(None)] * len(d.axes)
        for i, c in zip(others, combo, strict=True):
            sel[i] = c
        held = {d.axes[i].key: d.axes[i].values[c] for i, c in zip(others, combo, strict=True)}
        out.append((held, idx[tuple(sel)]))
    return out


def figure_path(out_dir, path, name: str) -> Path:
    """`path` if given, else `name` in `out_dir` (default the working folder, made if missing)."""
    out = Path(out_dir) if out_dir is not None else Path(".")
    out.mkdir(parents=True, exist_ok=True)
    return Path(path) if path is not None else out / name
