"""The `simulate` job: one scenario (the paper's by default), trajectories to HDF5, Fig. 2–4
(and Fig. 5, the base path, for a model with a pose).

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

from mmjax.engine.build import build_gains, build_scenario, build_system
from mmjax.config.validation import validate
from mmjax.store.simulation import write_simulation
from mmjax.core.models import get_model
from mmjax.provenance import provenance
from mmjax.core.rollout import rollout


@dataclasses.dataclass
class SimulationResult:
    """metrics / trajectories: variant ("ndo", "none") -> dict of numpy arrays."""

    config: dict
    metrics: dict
    trajectories: dict
    path: Path | None
    figures: list
    compile_seconds: dict
    run_seconds: dict

    def summary(self) -> str:
        """The figures the paper's scenario must show, as printable text."""
        model = get_model(self.config["model"]["name"])
        t0 = self.config["simulation"]["transient"]
        T = self.config["simulation"]["horizon"]
        lines = []
        fmt = lambda v: "[" + ", ".join(f"{x:.3e}" for x in np.atleast_1d(v)) + "]"  # noqa: E731
        for variant, m in self.metrics.items():
            lines.append(f"{variant:>5}: tracking RMS over t ∈ [{t0:g}, {T:g}] s per channel "
                         f"{model.channels}: {fmt(m['rms_z1_late'])}")  # fmt: skip
            lines.append(f"{'':>5}  disturbance-estimate RMS error over [{t0:g}, {T:g}] s: "
                         f"{fmt(m['rms_obs_error_late'])}")  # fmt: skip
            lines.append(f"{'':>5}  peak |τ| {fmt(m['peak_tau'])}, settling time "
                         f"{float(m['settling_time']):.3f} s, status {int(m['status'])}")  # fmt: skip
            if "rms_base_error_late" in m:  # models with a pose
                lines.append(f"{'':>5}  base position error over [{t0:g}, {T:g}] s: RMS "
                             f"{float(m['rms_base_error_late']):.3e} m, max "
                             f"{float(m['max_base_error_late']):.3e} m (whole run RMS "
                             f"{float(m['rms_base_error']):.3e} m)")  # fmt: skip
        if "ndo" in self.metrics and "none" in self.metrics:
            ratio = self.metrics["none"]["rms_z1_late"] / self.metrics["ndo"]["rms_z1_late"]
            lines.append(f"tracking RMS ratio SMC alone / SMC + NDO per channel: "
                         f"{', '.join(f'{r:.0f}x' for r in ratio)}")  # fmt: skip
        for v in self.compile_seconds:
            lines.append(f"{v:>5}: compile {self.compile_seconds[v]:.2f} s, run {self.run_seconds[v]:.3f} s")
        return "\n".join(lines)


def simulate(cfg: dict | None = None, out_dir=None, write: bool = True, figures: bool = True):
    """Run the scenario of `cfg` (validated here; None = the paper's scenario).

    Args:
        cfg: raw or resolved config dict.
        out_dir: output folder (default ``results/<run.name>``).
        write: write ``simulate.h5``; figures: draw Fig. 2–4 (PNG) next to it.
    Returns:
        `SimulationResult`.
    """
    cfg = validate(cfg)
    prov = provenance(cfg["run"]["seed"])
    model = get_model(cfg["model"]["name"])
    variants = [cfg["observer"]["kind"]]
    if cfg["output"]["compare_without_observer"] and "none" not in variants:
        variants.append("none")
    scenario, gains = build_scenario(cfg), build_gains(cfg)
    every = cfg["output"]["record_every"]
    metrics, trajectories, t_compile, t_run = {}, {}, {}, {}
    for variant in variants:
        system = build_system(cfg, observer=variant)
        t = time.perf_counter()
        compiled = (
            jax.jit(lambda s, g, system=system: rollout(system, s, g, record_every=every))
            .lower(scenario, gains)
            .compile()
        )
        t_compile[variant] = time.perf_counter() - t
        t = time.perf_counter()
        result = jax.block_until_ready(compiled(scenario, gains))
        t_run[variant] = time.perf_counter() - t
        metrics[variant] = {k: np.asarray(v) for k, v in result.metrics.items()}
        trajectories[variant] = {k: np.asarray(v) for k, v in result.trajectory.items()}

    path, figs = None, []
    out = Path(out_dir) if out_dir is not None else Path("results") / cfg["run"]["name"]
    if write:
        prov["compile_seconds"] = sum(t_compile.values())
        prov["run_seconds"] = sum(t_run.values())
        path = write_simulation(
            out / "simulate.h5", cfg, prov, model,
            {v: (trajectories[v], metrics[v]) for v in variants},
        )  # fmt: skip
    if figures:
        from mmjax.reports.simulation import simulation_figures

        out.mkdir(parents=True, exist_ok=True)
        figs = simulation_figures(trajectories, model, out)
    return SimulationResult(cfg, metrics, trajectories, path, figs, t_compile, t_run)
