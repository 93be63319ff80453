"""The simulate job: one scenario (the paper's by default), decimated trajectories to ``simulate.h5``.

The configured run (SMC + NDO by default) and, when
``output.compare_without_observer`` is set, the same run with
``observer = none`` beside it, so the observer's value is visible.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import numpy as np

from mmjax.core.observer import NO_OBSERVER
from mmjax.domain.catalog import ChannelInfo
from mmjax.engine.output import output_folder, run_folder
from mmjax.engine.rows import recorded_rollout
from mmjax.engine.spec import RunSpec
from mmjax.runtime import provenance
from mmjax.store.simulation import write_simulation


@dataclasses.dataclass
class SimulationRun:
    """metrics / trajectories: variant ("ndo", "none") -> name -> numpy array; timings per variant (s)."""

    metrics: dict
    trajectories: dict
    path: Path | None
    compile_seconds: dict
    run_seconds: dict


def variants(spec: RunSpec) -> list[str]:
    """The ``[[mc.variants]]`` of the config; else the configured observer, and ``none`` beside it when
    ``output.compare_without_observer``."""
    if spec.config.mc.variants:
        return [v.name for v in spec.variants]
    out = [spec.observer.name]
    if spec.config.output.compare_without_observer and NO_OBSERVER.name not in out:
        out.append(NO_OBSERVER.name)
    return out


def run_simulation(spec: RunSpec, out_dir=None, write: bool = True, overwrite: bool = False) -> SimulationRun:
    """Run the scenario of `spec` for every variant; write ``<out>/simulate.h5`` unless `write` is False.

    A ``simulate.h5`` of another config in the folder is refused before anything runs, unless `overwrite`.
    """
    if not write:
        return _simulate(spec, None)
    with run_folder(output_folder(spec, out_dir), "simulate.h5", spec.config.json, overwrite) as out:
        return _simulate(spec, out)


def _simulate(spec: RunSpec, out: Path | None) -> SimulationRun:
    prov = provenance(spec.seed)
    scenario = spec.scenario()
    metrics, trajectories, t_compile, t_run = {}, {}, {}, {}
    for variant in variants(spec):
        gains = spec.variant(variant).params
        t = time.perf_counter()
        compiled = recorded_rollout(spec, variant).lower(scenario, gains).compile()
        t_compile[variant] = time.perf_counter() - t
        t = time.perf_counter()
        result = jax.block_until_ready(compiled(scenario, gains))
        t_run[variant] = time.perf_counter() - t
        metrics[variant] = {k: np.asarray(v) for k, v in result.metrics.items()}
        trajectories[variant] = {k: np.asarray(v) for k, v in result.trajectory.items()}
    path = None
    if out is not None:
        prov["compile_seconds"] = sum(t_compile.values())
        prov["run_seconds"] = sum(t_run.values())
        runs = {v: (trajectories[v], metrics[v]) for v in trajectories}
        path = write_simulation(out / "simulate.h5", spec.config, prov, ChannelInfo.of(spec.model), runs)
    return SimulationRun(metrics, trajectories, path, t_compile, t_run)
