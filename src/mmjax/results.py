"""Result objects: what every job and `mmjax.load` return.

Each holds the arrays by name (`metrics`, `draws`, `trajectories`, ...), their
units (`units(name)`), the statistics, P(failure) with its Clopper–Pearson
interval where there is one, the config, the provenance, the results file's
path and the figures drawn; `summary()` is the text the CLI prints. They are
read back from the results file, so a loaded result and the one a job
returned are the same.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from mmjax.analysis.failure import FailureEstimate, failure_probability
from mmjax.analysis.statistics import batch_statistics, unit_of, worst_index
from mmjax.domain.catalog import DRAW_UNITS, METRIC_INFO, NOT_SUMMARIZED, STATISTICS, TRAJECTORY_INFO, ChannelInfo
from mmjax.domain.choices import variant_label
from mmjax.domain.specs import FailureSpec, Statistic
from mmjax.engine.runner import RunStats
from mmjax.reports import montecarlo as mc_report
from mmjax.reports import sensitivity as sensitivity_report
from mmjax.reports import sweep as sweep_report
from mmjax.reports import tune as tune_report
from mmjax.reports import worst as worst_report
from mmjax.reports.document import provenance
from mmjax.reports.histograms import draw_histogram
from mmjax.reports.simulation import summary_text as simulation_summary
from mmjax.store.files import file_kind, read_channels
from mmjax.store.montecarlo import read_mc
from mmjax.store.sensitivity import read_sensitivity
from mmjax.store.simulation import read_simulation
from mmjax.store.sweep import read_sweep
from mmjax.store.tune import read_tune
from mmjax.store.worst import read_worst


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class Result:
    """What every result has: the file, the config, provenance, channels, figures drawn."""

    path: Path
    config: dict
    provenance: dict
    channels: ChannelInfo
    figures: list = dataclasses.field(default_factory=list)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.path}>\n{self.summary()}"

    def summary(self) -> str:
        return str(self.path)

    def units(self, name: str) -> str:
        """Units of a metric, a trajectory signal or a draw, on this model's channels ("m, rad, rad")."""
        kind = (METRIC_INFO.get(name) or TRAJECTORY_INFO.get(name) or (DRAW_UNITS.get(name, ""),))[0]
        return self.channels.unit(kind)

    def to_xarray(self):
        """The results file as an ``xarray.DataTree`` (read lazily; ``.load()`` reads it all): every group,
        dimensions named (sample, channel, statistic, t, step, sweep axes), channel names as str
        coordinates, ``units`` and ``long_name`` on every variable."""
        import xarray  # lazily: only this method needs it

        return xarray.open_datatree(self.path, engine="h5netcdf")


