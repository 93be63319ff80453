"""The worst-case job: the point of the uncertainty box that maximizes a metric of the nonlinear closed loop.

The search itself is `mmjax.search.worst_case`; the job runs its phases — screen, search, re-evaluation,
baseline, polish (from the best points found anywhere, the baseline's included) — then replays the worst
case, the worst of every point evaluated with the configured law, with full trajectories. Each phase goes
to the journal ``worst.chunks/`` when done, so a killed run resumes at the phase it was in; ``worst.h5`` is
written atomically at the end (`mmjax.store.worst`).
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.domain.catalog import ChannelInfo
from mmjax.domain.choices import Origin
from mmjax.engine.box import UncertaintyBox, scenario_from_draws
from mmjax.engine.journal import ChunkJournal
from mmjax.engine.output import output_folder, run_folder
from mmjax.engine.rows import recorded_rollout
from mmjax.engine.spec import RunSpec
from mmjax.runtime import provenance
from mmjax.search.worst_case import (
    Target,
    ascent_program,
    baseline_values,
    converged,
    evaluate_points,
    multistart_ascent,
    polish,
    polish_starts,
    pool_size,
    restart_pool,
    screen,
    start_points,
    worst_of,
)
from mmjax.store.worst import write_worst_file

log = logging.getLogger("mmjax")


@dataclasses.dataclass
class WorstRun:
    """What the worst-case job did: the results file and the seconds of each phase."""

    path: Path
    seconds: dict


def run_worst(spec: RunSpec, out_dir=None, progress: bool | None = None, overwrite: bool = False) -> WorstRun:
    """The ``worst`` job: search, polish, re-evaluation, baseline, replay -> ``worst.h5`` (see the module)."""
    section = spec.config.worst
    channels = ChannelInfo.of(spec.model)
    target = Target.of(section.metric, channels.names, spec.config.mc.failure)  # refused before compiling
    box = UncertaintyBox.of(spec)
    if box.d == 0:
        raise ValueError("worst: the [uncertainty] box is a point (no range to search); give uncertainty ranges")
    spec.log_monitor("worst")
    with run_folder(output_folder(spec, out_dir), "worst.h5", spec.config.json, overwrite) as out:
        return _worst(spec, section, target, box, channels, out, overwrite)


def _phase(journal: ChunkJournal, c: int, name: str, compute):
    """Phase c's arrays from the journal, or computed now and journaled (a ``metrics`` dict is flattened to
    ``metric:<name>`` entries there and rebuilt on reading)."""
    if c in journal.done():
        log.info(f"worst: {name} already done (journal)")
        arrays = journal.read(c)
    else:
        arrays = compute()
        arrays = {
            **{k: v for k, v in arrays.items() if k != "metrics"},
            **{f"metric:{k}": v for k, v in arrays.get("metrics", {}).items()},
        }
        arrays = {k: np.asarray(v) for k, v in arrays.items()}
        journal.write(c, arrays)
    out = {k: v for k, v in arrays.items() if not k.startswith("metric:")}
    out["metrics"] = {k[7:]: v for k, v in arrays.items() if k.startswith("metric:")}
    return out


def _worst(spec, section, target, box, channels, out: Path, overwrite) -> WorstRun:
    cfg = spec.config
    journal = ChunkJournal(out / "worst.chunks", cfg.json, {"phases": 6, "order": "search-baseline-polish"}, overwrite)
    gains = spec.params
    variant = spec.observer.name
    scr = _phase(journal, 0, "screen", lambda: screen(spec, box, target, section, spec.seed))
    if len(scr["u"]):
        log.info(
            f"worst {spec.name}: screened {len(scr['u'])} points in {float(scr['run_seconds']):.1f} s, "
            f"worst {np.nanmax(scr['value']) if np.isfinite(scr['value']).any() else np.nan:.6g}"
        )
    u0, kinds = start_points(box, section, spec.seed, scr["u"], scr["value"])
    pool = restart_pool(box, section, spec.seed, scr["u"], scr["value"], u0)
    ascent, program, mode = ascent_program(spec, box, target, section)
    compiled = None

    def search():
        nonlocal compiled
        log.info(
            f"worst {spec.name}: {len(u0)} starts x {section.steps} steps over {box.d} coordinates ({mode} mode) ..."
        )
        arrays, compiled = multistart_ascent(ascent, u0, pool, gains, section, program)
        log.info(
            f"worst {spec.name}: search compiled in {arrays['compile_seconds']:.1f} s, ran in "
            f"{arrays['run_seconds']:.1f} s, {int(np.sum(arrays['restarts']))} restarts"
        )
        return arrays

    s = _phase(journal, 1, "search", search)
    S = len(u0)

    def reevaluate():
        return {"metrics": evaluate_points(spec, box, box.to_physical(s["best_u"]), variant)}

    metrics = _phase(journal, 2, "re-evaluation", reevaluate)["metrics"]
    value = np.asarray(target.value(metrics), np.float64)
    # the baseline's wall time: the screen, the search and the polish (as many steps as the search's, each the
    # same compiled call: its time estimated from the search's)
    t_search = float(scr["run_seconds"] + s["run_seconds"] * (1 + section.polish_steps / section.steps))

    def baseline():
        if not section.baseline:
            return {"value": np.zeros(0), "u": np.zeros((0, box.d)), "seconds": 0.0}
        return baseline_values(spec, target, variant, t_search, box)

    b = _phase(journal, 3, "baseline", baseline)

    # the polish: the search's ascent again from the best points found anywhere (baseline included)
    def polish_phase():
        found_u = np.concatenate([scr["u"], s["best_u"], b["u"]]).reshape(-1, box.d)
        found = np.concatenate([scr["value"], value, b["value"]])
        starts, rest = polish_starts(box, found_u, found, S, pool_size(section, box.d))
        p = polish(ascent, starts, rest, gains, section, program, compiled)
        return {**p, "metrics": evaluate_points(spec, box, box.to_physical(p["u"]), variant)}

    p = _phase(journal, 4, "polish", polish_phase)
    p_value = np.asarray(target.value(p["metrics"]), np.float64)

    # every point evaluated with the configured law, where it came from, and the worst of them
    origin = (
        [Origin.SCREEN] * len(scr["u"])
        + [Origin(f"ascent:{k}") for k in kinds]
        + [Origin.BASELINE] * len(b["u"])
        + [Origin.POLISH] * len(p["u"])
    )
    ev_u = np.concatenate([scr["u"], s["best_u"], b["u"], p["u"]])
    ev_value = np.concatenate([scr["value"], value, b["value"], p_value])
    n_scr, n_b = len(scr["u"]), len(b["u"])
    best = worst_of(ev_value, fallback=n_scr)  # the first start's best when none is finite
    where = best - n_scr  # index among the starts, then the baseline, then the polished points
    if where < 0:
        worst_metrics = {k: v[best] for k, v in scr["metrics"].items()}
        value_search, candidate = np.nan, -1
    elif where < S:
        worst_metrics = {k: v[where] for k, v in metrics.items()}
        value_search, candidate = float(s["best_value"][where]), where
    elif where < S + n_b:
        worst_metrics, value_search, candidate = b["metrics"], np.nan, -1
    else:
        j = where - S - n_b
        worst_metrics = {k: v[j] for k, v in p["metrics"].items()}
        value_search, candidate = float(p["value_search"][j]), S
    conv = converged(value, float(ev_value[best]), section.converge_tol)
    log.info(
        f"worst {spec.name}: worst case {ev_value[best]:.6g} ({origin[best]}); {int(conv.sum())} of {S} "
        "starts converged to it"
    )

    def replay():
        x = jnp.asarray(box.to_physical(ev_u[best]))
        run = recorded_rollout(spec, variant, lambda x: scenario_from_draws(spec, box.draws(x)))
        return jax.device_get(run(x, gains).trajectory)

    traj = _phase(journal, 5, "replay", replay)
    traj.pop("metrics")
    seconds = {
        "screen": float(scr["run_seconds"]),
        "screen_compile": float(scr["compile_seconds"]),
        "search": float(s["run_seconds"]),
        "search_compile": float(s["compile_seconds"]),
        "polish": float(p["run_seconds"]),
        "polish_compile": float(p["compile_seconds"]),
        "baseline": float(b["seconds"]),
    }
    history = {k[5:]: s[k] for k in ("hist_value", "hist_grad_norm", "hist_u", "hist_lr", "hist_restart") if k in s}
    path = write_worst_file(
        out / "worst.h5",
        cfg,
        provenance(spec.seed),
        channels,
        box,
        target.text,
        dataclasses.replace(section, mode=mode),
        starts=dict(
            u0=u0,
            kind=np.array(kinds, dtype="S"),
            u=s["best_u"],
            value_search=s["best_value"],
            value=value,
            converged=conv,
            restarts=s["restarts"],
        ),
        history=history,
        polish=dict(value=p["hist_value"], start=int(np.argmax(np.where(np.isfinite(p_value), p_value, -np.inf)))),
        worst=dict(
            u=ev_u[best],
            value=ev_value[best],
            value_search=value_search,
            candidate=candidate,
            origin=origin[best],
            evaluated=best,
            metrics=worst_metrics,
        ),
        evaluated=dict(u=ev_u, value=ev_value, origin=origin),
        baseline=dict(value=b["value"]),
        trajectory=traj,
        seconds=seconds,
    )
    return WorstRun(path, seconds)
