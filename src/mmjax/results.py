"""Result objects: what every job and `mmjax.load` return.

Each holds the arrays by name (`metrics`, `draws`, `trajectories`, ...), their
units (`units(name)`), the statistics, P(failure) with its Clopper–Pearson
interval where there is one, the config, the provenance, the results file's
path and the figures drawn; `summary()` is the text the CLI prints. They are
read back from the results file, so a loaded result and the one a job
returned are the same. Their figure methods (`histogram`, `heatmap`, `plot`,
`plot_history`, `plot_search`) draw what the report draws, with the report's
own drawing functions: a new `matplotlib.figure.Figure` (no pyplot), or into
the caller's Axes (``ax=``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from mmjax.analysis.failure import FailureEstimate, failure_probability
from mmjax.analysis.statistics import batch_statistics, unit_of, worst_index
from mmjax.config import Config
from mmjax.config.design import SweepDesign
from mmjax.config.sweep import Axis
from mmjax.domain.catalog import DRAW_UNITS, METRIC_INFO, NOT_SUMMARIZED, STATISTICS, TRAJECTORY_INFO, ChannelInfo
from mmjax.domain.choices import variant_label
from mmjax.domain.specs import Statistic, parse_failure
from mmjax.engine.batch import RunStats
from mmjax.reports import frames
from mmjax.reports import montecarlo as mc_report
from mmjax.reports import rare as rare_report
from mmjax.reports import sensitivity as sensitivity_report
from mmjax.reports import sweep as sweep_report
from mmjax.reports import tune as tune_report
from mmjax.reports import verify as verify_report
from mmjax.reports import worst as worst_report
from mmjax.reports.compare import Comparison, failure_rows
from mmjax.reports.document import provenance
from mmjax.reports.heatmaps import draw_heatmap, heatmap_figure
from mmjax.reports.histograms import CSV_COLUMNS, draw_histogram, percentile_rows
from mmjax.reports.scale_lines import draw_gain_line, gain_lines_figure, scale_lines_figure
from mmjax.reports.simulation import summary_text as simulation_summary
from mmjax.store.files import read_channels
from mmjax.store.montecarlo import read_mc
from mmjax.store.rare import ESTIMATE_KEYS, RareData
from mmjax.store.sensitivity import SensitivityData
from mmjax.store.sweep import SweepData
from mmjax.store.tune import read_tune
from mmjax.store.verify import VerifyData
from mmjax.store.worst import WorstData

# per variant (or run: "default", "tuned"), per name: the arrays of one results file
Arrays = dict[str, np.ndarray]
ByVariant = dict[str, Arrays]


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class Result:
    """What every result has: the file, the config, provenance, channels, figures drawn.

    path: the results file (None where nothing was written: ``simulate(write=False)``, or a shard of a shared
    Monte Carlo folder whose run other processes finish)."""

    path: Path | None
    config: Config  # the run's config, frozen (`mmjax.config.Config`; `.to_dict()`: the plain tables)
    provenance: dict[str, Any]
    channels: ChannelInfo
    figures: list[Path] = dataclasses.field(default_factory=list)

    @classmethod
    def from_data(
        cls, data: Any, path: str | Path, figures: Iterable[Path] = (), times: RunStats | None = None
    ) -> Result:
        """The result of a results file at `path` from what its store reader read (`data`: with ``cfg`` and
        ``attrs``); figures: the files drawn; times: what this process's run did (a job's, else none)."""
        return cls(**common_fields(data, path, figures))

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.path}>\n{self.summary()}"

    def summary(self) -> str:
        return str(self.path)

    @property
    def file(self) -> Path:
        """The results file (`path`); a result of nothing written has none to read."""
        if self.path is None:
            raise ValueError(f"{type(self).__name__}: no results file (nothing was written)")
        return self.path

    def units(self, name: str) -> str:
        """Units of a metric, a trajectory signal or a draw, on this model's channels ("m, rad, rad")."""
        kind = (METRIC_INFO.get(name) or TRAJECTORY_INFO.get(name) or (DRAW_UNITS.get(name, ""),))[0]
        return self.channels.unit(kind)

    def to_xarray(self):
        """The results file as an ``xarray.DataTree`` (read lazily; ``.load()`` reads it all): every group,
        dimensions named (sample, channel, statistic, t, step, sweep axes), channel names as str
        coordinates, ``units`` and ``long_name`` on every variable."""
        import xarray  # lazily: only this method needs it

        return xarray.open_datatree(self.file, engine="h5netcdf")


