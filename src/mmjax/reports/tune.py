"""Report of a tuning file: the loss curve, default-vs-tuned histograms and tables, the printable summary."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmjax.analysis.failure import failure_probability
from mmjax.analysis.statistics import unit_of
from mmjax.domain.catalog import STATISTICS
from mmjax.reports.document import (
    Document,
    Figure,
    Section,
    Table,
    condition_rows,
    failure_table,
    provenance,
    report_folder,
)
from mmjax.reports.histograms import histogram_figure, robustness_histograms, write_percentile_tables
from mmjax.reports.montecarlo import failure_threshold
from mmjax.reports.style import RUN_COLORS, add_caption, conditions_caption, new_figure, save_figure
from mmjax.store.laws import read_laws
from mmjax.store.tune import RUNS, TuneData, read_tune

# the base position errors exist for models with a pose only (report_tune keeps the metrics present)
REPORT_METRICS = (
    "rms_total_late",
    "rms_z1_late",
    "peak_tau",
    "rms_tau",
    "chattering",
    "settling_time",
    "rms_obs_error_late",
    "rms_base_error_late",
    "max_base_error_late",
)


def loss_curve_figure(data: TuneData, out_path, caption: str | None = None) -> Path:
    """The figure of `loss_history_figure` saved at `out_path`; returns the PNG path."""
    return save_figure(loss_history_figure(data, caption), out_path)


def draw_loss_history(ax, data: TuneData):
    """Training loss per optimizer step and the validation loss at its steps (log y; 1 = the default gains'
    loss, dotted), rejected steps crossed, into the matplotlib Axes `ax`. Returns `ax`."""
    h = data.history
    steps = np.arange(len(h["loss"]))
    loss = np.asarray(h["loss"], float)
    ax.semilogy(
        steps,
        np.where(loss > 0, loss, np.nan),
        color=RUN_COLORS["tuned"],
        lw=1.4,
        marker=".",
        ms=3,
        label="training loss",
    )
    ax.semilogy(h["val_step"], h["val_loss"], "s--", color="k", ms=4, lw=1, label="validation loss")
    ax.axhline(1.0, color=RUN_COLORS["default"], lw=1.0, ls=":", label="default gains (1)")
    rej = np.flatnonzero(~h["accepted"].astype(bool))
    if rej.size:
        ax.plot(rej, h["loss"][rej], "x", color="k", ms=5, label=f"rejected steps ({rej.size})")
    ax.set_xlabel("optimizer step")
    ax.set_ylabel("loss (1 = default gains)")
    ax.set_title(
        f"loss: {data.cfg.tune.reduce} over the batch of {int(data.attrs['n_train'])} training "
        f"samples, {data.attrs['mode']} mode",
        fontsize=10,
    )
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def loss_history_figure(data: TuneData, caption: str | None = None):
    """Training and validation loss per optimizer step (log y, `draw_loss_history`), the peak-torque penalty in
    it (linear, its own panel: it is 0 at most steps, which a log axis cannot show) and every tuned gain relative
    to its start, `caption` (default: the conditions) at its foot; a `matplotlib.figure.Figure`, not saved."""
    h = data.history
    tuned = list(data.attrs["tuned"])
    channels = list(data.channels.names)
    has_pen = bool(np.any(h["peak_penalty"] > 0))
    fig = new_figure((12, 4.6))
    grid = fig.add_gridspec(2 if has_pen else 1, 2, height_ratios=(2.2, 1) if has_pen else (1,))
    ax = fig.add_subplot(grid[0, 0])
    axg = fig.add_subplot(grid[:, 1])
    steps = np.arange(len(h["loss"]))
    draw_loss_history(ax, data)
    if has_pen:
        ax.set_xlabel("")
        axp = fig.add_subplot(grid[1, 0], sharex=ax)
        axp.bar(steps, h["peak_penalty"], width=0.8, color="C1", label="peak-torque penalty (part of the loss)")
        axp.set_ylabel("penalty", fontsize=9)
        axp.grid(True, alpha=0.3)
        axp.legend(fontsize=7.5)
        ax.tick_params(labelbottom=False)
        axp.set_xlabel("optimizer step")
    styles = ["-", "--", ":", "-."]
    for i, g in enumerate(tuned):
        x = h["gains"][g]
        for j in range(x.shape[1]):
            axg.semilogy(steps, x[:, j] / x[0, j], styles[j % 4], color=f"C{i}", lw=1.2, label=f"{g}[{channels[j]}]")
    axg.set_xlabel("optimizer step")
    axg.set_ylabel("gain / default gain")
    axg.set_title("tuned gains", fontsize=10)
    axg.grid(True, which="both", alpha=0.3)
    axg.legend(fontsize=7, ncol=max(1, len(tuned) // 2))
    fig.suptitle("Gradient tuning: loss and gains per optimizer step", fontsize=11)
    add_caption(fig, conditions_caption(data.cfg) if caption is None else caption)
    return fig


def histogram_arguments(data: TuneData) -> tuple[dict, dict, dict, str]:
    """(runs {"default" | "tuned": validation metrics}, failure thresholds, metric units, caption): what the
    report draws the default-vs-tuned histograms of."""
    cfg = data.cfg
    caption = conditions_caption(cfg, int(data.attrs["n_val"]), "validation samples, held out from training")
    runs = {r: data.validation[r] for r in RUNS}
    return runs, failure_threshold(cfg, data.channels), data.channels.metric_units(), caption


def histogram_of(data: TuneData | str | Path, metric: str = "rms_total_late"):
    """The histogram `matplotlib.figure.Figure` of one validation metric of a ``tune.h5`` (default and tuned
    gains overlaid, the failure threshold, the percentile table), as the report draws it, not saved."""
    data = data if isinstance(data, TuneData) else read_tune(data)
    runs, thresholds, units, caption = histogram_arguments(data)
    if metric not in runs["default"]:
        raise ValueError(f"metric: {metric!r} is not in this file; allowed: {sorted(runs['default'])}")
    return histogram_figure(runs, metric, data.channels.names, thresholds, units=units, caption=caption)


def report_tune(path, out_dir=None, metric_names=REPORT_METRICS) -> list[str]:
    """Loss curve, histograms (default and tuned overlaid) and percentile tables of a ``tune.h5``."""
    return [str(p) for p in document(path, out_dir, metric_names).files]


def _failure(data: TuneData) -> dict:
    """P(failure) of the default and the tuned gains on the validation samples."""
    cfg = data.cfg
    return {
        r: failure_probability(data.validation[r], cfg.mc.failure, cfg.mc.confidence, data.channels.names) for r in RUNS
    }


def document(path, out_dir=None, metric_names=REPORT_METRICS) -> Document:
    """The report of a ``tune.h5``: conditions, P(failure) default vs tuned on held-out samples, the
    comparison and gain tables, the loss curve and the histograms (drawn)."""
    data = read_tune(path)
    out = report_folder(path, out_dir)
    cfg = data.cfg
    a = data.attrs
    n_val = int(a["n_val"])
    tc = cfg.tune
    conditions = condition_rows(
        cfg,
        f"{int(a['n_train'])} training, {n_val} held-out validation samples",
        data.gains["default"],
        laws=read_laws(a),
    ) + [
        (
            "tuning",
            f"{', '.join(a['tuned'])} ({tc.reduce} of the per-sample cost, {len(data.history['loss'])} "
            f"steps, training horizon {tc.horizon:g} s with the {law_attr(a, 'train')} law; validation "
            f"over the full horizon with the {law_attr(a, 'eval')} law)",
        ),
    ]
    figs = [loss_curve_figure(data, out / "loss_curve.png", conditions_caption(cfg))]
    runs, thresholds, units, caption = histogram_arguments(data)
    names = [m for m in metric_names if m in runs["default"]]
    figs += robustness_histograms(
        runs, out, names, channels=data.channels.names, units=units, caption=caption, thresholds=thresholds
    )
    comp, gains = comparison_tables(data)
    doc = Document(
        f"Gradient tuning: {cfg.run.name}",
        "tune",
        Path(path),
        conditions,
        failure_table(_failure(data), cfg.mc.failure, f"On the {n_val} held-out validation samples"),
        [
            Section("Default vs tuned", tables=[comp, gains]),
            Section("Figures", figures=[Figure(p, Path(p).stem) for p in figs]),
        ],
        provenance(a),
    )
    md, csv = write_percentile_tables(
        runs, out, names, channels=data.channels.names, units=units, header=doc.header_markdown()
    )
    summ = out / "tune_summary.md"
    summ.write_text(
        doc.header_markdown() + "\n## Default vs tuned\n\n" + comp.markdown() + "\n" + gains.markdown(),
        encoding="utf-8",
    )
    doc.files = [*figs, md, csv, md.with_suffix(".tex"), summ]
    return doc


COMPARED = ("rms_total_late", "rms_z1_late", "max_z1_late", "peak_tau", "chattering")
WORSE = 0.1  # a p95 that rose by more than this (relative) is flagged


def comparison(data: TuneData) -> dict:
    """Validation p50 / p95 of the `COMPARED` metrics (per channel), default and tuned, and the changes."""
    i50, i95 = STATISTICS.index("p50"), STATISTICS.index("p95")
    out = {}
    for m in COMPARED:
        if m not in data.stats["default"]:
            continue
        d, t = data.stats["default"][m], data.stats["tuned"][m]
        out[m] = {
            "default_p50": d[i50],
            "default_p95": d[i95],
            "tuned_p50": t[i50],
            "tuned_p95": t[i95],
            "change_p95": t[i95] / d[i95] - 1.0,
        }
    return out


def comparison_tables(data: TuneData) -> tuple[Table, Table]:
    """(default vs tuned p50 / p95 of every compared metric and channel, with units and the change of p95,
    flagged where it got worse; the gains default and tuned)."""
    channels = list(data.channels.names)
    units = data.channels.metric_units()
    rows = []
    for name, e in comparison(data).items():
        per = np.ndim(e["default_p50"]) > 0
        for k in range(len(channels)) if per else [None]:
            sel = (lambda x: x) if k is None else (lambda x, k=k: x[k])  # noqa: E731
            ch = sel(e["change_p95"])
            flag = " (worse)" if ch > WORSE else ""
            rows.append(
                [
                    name if k is None else f"{name}[{channels[k]}]",
                    unit_of(units, name, k),
                    *(f"{sel(e[c]):.4g}" for c in ("default_p50", "default_p95", "tuned_p50", "tuned_p95")),
                    f"{100 * ch:+.1f} %{flag}",
                ]
            )
    n_val = int(data.attrs["n_val"])
    comp = Table(
        ["metric", "unit", "default p50", "default p95", "tuned p50", "tuned p95", "p95 change"],
        rows,
        f"Validation on {n_val} held-out samples; '(worse)': p95 up by more than {100 * WORSE:g} %",
        align="ll" + "r" * 5,
    )
    controller, observer = read_laws(data.attrs).of(data.cfg)
    units = {p.name: p.unit for p in controller.params + observer.params}
    per_channel = lambda x: np.broadcast_to(np.asarray(x, float), (len(channels),))  # noqa: E731
    grows = [
        [
            g,
            _gain_unit(units.get(g, ""), data.channels.units),
            *(f"{x:.4g}" for x in per_channel(data.gains["default"][g])),
            *(f"{x:.4g}" for x in per_channel(data.gains["tuned"][g])),
        ]
        for g in data.gains["default"]
    ]
    gains = Table(
        ["gain", "unit", *(f"default[{c}]" for c in channels), *(f"tuned[{c}]" for c in channels)],
        grows,
        "Gains",
        align="ll" + "r" * 2 * len(channels),
    )
    return comp, gains


def law_attr(attrs: dict, which: str) -> str:
    """The training or evaluation law of a tune file ("smc(tanh)"; before 0.2 the switching alone)."""
    return str(attrs.get(f"{which}_law", attrs.get(f"{which}_switching", "")))


def _gain_unit(kind: str, units) -> str:
    """A gain's unit kind as text on these channels ("qd" -> "m/s, rad/s")."""
    per = {"qd": "/s", "qdd": "/s²"}
    if kind in per:
        return ", ".join(dict.fromkeys(f"{u}{per[kind]}" for u in units))
    return "(M̂ units)/s" if kind == "M/s" else kind


def summary_text(path) -> str:
    """Default vs tuned on the validation set, printable (markdown tables)."""
    data = read_tune(path)
    comp, gains = comparison_tables(data)
    lines = [
        f"{path}: tuned {', '.join(data.attrs['tuned'])} ({data.attrs['mode']} mode, "
        f"{len(data.history['loss'])} steps, training law {law_attr(data.attrs, 'train')}); validation on "
        f"{data.attrs['n_val']} held-out samples with the {law_attr(data.attrs, 'eval')} law",
        "",
        comp.markdown(),
        gains.markdown(),
    ]
    s = {k[8:]: data.attrs[k] for k in data.attrs if k.startswith("seconds_")}
    lines.append(
        f"time: compile {s.get('compile', 0):.1f} s, training {s.get('train', 0):.1f} s "
        f"({s.get('per_step', 0):.3f} s per step), validation {s.get('validation', 0):.1f} s"
    )
    return "\n".join(lines)
