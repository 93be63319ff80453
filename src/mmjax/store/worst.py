"""Worst-case results files (``worst.h5``), written atomically, read back.

Layout (dimension scales ``parameter``, ``start``, ``step``, ``channel``, ``t``)::

    attrs: kind="mmjax.worst", config, provenance, channels, target, starts, steps, learning_rate, gradient_mode,
           polish_steps, converge_tol, n_converged, screen, seconds_<phase>
    /parameter (d,)                       the box's free coordinates (names)
    /box/lo, /box/hi, /box/nominal (d,)   physical bounds and nominal values (NaN: none)
    /worst/x, /worst/u (d,)               the worst case: physical values and box coordinates in [0, 1]
    /worst/relative_to_nominal (d,)       x / nominal − 1 (NaN where there is no nominal)
    /worst attrs: value (configured law), value_search (smoothed, search horizon; NaN: not an ascent's
           point), candidate (its start, S: the polished point, -1: neither), origin, evaluated (its row)
    /worst/metrics/<name> ([n])           its metrics with the configured law
    /starts/u0, /starts/u (S, d)          where each start began and its best point
    /starts/value_search, /starts/value (S,)  its best value smoothed and with the configured law
    /starts/kind (S,), /starts/converged (S,)
    /history/value, /history/grad_norm (steps, S), /history/u (steps, S, d)
    /polish/value (polish_steps,)
    /evaluated/u (N, d), /evaluated/value (N,)  every point evaluated with the configured law: the screen,
                                          every start's best point, the polished one, the baseline samples
    /evaluated/origin (N,)                where each came from (attr origins: `mmjax.domain.choices.Origin`)
    /baseline/value (N_b,)                the target of a random Monte Carlo batch of the search's wall time
    /replay/<signal> (T, ...)             the worst case with full trajectories (configured law)
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from mmjax.config import Config
from mmjax.domain.catalog import METRIC_INFO, TRAJECTORY_INFO, ChannelInfo, metric_dims, trajectory_dims
from mmjax.domain.choices import Origin, values
from mmjax.store.files import atomic_h5, dimension_scale, open_results, put, read_channels, read_config, write_header

KIND = "mmjax.worst"


def write_worst_file(
    path,
    cfg,
    prov,
    channels: ChannelInfo,
    box,
    target: str,
    section,
    *,
    starts: dict,
    history: dict,
    polish: dict,
    worst: dict,
    evaluated: dict,
    baseline: dict,
    trajectory: dict,
    seconds: dict,
) -> Path:
    """Write ``worst.h5`` (see the module docstring for the layout); section: the resolved ``[worst]``
    (`mmjax.config.sections.WorstSection`) with its gradient mode resolved; evaluated: {u (N, d), value (N,),
    origin (N,) strings of `mmjax.domain.choices.Origin`}."""
    u = np.asarray(worst["u"], np.float64)
    x = box.to_physical(u)
    with np.errstate(all="ignore"):
        rel = x / box.nominal - 1
    with atomic_h5(path) as f:
        n_screen = int(np.sum(np.asarray(evaluated["origin"]) == "screen"))
        write_header(
            f,
            KIND,
            cfg,
            prov,
            channels,
            target=target,
            starts=len(starts["u0"]),
            steps=section.steps,
            learning_rate=section.learning_rate,
            polish_steps=section.polish_steps,
            converge_tol=section.converge_tol,
            n_converged=int(np.sum(starts["converged"])),
            gradient_mode=section.mode,
            screen=n_screen,
            **{f"seconds_{k}": v for k, v in seconds.items()},
        )
        dimension_scale(f, "parameter", box.names, "free coordinates of the box")
        dimension_scale(f, "start", np.arange(len(starts["u0"])), "search start")
        dimension_scale(f, "step", np.arange(len(history["value"])), "ascent step")
        dimension_scale(f, "channel", channels.names, "channel (joint or base coordinate)")
        for k, v in (("lo", box.lo), ("hi", box.hi), ("nominal", box.nominal)):
            put(f, f"box/{k}", v, description=f"{k} of each box coordinate (physical, SI)", dims=("parameter",))
        put(f, "worst/x", x, description="worst case, physical values", dims=("parameter",))
        put(f, "worst/u", u, description="worst case in box coordinates [0, 1]", dims=("parameter",))
        put(f, "worst/relative_to_nominal", rel, description="x / nominal - 1", dims=("parameter",))
        f["worst"].attrs.update(
            value=float(worst["value"]),
            value_search=float(worst["value_search"]),
            candidate=int(worst["candidate"]),
            origin=str(worst["origin"]),
            evaluated=int(worst["evaluated"]),
        )
        for k, v in worst["metrics"].items():
            unit, desc = METRIC_INFO[k]
            put(f, f"worst/metrics/{k}", v, channels.dataset_units(unit), desc, dims=metric_dims(k))
        for k, v in starts.items():
            put(f, f"starts/{k}", v, dims=("start", "parameter")[: np.ndim(v)])
        for k, v in history.items():
            put(f, f"history/{k}", v, dims=("step", "start", "parameter")[: np.ndim(v)])
        put(
            f,
            "polish/value",
            polish["value"],
            description="target along the polish steps (smoothed)",
            dims=("polish_step",),
        )
        f["polish"].attrs["start"] = polish["start"]
        dimension_scale(f, "point", np.arange(len(evaluated["value"])), "point evaluated with the configured law")
        put(
            f,
            "evaluated/u",
            np.asarray(evaluated["u"], np.float64).reshape(-1, box.d),
            description="every point evaluated with the configured law, in box coordinates [0, 1]",
            dims=("point", "parameter"),
        )
        put(f, "evaluated/value", evaluated["value"], description="its target with the configured law", dims=("point",))
        put(
            f,
            "evaluated/origin",
            np.array(evaluated["origin"], dtype=str).reshape(-1),
            description="where the point came from: the screening design, the best point of the ascent from "
            "a start of that kind, the polished point, a random baseline sample",
            dims=("point",),
            origins=", ".join(values(Origin)),
        )
        put(
            f,
            "baseline/value",
            baseline["value"],
            description="target of each random Monte Carlo sample",
            dims=("baseline_sample",),
        )
        if "t" in trajectory:
            dimension_scale(f, "t", trajectory["t"], "time", units="s")
        for k, v in trajectory.items():
            if k == "t":
                continue
            unit, desc = TRAJECTORY_INFO.get(k, ("", k))
            put(f, f"replay/{k}", v, channels.dataset_units(unit), desc, dims=trajectory_dims(k, np.ndim(v)))
    return Path(path)


@dataclasses.dataclass
class WorstData:
    """A worst-case file read back: box (names, lo, hi, nominal), worst, starts, history, baseline, replay;
    evaluated: {u (N, d), value (N,), origin [N str]} (files written before it: the starts' best points and
    the worst case only)."""

    cfg: Config
    channels: ChannelInfo
    attrs: dict
    names: list
    box: dict
    worst: dict
    starts: dict
    history: dict
    polish: np.ndarray
    baseline: np.ndarray
    trajectory: dict
    evaluated: dict = dataclasses.field(default_factory=dict)


def read_worst(path) -> WorstData:
    with open_results(path, KIND) as f:
        group = lambda g: {k: f[f"{g}/{k}"][()] for k in f[g] if not hasattr(f[f"{g}/{k}"], "keys")}  # noqa: E731
        worst = group("worst")
        worst.update({k: v for k, v in f["worst"].attrs.items()})
        worst["metrics"] = group("worst/metrics")
        traj = group("replay") if "replay" in f else {}
        for name in ("t", "time"):  # "time" in files written before schema_version 2
            if name in f:
                traj["t"] = f[name][()]
        starts = group("starts")
        starts["kind"] = [s.decode() for s in starts["kind"]]
        if "evaluated" in f:
            evaluated = group("evaluated")
            evaluated["origin"] = [s.decode() for s in evaluated["origin"]]
        else:  # an older file: what it holds of the points the configured law evaluated
            S, c = len(starts["kind"]), int(worst["candidate"])
            origin = "polish" if c == S else f"ascent:{starts['kind'][c]}"
            worst.setdefault("origin", origin)
            evaluated = {
                "u": np.concatenate([starts["u"], worst["u"][None]]),
                "value": np.append(starts["value"], float(worst["value"])),
                "origin": [f"ascent:{k}" for k in starts["kind"]] + [origin],
            }
        worst.setdefault("evaluated", len(evaluated["value"]) - 1)
        return WorstData(
            read_config(f.attrs),
            read_channels(f.attrs),
            dict(f.attrs),
            [s.decode() for s in f["parameter"][()]],
            group("box"),
            worst,
            starts,
            group("history"),
            f["polish/value"][()],
            f["baseline/value"][()],
            traj,
            evaluated,
        )