def _statistics(metrics: dict) -> dict:
    """name -> {stat: value ((n,) for per-channel metrics)} over the finished samples."""
    out = {}
    for k, x in metrics.items():
        if k in NOT_SUMMARIZED:
            continue
        st = batch_statistics(x)
        out[k] = {s: st[i] for i, s in enumerate(STATISTICS)}
    return out


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class SimulationResult(Result):
    """metrics[variant][name], trajectories[variant][signal] (T, ...); compile/run seconds per variant."""

    metrics: dict = dataclasses.field(default_factory=dict)
    trajectories: dict = dataclasses.field(default_factory=dict)
    compile_seconds: dict = dataclasses.field(default_factory=dict)
    run_seconds: dict = dataclasses.field(default_factory=dict)

    def summary(self) -> str:
        return simulation_summary(self.config, self.channels, self.metrics, self.compile_seconds, self.run_seconds)


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class MonteCarloResult(Result):
    """A Monte Carlo run.

    metrics[variant][name]: (N[, n]) per sample (rows not run yet are NaN, status −1);
    draws[name]: (N, ...) what each sample drew; statistics[variant][name][stat] over the
    finished samples; failure[variant]: `FailureEstimate` (k, n, p_hat, lo, hi) of
    `failure_spec`; complete: every chunk is in the file; times: this process's run.
    """

    metrics: dict = dataclasses.field(default_factory=dict)
    draws: dict = dataclasses.field(default_factory=dict)
    statistics: dict = dataclasses.field(default_factory=dict)
    failure: dict = dataclasses.field(default_factory=dict)
    failure_spec: str = ""
    samples_done: np.ndarray | None = None
    complete: bool = False
    times: RunStats = dataclasses.field(default_factory=RunStats)

    @property
    def variants(self) -> list[str]:
        return list(self.metrics)

    def worst(self, metric: str = "rms_total_late", variant: str | None = None) -> int:
        """Index of the sample with the largest finite `metric` (all channels), e.g. to replay it."""
        variant = variant or self.variants[0]
        x = np.asarray(self.metrics[variant][metric], float)
        x = np.where(self.samples_done.reshape(-1, *([1] * (x.ndim - 1))), x, np.nan)
        return int(worst_index(x.max(axis=1) if x.ndim == 2 else x))

    def histogram(self, metric: str = "rms_total_late", ax=None, channel: str | None = None):
        """The histogram of `metric`, every variant overlaid on the same bins, with the failure threshold.

        Without `ax`: a new `matplotlib.figure.Figure`, as the report draws it (panels per channel, percentile
        tables); Jupyter shows it, ``fig.savefig(path)`` writes it. With `ax` (a matplotlib Axes of yours):
        drawn there, of one channel for a per-channel metric (`channel`: its name); returns `ax`.
        """
        if ax is None:
            return mc_report.histogram_of(self.path, metric)
        names = list(self.channels.names)
        data = {}
        for v in self.variants:
            if metric not in self.metrics[v]:
                raise ValueError(f"metric: {metric!r} is not in this result; allowed: {sorted(self.metrics[v])}")
            x = np.asarray(self.metrics[v][metric], float)[self.samples_done]
            if x.ndim == 2:
                if channel not in names:
                    raise ValueError(f"channel: {metric} has one value per channel; name one of {names}")
                x = x[:, names.index(channel)]
            data[variant_label(v)] = x
        spec = FailureSpec.parse(self.failure_spec, channels=names)
        same = spec.metric == metric and (spec.channel is None or names[spec.channel] == channel)
        unit = unit_of(self.channels.metric_units(), metric, names.index(channel) if channel in names else None)
        return draw_histogram(ax, data, xlabel=f"{metric} [{unit}]" if unit else metric,
                              threshold=spec.threshold if same else None)  # fmt: skip

    def summary(self) -> str:
        if self.path is None:  # a shard whose run other processes finish
            return f"mc {self.config['run']['name']}: {self.times.chunks_run} chunks run here; {self.times.pending}"
        return mc_report.summary_text(self.path)


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class SweepResult(Result):
    """A sweep: the design (axes, points), per-point statistics, P(failure) per point, the best point.

    data: the `mmjax.store.sweep.SweepData` read back (metrics (P, N, ...), stats (P, 7, ...),
    failure[variant][k|n|p|ci_low|ci_high] (P,), gains, scales, stable); best[variant]: the best
    point's index, statistic, value and axis values.
    """

    data: object = None
    complete: bool = False
    times: RunStats = dataclasses.field(default_factory=RunStats)

    @property
    def design(self):
        return self.data.design

    @property
    def failure(self) -> dict:
        return self.data.failure

    @property
    def best(self) -> dict:
        return self.data.best

    def values(self, statistic: str, variant: str | None = None) -> np.ndarray:
        """(P,) values of a statistic such as ``"p95(rms_total_late)"`` or ``"failure"`` per design point."""
        st = Statistic.parse(statistic, self.channels.names)
        return self.data.values(st, variant or self.data.variants[0])

    def summary(self) -> str:
        return sweep_report.summary_text(self.data)


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class TuneResult(Result):
    """A tuning run: gains["default" | "tuned"][name] (n,), history (loss, gains per step, validation
    curve), validation[run][metric] (N[, n]) on the held-out samples, statistics[run][metric][stat];
    failure[run]: `FailureEstimate` of ``mc.failure`` on the held-out samples;
    gains_toml / config_toml: the tuned gains as configs."""

    gains: dict = dataclasses.field(default_factory=dict)
    history: dict = dataclasses.field(default_factory=dict)
    validation: dict = dataclasses.field(default_factory=dict)
    statistics: dict = dataclasses.field(default_factory=dict)
    failure: dict = dataclasses.field(default_factory=dict)
    gains_toml: Path | None = None
    config_toml: Path | None = None

    def summary(self) -> str:
        return tune_report.summary_text(self.path)


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class ReplayResult(Result):
    """One Monte Carlo sample run again with full trajectories: recomputed and stored metrics."""

    sample: int = -1
    variant: str = ""
    trajectory: dict = dataclasses.field(default_factory=dict)
    metrics: dict = dataclasses.field(default_factory=dict)
    stored: dict = dataclasses.field(default_factory=dict)

    def summary(self) -> str:
        keys = ("rms_total_late", "rms_z1_late", "peak_tau", "status")
        return "\n".join(f"{k:>16}: replayed {self.metrics[k]}  stored {self.stored[k]}" for k in keys)


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class WorstCaseResult(Result):
    """A worst-case search: the worst point (names, x physical, u in [0, 1], relative_to_nominal), its
    value and metrics with the configured law, every start, the history, the random baseline and the replay.

    data: the `mmjax.store.worst.WorstData` read back.
    """

    data: object = None

    @property
    def value(self) -> float:
        return float(self.data.worst["value"])

    @property
    def worst(self) -> dict:
        """{coordinate name: physical value} of the worst case."""
        return dict(zip(self.data.names, (float(x) for x in self.data.worst["x"]), strict=True))

    @property
    def n_converged(self) -> int:
        return int(self.data.attrs["n_converged"])

    @property
    def baseline_worst(self) -> float:
        b = self.data.baseline[np.isfinite(self.data.baseline)]
        return float(b.max()) if b.size else float("nan")

    def summary(self) -> str:
        return worst_report.summary_text(self.path)


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class SensitivityResult(Result):
    """A sensitivity analysis: correlations (measure -> value/lo/hi (outputs, inputs)), Sobol indices
    (from a config), local gradients (from a config). data: the `mmjax.store.sensitivity.SensitivityData`."""

    data: object = None

    def correlation(self, output: str, measure: str = "spearman") -> dict:
        """{input: (value, lo, hi)} of `measure` of metric column `output` (e.g. ``"rms_tau[theta1]"``)."""
        d = self.data
        if output not in d.outputs:
            raise ValueError(f"output: {output!r} not in this file; allowed: {d.outputs}")
        c, i = d.correlation[measure], d.outputs.index(output)
        return {n: (float(c["value"][i, j]), float(c["lo"][i, j]), float(c["hi"][i, j]))
                for j, n in enumerate(d.inputs)}  # fmt: skip

    def sobol(self, target: str | None = None) -> dict:
        """{input: (S1, S1_conf, ST, ST_conf)} of a Sobol target (default the first)."""
        d = self.data
        if d.sobol is None:
            raise ValueError(f"{self.path}: no Sobol indices (computed from a config, not from a Monte Carlo file)")
        t = d.sobol_targets.index(target) if target is not None else 0
        return {n: tuple(float(d.sobol[k][t, j]) for k in ("S1", "S1_conf", "ST", "ST_conf"))
                for j, n in enumerate(d.inputs)}  # fmt: skip

    def summary(self) -> str:
        return sensitivity_report.summary_text(self.path)