def common_fields(data: Any, path: str | Path, figures: Iterable[Path] = ()) -> dict[str, Any]:
    """The fields every `Result` has, from what a store reader read of the file at `path` (``cfg``, ``attrs``)."""
    return dict(
        path=Path(path),
        config=data.cfg,
        provenance=provenance(data.attrs),
        channels=read_channels(data.attrs),
        figures=list(figures),
    )


def _statistics(metrics: Arrays) -> dict[str, dict[str, Any]]:
    """name -> {stat: value ((n,) for per-channel metrics)} over the finished samples."""
    out = {}
    for k, x in metrics.items():
        if k in NOT_SUMMARIZED:
            continue
        st = batch_statistics(x)
        out[k] = {s: st[i] for i, s in enumerate(STATISTICS)}
    return out


def _axes_text(axes) -> str:
    """'2 axes (c1, h)', '1 axis (c1)', 'no axis'."""
    if not axes:
        return "no axis"
    return f"{len(axes)} ax{'is' if len(axes) == 1 else 'es'} ({', '.join(a.key for a in axes)})"


def _histogram_into(ax, runs: dict, metric: str, channel, channels: ChannelInfo, failure: str, rows=None):
    """Overlaid histograms of `metric` of `runs` {label: metrics} (rows `rows`, default all; one `channel` of a
    per-channel metric) into the user's `ax`, the threshold of the (first) comparison of `failure` on it dashed."""
    names = list(channels.names)
    data = {}
    for label, ms in runs.items():
        if metric not in ms:
            raise ValueError(f"metric: {metric!r} is not in this result; allowed: {sorted(ms)}")
        x = np.asarray(ms[metric], float)
        x = x if rows is None else x[rows]
        if x.ndim == 2:
            if channel not in names:
                raise ValueError(f"channel: {metric} has one value per channel; name one of {names}")
            x = x[:, names.index(channel)]
        data[label] = x
    on_it = [
        c
        for c in parse_failure(failure, channels=names).comparisons
        # channels given: each channel resolved to its index
        if c.metric == metric and (c.channel is None or (isinstance(c.channel, int) and names[c.channel] == channel))
    ]
    unit = unit_of(channels.metric_units(), metric, names.index(channel) if channel in names else None)
    return draw_histogram(
        ax, data, xlabel=f"{metric} [{unit}]" if unit else metric, threshold=on_it[0] if on_it else None
    )


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class SimulationResult(Result):
    """`metrics[variant][name]`, `trajectories[variant][signal]` (T, ...); compile/run seconds per variant."""

    metrics: ByVariant = dataclasses.field(default_factory=dict)
    trajectories: ByVariant = dataclasses.field(default_factory=dict)
    compile_seconds: dict[str, float] = dataclasses.field(default_factory=dict)
    run_seconds: dict[str, float] = dataclasses.field(default_factory=dict)

    @classmethod
    def from_data(cls, data, path, figures=(), times=None) -> SimulationResult:
        return cls(**common_fields(data, path, figures), metrics=data.metrics, trajectories=data.trajectories)

    def summary(self) -> str:
        return simulation_summary(self.config, self.channels, self.metrics, self.compile_seconds, self.run_seconds)


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class MonteCarloResult(Result):
    """A Monte Carlo run.

    `metrics[variant][name]`: (N[, n]) per sample (rows not run yet are NaN, status −1);
    `draws[name]`: (N, ...) what each sample drew; `statistics[variant][name][stat]` over the
    finished samples; `failure[variant]`: `FailureEstimate` (k, n, p_hat, lo, hi) of
    `failure_spec`; complete: every chunk is in the file; times: this process's run.
    """

    metrics: ByVariant = dataclasses.field(default_factory=dict)
    draws: Arrays = dataclasses.field(default_factory=dict)
    statistics: dict[str, dict[str, dict[str, Any]]] = dataclasses.field(default_factory=dict)
    failure: dict[str, FailureEstimate] = dataclasses.field(default_factory=dict)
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
        if self.samples_done is not None:
            x = np.where(self.samples_done.reshape(-1, *([1] * (x.ndim - 1))), x, np.nan)
        return int(worst_index(x.max(axis=1) if x.ndim == 2 else x))

    def histogram(self, metric: str = "rms_total_late", ax=None, channel: str | None = None):
        """The histogram of `metric`, every variant overlaid on the same bins, with the failure threshold.

        Without `ax`: a new `matplotlib.figure.Figure`, as the report draws it (panels per channel, percentile
        tables); Jupyter shows it, ``fig.savefig(path)`` writes it. With `ax` (a matplotlib Axes of yours):
        drawn there, of one channel for a per-channel metric (`channel`: its name); returns `ax`.
        """
        if ax is None:
            return mc_report.histogram_of(self.file, metric)
        runs = {variant_label(v): self.metrics[v] for v in self.variants}
        return _histogram_into(ax, runs, metric, channel, self.channels, self.failure_spec, self.samples_done)

    def to_dataframe(self, table: str = "samples"):
        """A pandas DataFrame: ``"samples"``: one row per (variant, sample), a column per metric and channel
        (``rms_z1_late[theta1]``), the stored values (`reports.frames.sample_frame`); ``"percentiles"``: the
        rows of ``percentiles.csv`` (the report's metrics, over the finished samples, full precision)."""
        if table == "samples":
            return frames.sample_frame(self.metrics, self.channels.names, self.channels.metric_units())
        if table == "percentiles":
            runs = mc_report.mc_runs(read_mc(self.file, (*mc_report.REPORT_METRICS, "status"), draws=False))
            names = [m for m in mc_report.REPORT_METRICS if any(m in r for r in runs.values())]
            rows = percentile_rows(runs, names, self.channels.names, units=self.channels.metric_units())
            return frames.rows_frame(rows, CSV_COLUMNS)
        raise ValueError(f"table: {table!r} is not a table of a Monte Carlo result; allowed: 'samples', 'percentiles'")

    @classmethod
    def from_data(cls, data, path, figures=(), times=None) -> MonteCarloResult:
        rows = data.rows_done
        done = (lambda x: x) if rows.all() else (lambda x: x[rows])  # no copy of a complete run's columns
        stats = {v: _statistics({k: done(x) for k, x in ms.items()}) for v, ms in data.metrics.items()}
        return cls(
            **common_fields(data, path, figures),
            metrics=data.metrics,
            draws=data.draws,
            statistics=stats,
            failure=dict(data.failure),
            failure_spec=data.cfg.mc.failure,
            samples_done=rows,
            complete=data.complete,
            times=times or RunStats(),
        )

    def summary(self) -> str:
        if self.path is None:  # a shard whose run other processes finish
            return f"mc {self.config.run.name}: {self.times.chunks_run} chunks run here; {self.times.pending}"
        return mc_report.summary_text(self.file)


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class SweepResult(Result):
    """A sweep: the design (axes, points), per-point statistics, P(failure) per point, the best point.

    data: the `mmjax.store.sweep.SweepData` read back (metrics (P, N, ...), stats (P, 7, ...),
    `failure[variant][k|n|p|ci_low|ci_high]` (P,), gains, scales, stable); `best[variant]`: the best
    point's index, statistic, value and axis values.
    """

    data: SweepData = dataclasses.field(kw_only=True)
    complete: bool = False
    times: RunStats = dataclasses.field(default_factory=RunStats)

    @property
    def design(self) -> SweepDesign:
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

    def heatmap(
        self,
        statistic: str = "p95(rms_total_late)",
        x: str | None = None,
        y: str | None = None,
        ax=None,
        variant: str | None = None,
    ):
        """The heatmap of `statistic` (in its metric's units; P(failure) from 0 to 1 for ``"failure"``) over
        sweep axes `x` and `y` (axis keys; default the first two that vary, gains on x), the other grid axes
        held at the best point, with the stability boundary h (c1 + k) = 1/4, the best point starred and the
        config's own point circled; the axes show the swept values (× their display factor).

        Without `ax`: a new `matplotlib.figure.Figure`, as the report draws it (one panel per variant, or of
        `variant` alone). With `ax` (a matplotlib Axes of yours): the panel of `variant` (default the first)
        drawn there, its colour bar beside it; returns `ax`.
        """
        varying = self._varying()
        if x is None or y is None:
            if len(varying) < 2:
                raise ValueError(
                    f"x, y: a heatmap needs two axes with several values; this sweep varies "
                    f"{_axes_text(varying)}: use plot(statistic)"
                )
            a, b = varying[:2]
            first = [b.key, a.key] if a.is_scale and not b.is_scale else [a.key, b.key]  # as the report: gains on x
            keys = first + [c.key for c in self.design.axes]
            x = x if x is not None else next(k for k in keys if k != y)
            y = y if y is not None else next(k for k in keys if k != x)
        variants = self.data.variants if variant is None and ax is None else [self._variant(variant)]
        if ax is None:
            return heatmap_figure(self.data, statistic, x, y, variants)
        return draw_heatmap(ax, self.data, statistic, x, y, variants[0])

    def plot(self, statistic: str = "p95(rms_total_late)", ax=None):
        """`statistic` (in its metric's units; P(failure) with its Clopper–Pearson band for ``"failure"``)
        against the one axis a sweep varies (its values × display factor; other axes have one value each), one
        line per variant.

        Without `ax`: a new `matplotlib.figure.Figure`, as the report draws it (along an uncertainty scale of a
        grid: P(failure) above the statistic with its bootstrap band and the robustness margin). With `ax` (a
        matplotlib Axes of yours): the lines drawn there; returns `ax`.
        """
        varying = self._varying()
        if len(varying) != 1:
            raise ValueError(
                f"plot: draws a sweep along one axis; this one varies {_axes_text(varying)}: use "
                f"heatmap(statistic, x, y)"
            )
        try:
            st = Statistic.parse(statistic, self.channels.names)
        except ValueError as e:
            raise ValueError(f"statistic: {e}") from None
        a = varying[0]
        if ax is not None:
            return draw_gain_line(ax, self.data, a, st)
        if a.is_scale and self.design.grid_shape is not None:  # as the report: lines along the scale
            return scale_lines_figure(self.data, a.key, None if st.stat == "failure" else statistic)
        return gain_lines_figure(self.data, a, [statistic])

    def _varying(self) -> list[Axis]:
        """The design's axes with more than one value (every axis of a sampled design)."""
        return [a for a in self.design.axes if a.values is None or len(a.values) > 1]

    def _variant(self, variant: str | None) -> str:
        """A variant's key ("ndo") from its key or label ("SMC + NDO"); None: the first."""
        names = self.data.variants
        if variant is None:
            return names[0]
        labels = {variant_label(v): v for v in names}
        if variant not in names and variant not in labels:
            raise ValueError(f"variant: {variant!r} is not in this sweep; allowed: {names}")
        return labels.get(variant, variant)

    @classmethod
    def from_data(cls, data, path, figures=(), times=None) -> SweepResult:
        return cls(**common_fields(data, path, figures), data=data, complete=data.complete, times=times or RunStats())

    def summary(self) -> str:
        return sweep_report.summary_text(self.data)


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class TuneResult(Result):
    """A tuning run: `gains["default" | "tuned"][name]` (n,), history (loss, gains per step, validation
    curve), `validation[run][metric]` (N[, n]) on the held-out samples, `statistics[run][metric][stat]`;
    `failure[run]`: `FailureEstimate` of ``mc.failure`` on the held-out samples;
    gains_toml / config_toml: the tuned gains as configs."""

    gains: ByVariant = dataclasses.field(default_factory=dict)
    history: dict[str, Any] = dataclasses.field(default_factory=dict)
    validation: ByVariant = dataclasses.field(default_factory=dict)
    statistics: dict[str, dict[str, dict[str, Any]]] = dataclasses.field(default_factory=dict)
    failure: dict[str, FailureEstimate] = dataclasses.field(default_factory=dict)
    gains_toml: Path | None = None
    config_toml: Path | None = None

    def plot_history(self, ax=None):
        """The loss per optimizer step (training loss and the validation curve, log y; dimensionless, 1 = the
        default gains' loss; rejected steps crossed).

        Without `ax`: a new `matplotlib.figure.Figure`, as the report draws it (with the peak-torque penalty
        and every tuned gain relative to its default). With `ax` (a matplotlib Axes of yours): the loss drawn
        there; returns `ax`.
        """
        data = read_tune(self.file)
        return tune_report.loss_history_figure(data) if ax is None else tune_report.draw_loss_history(ax, data)

    def histogram(self, metric: str = "rms_total_late", ax=None, channel: str | None = None):
        """The histogram of validation metric `metric` (in its units) with the default and the tuned gains
        overlaid on the same bins, with the failure threshold.

        Without `ax`: a new `matplotlib.figure.Figure`, as the report draws it (panels per channel, percentile
        tables). With `ax` (a matplotlib Axes of yours): drawn there, of one channel for a per-channel metric
        (`channel`: its name); returns `ax`.
        """
        if ax is None:
            return tune_report.histogram_of(self.file, metric)
        return _histogram_into(ax, self.validation, metric, channel, self.channels, self.config.mc.failure)

    @classmethod
    def from_data(cls, data, path, figures=(), times=None) -> TuneResult:
        cfg = data.cfg
        names = read_channels(data.attrs).names
        failure = {
            r: failure_probability(ms, cfg.mc.failure, cfg.mc.confidence, channels=names)
            for r, ms in data.validation.items()
        }
        folder = Path(path).parent
        return cls(
            **common_fields(data, path, figures),
            gains=data.gains,
            history=data.history,
            validation=data.validation,
            statistics={r: _statistics(ms) for r, ms in data.validation.items()},
            failure=failure,
            gains_toml=folder / "tuned_gains.toml",
            config_toml=folder / "tuned_config.toml",
        )

    def summary(self) -> str:
        return tune_report.summary_text(self.file)


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class ReplayResult(Result):
    """One Monte Carlo sample run again with full trajectories: recomputed and stored metrics."""

    sample: int = -1
    variant: str = ""
    trajectory: Arrays = dataclasses.field(default_factory=dict)
    metrics: Arrays = dataclasses.field(default_factory=dict)
    stored: Arrays = dataclasses.field(default_factory=dict)

    def summary(self) -> str:
        keys = ("rms_total_late", "rms_z1_late", "peak_tau", "status")
        return "\n".join(f"{k:>16}: replayed {self.metrics[k]}  stored {self.stored[k]}" for k in keys)


@dataclasses.dataclass
class ComparisonResult:
    """What `mmjax.compare` made: the paired comparison (`mmjax.reports.compare.Comparison`: runs, samples, and
    per run against the reference its P(failure), McNemar test and paired differences) and the files written."""

    comparison: Comparison
    files: list[Path]

    def __repr__(self) -> str:
        rows = failure_rows(self.comparison)
        lines = [" | ".join(rows[0])] + [" | ".join(r) for r in rows[1:]]
        return f"ComparisonResult of {len(self.comparison.samples)} paired samples\n" + "\n".join(lines)

    def to_dataframe(self, table: str = "differences"):
        """A pandas DataFrame of the comparison, as numbers: ``"differences"`` (paired, with bootstrap
        intervals) or ``"failure"`` (P(failure), discordant pairs, McNemar), see `reports.frames.comparison_frame`."""
        return frames.comparison_frame(self.comparison, table)


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class WorstCaseResult(Result):
    """A worst-case search: the worst point (names, x physical, u in [0, 1], relative_to_nominal), its
    value and metrics with the configured law and where it came from, every point evaluated (screen,
    starts' best points, polish, baseline), every start, the history, the random baseline and the replay.

    data: the `mmjax.store.worst.WorstData` read back.
    """

    data: WorstData = dataclasses.field(kw_only=True)

    @property
    def value(self) -> float:
        return float(self.data.worst["value"])

    @property
    def worst(self) -> dict:
        """{coordinate name: physical value} of the worst case."""
        return dict(zip(self.data.names, (float(x) for x in self.data.worst["x"]), strict=True))

    @property
    def origin(self) -> str:
        """Where the worst case came from (`mmjax.domain.choices.Origin`: "screen", "ascent:corner", ...,
        "polish", "baseline")."""
        return str(self.data.worst["origin"])

    @property
    def n_converged(self) -> int:
        """How many starts ended within ``worst.converge_tol`` of the worst case."""
        return int(self.data.attrs["n_converged"])

    @property
    def baseline_worst(self) -> float:
        b = self.data.baseline[np.isfinite(self.data.baseline)]
        return float(b.max()) if b.size else float("nan")

    def plot_search(self, ax=None):
        """The searched target (in its units) per ascent step of every start, the polish of the best start, the
        worst of the random baseline (dotted) and the worst case found (dashed).

        Without `ax`: a new `matplotlib.figure.Figure`, as the report draws it (beside the histograms of the
        screen and of the random Monte Carlo batch of the same wall time, with the worst case on them). With
        `ax` (a matplotlib Axes of yours): the search drawn there; returns `ax`.
        """
        if ax is None:
            return worst_report.search_history_figure(self.data)
        return worst_report.draw_search(ax, self.data)

    @classmethod
    def from_data(cls, data, path, figures=(), times=None) -> WorstCaseResult:
        return cls(**common_fields(data, path, figures), data=data)

    def summary(self) -> str:
        return worst_report.summary_text(self.file)


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class SensitivityResult(Result):
    """A sensitivity analysis: correlations (measure -> value/lo/hi (outputs, inputs)), Sobol indices
    (from a config), local gradients (from a config). data: the `mmjax.store.sensitivity.SensitivityData`."""

    data: SensitivityData = dataclasses.field(kw_only=True)

    def correlation(self, output: str, measure: str = "spearman") -> dict:
        """{input: (value, lo, hi)} of `measure` of metric column `output` (e.g. ``"rms_tau[theta1]"``)."""
        d = self.data
        if output not in d.outputs:
            raise ValueError(f"output: {output!r} not in this file; allowed: {d.outputs}")
        if measure not in d.correlation:
            raise ValueError(f"measure: {measure!r}; allowed: {sorted(d.correlation)}")
        c, i = d.correlation[measure], d.outputs.index(output)
        return {
            n: (float(c["value"][i, j]), float(c["lo"][i, j]), float(c["hi"][i, j])) for j, n in enumerate(d.inputs)
        }

    def sobol(self, target: str | None = None) -> dict:
        """{input: (S1, S1_conf, ST, ST_conf)} of a Sobol target (default the first)."""
        d = self.data
        if d.sobol is None or d.sobol_targets is None:
            raise ValueError(f"{self.path}: no Sobol indices (computed from a config, not from a Monte Carlo file)")
        t = d.sobol_targets.index(target) if target is not None else 0
        return {
            n: tuple(float(d.sobol[k][t, j]) for k in ("S1", "S1_conf", "ST", "ST_conf"))
            for j, n in enumerate(d.inputs)
        }

    def plot(self, measure: str = "spearman", output: str | None = None, ax=None):
        """Bars of the sensitivity indices of metric column `output` (default the main one) with their
        intervals, inputs ranked by size: a correlation `measure` (pearson, spearman, prcc, src; dimensionless,
        −1 to 1; PRCC beside it, as the tornado chart of the report) or ``"sobol"`` (first-order and total
        Sobol indices, fractions of the output's variance; `output`: a Sobol target).

        Without `ax`: a new `matplotlib.figure.Figure`, as the report draws it (``"sobol"`` without `output`:
        a panel per target). With `ax` (a matplotlib Axes of yours): drawn there; returns `ax`.
        """
        d = self.data
        allowed = [*d.correlation, "sobol"]
        if measure not in allowed:
            raise ValueError(f"measure: {measure!r} is not a sensitivity measure; allowed: {allowed}")
        if measure == "sobol":
            if d.sobol is None or d.sobol_targets is None:
                raise ValueError(
                    f"measure: {self.path} has no Sobol indices (computed from a config, not from a "
                    f"Monte Carlo file); allowed: {allowed[:-1]}"
                )
            if output is not None and output not in d.sobol_targets:
                raise ValueError(f"output: {output!r} has no Sobol indices; allowed: {d.sobol_targets}")
            t = None if output is None else d.sobol_targets.index(output)
            if ax is None:
                return sensitivity_report.sobol_bars_figure(d, None if t is None else [t])
            return sensitivity_report.draw_sobol(ax, d, t or 0)
        if output is not None and output not in d.outputs:
            raise ValueError(f"output: {output!r} is not a metric column of this file; allowed: {d.outputs}")
        o = None if output is None else d.outputs.index(output)
        if ax is None:
            return sensitivity_report.tornado_chart_figure(d, measure, o)
        return sensitivity_report.draw_tornado(ax, d, measure, o)

    @classmethod
    def from_data(cls, data, path, figures=(), times=None) -> SensitivityResult:
        return cls(**common_fields(data, path, figures), data=data)

    def summary(self) -> str:
        return sensitivity_report.summary_text(self.file)


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class RareEventResult(Result):
    """Rare failure probabilities of ``mc.failure``: per method ("subset", "importance") the estimate, its
    coefficient of variation, interval and rollouts (`estimates`), subset simulation's levels, the failure
    samples found. data: the `mmjax.store.rare.RareData` read back."""

    data: RareData = dataclasses.field(kw_only=True)

    @property
    def estimates(self) -> dict:
        """{method: {estimate, cov, ci_low, ci_high, rollouts, converged, plain_mc_samples, status,
        budget_reached}}; importance sampling's estimate and interval are NaN unless its status is "converged"."""
        return {
            m: {k: (r[k].item() if hasattr(r[k], "item") else r[k]) for k in ESTIMATE_KEYS if k in r}
            for m, r in (("subset", self.data.subset), ("importance", self.data.importance))
            if r is not None
        }

    @property
    def agreement(self) -> str:
        """With method = "both": "overlap" or "disjoint" (the two intervals); else "not compared: why"."""
        a = self.data.attrs.get("agreement", "not compared: an older file")
        return a.decode() if isinstance(a, bytes) else str(a)

    @property
    def estimate(self) -> float:
        """P(failure) of subset simulation, or of importance sampling when it ran alone."""
        return float(next(iter(self.estimates.values()))["estimate"])

    def plot(self, ax=None):
        """Subset simulation's conditional levels with each method's estimate and interval; without `ax` a new
        `matplotlib.figure.Figure` as the report draws it (with the failure samples beside), else into `ax`."""
        if ax is None:
            return rare_report.rare_figure(self.data)
        return rare_report.draw_levels(ax, self.data)

    @classmethod
    def from_data(cls, data, path, figures=(), times=None) -> RareEventResult:
        return cls(**common_fields(data, path, figures), data=data)

    def summary(self) -> str:
        return rare_report.summary_text(self.file)