def _common(data, path) -> dict:
    return dict(path=Path(path), config=data.cfg, provenance=provenance(data.attrs), channels=read_channels(data.attrs))


def load(path, figures=(), times: RunStats | None = None):
    """The result object of a results file of any kind (simulate, mc, sweep, tune, worst, sensitivity)."""
    kind = file_kind(path)
    if kind == "mmjax.simulate":
        d = read_simulation(path)
        return SimulationResult(
            **_common(d, path), figures=list(figures), metrics=d.metrics, trajectories=d.trajectories
        )
    if kind == "mmjax.mc":
        d = read_mc(path)
        rows = d.rows_done
        done = (lambda x: x) if rows.all() else (lambda x: x[rows])  # no copy of a complete run's columns
        stats = {v: _statistics({k: done(x) for k, x in ms.items()}) for v, ms in d.metrics.items()}
        return MonteCarloResult(**_common(d, path), figures=list(figures), metrics=d.metrics, draws=d.draws,
                                statistics=stats, failure=dict(d.failure), failure_spec=d.cfg["mc"]["failure"],
                                samples_done=rows, complete=d.complete, times=times or RunStats())  # fmt: skip
    if kind == "mmjax.sweep":
        d = read_sweep(path)
        return SweepResult(**_common(d, path), figures=list(figures), data=d, complete=d.complete,
                           times=times or RunStats())  # fmt: skip
    if kind == "mmjax.worst":
        d = read_worst(path)
        return WorstCaseResult(**_common(d, path), figures=list(figures), data=d)
    if kind == "mmjax.sensitivity":
        d = read_sensitivity(path)
        return SensitivityResult(**_common(d, path), figures=list(figures), data=d)
    d = read_tune(path)
    stats = {r: _statistics(ms) for r, ms in d.validation.items()}
    names = read_channels(d.attrs).names
    failure = {r: failure_probability(ms, d.cfg["mc"]["failure"], d.cfg["mc"]["confidence"], channels=names)
               for r, ms in d.validation.items()}  # fmt: skip
    folder = Path(path).parent
    return TuneResult(**_common(d, path), figures=list(figures), gains=d.gains, history=d.history,
                      validation=d.validation, statistics=stats, failure=failure,
                      gains_toml=folder / "tuned_gains.toml", config_toml=folder / "tuned_config.toml")  # fmt: skip


__all__ = ["FailureEstimate", "MonteCarloResult", "ReplayResult", "Result", "RunStats", "SensitivityResult",
           "SimulationResult", "SweepResult", "TuneResult", "WorstCaseResult", "load"]  # fmt: skip