@dataclasses.dataclass(repr=False)  # repr: the summary, not the arrays
class VerifyResult(Result):
    """A sequential decision of "P(failure) < bound": `decision` ("P < bound", "P ≥ bound", "undecided at
    max_rollouts"), `n` rollouts used and `k` failures among them, `fixed_n` what a fixed-size Clopper–Pearson
    test at the same confidence needs with no failure. data: the `mmjax.store.verify.VerifyData` read back."""

    data: VerifyData = dataclasses.field(kw_only=True)

    @property
    def decision(self) -> str:
        return str(self.data.attrs["decision"])

    @property
    def n(self) -> int:
        return int(self.data.attrs["n"])

    @property
    def k(self) -> int:
        return int(self.data.attrs["k"])

    @property
    def fixed_n(self) -> int:
        return int(self.data.attrs["fixed_n_zero"])

    @property
    def complete(self) -> bool:
        return bool(self.data.attrs["complete"])

    def plot(self, ax=None):
        """Failures against samples after each chunk with the test's boundaries: a new `matplotlib.figure.Figure`
        as the report draws it, or into the caller's `ax` (returned)."""
        return verify_report.path_figure(self.data) if ax is None else verify_report.draw_path(ax, self.data)

    @classmethod
    def from_data(cls, data, path, figures=(), times=None) -> VerifyResult:
        return cls(**common_fields(data, path, figures), data=data)

    def summary(self) -> str:
        return verify_report.summary_text(self.file)


__all__ = [
    "ComparisonResult",
    "FailureEstimate",
    "MonteCarloResult",
    "RareEventResult",
    "ReplayResult",
    "Result",
    "RunStats",
    "SensitivityResult",
    "SimulationResult",
    "SweepResult",
    "TuneResult",
    "VerifyResult",
    "WorstCaseResult",
    "common_fields",
]
