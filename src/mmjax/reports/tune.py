"""Report of a tuning file: the loss curve, default-vs-tuned histograms and tables, the printable summary."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mmjax.domain.catalog import GAIN_NAMES, STATISTICS  # noqa: E402
from mmjax.reports.histograms import robustness_histograms, write_percentile_tables  # noqa: E402
from mmjax.reports.style import save_figure  # noqa: E402
from mmjax.store.tune import RUNS, TuneData, read_tune  # noqa: E402

# the base position errors exist for models with a pose only (report_tune keeps the metrics present)
REPORT_METRICS = ("rms_total_late", "rms_z1_late", "peak_tau", "rms_tau", "chattering", "settling_time",
                  "rms_obs_error_late", "rms_base_error_late", "max_base_error_late")  # fmt: skip


def loss_curve_figure(data: TuneData, out_path) -> Path:
    """Training and validation loss per optimizer step (log y), and every tuned gain relative to its start."""
    h = data.history
    tuned = list(data.attrs["tuned"])
    channels = list(data.channels.names)
    fig, (ax, axg) = plt.subplots(1, 2, figsize=(11, 4))
    steps = np.arange(len(h["loss"]))
    ax.semilogy(steps, h["loss"], color="C0", lw=1.2, label="training loss")
    ax.semilogy(h["val_step"], h["val_loss"], "o-", color="C3", ms=3, lw=1, label="validation loss")
    rej = np.flatnonzero(~h["accepted"].astype(bool))
    if rej.size:
        ax.plot(rej, h["loss"][rej], "x", color="k", ms=4, label=f"rejected steps ({rej.size})")
    if np.any(h["peak_penalty"] > 0):
        ax.semilogy(steps, np.where(h["peak_penalty"] > 0, h["peak_penalty"], np.nan), color="C2", lw=0.8,
                    alpha=0.7, label="peak-torque penalty (in the loss; gaps: 0)")  # fmt: skip
    ax.set_xlabel("optimizer step")
    ax.set_ylabel("loss (1 = default gains)")
    ax.set_title(f"loss: {data.cfg['tune']['reduce']} over the batch, mode {data.attrs['mode']}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    styles = ["-", "--", ":", "-."]
    for i, g in enumerate(tuned):
        x = h["gains"][g]
        for j in range(x.shape[1]):
            axg.semilogy(steps, x[:, j] / x[0, j], styles[j % 4], color=f"C{i}", lw=1.2,
                         label=f"{g}[{channels[j]}]")  # fmt: skip
    axg.set_xlabel("optimizer step")
    axg.set_ylabel("gain / default gain")
    axg.set_title("tuned gains")
    axg.grid(True, which="both", alpha=0.3)
    axg.legend(fontsize=7, ncol=max(1, len(tuned) // 2))
    return save_figure(fig, out_path)


def report_tune(path, out_dir=None, metric_names=REPORT_METRICS) -> list[str]:
    """Loss curve, histograms (default and tuned overlaid) and percentile tables of a ``tune.h5``."""
    data = read_tune(path)
    out = Path(out_dir) if out_dir is not None else Path(path).parent
    out.mkdir(parents=True, exist_ok=True)
    figs = [loss_curve_figure(data, out / "loss_curve.png")]
    runs = {r: data.validation[r] for r in RUNS}
    units = data.channels.metric_units()
    names = [m for m in metric_names if m in runs["default"]]
    figs += robustness_histograms(runs, out, names, channels=data.channels.names, units=units)
    md, csv = write_percentile_tables(runs, out, names, channels=data.channels.names, units=units)
    return [str(p) for p in figs] + [str(md), str(csv)]


def comparison(data: TuneData) -> dict:
    """Validation p50 / p95 of rms_total_late and of peak_tau (per channel), default and tuned, and the changes."""
    i50, i95 = STATISTICS.index("p50"), STATISTICS.index("p95")
    out = {}
    for m in ("rms_total_late", "peak_tau"):
        d, t = data.stats["default"][m], data.stats["tuned"][m]
        out[m] = {"default_p50": d[i50], "default_p95": d[i95], "tuned_p50": t[i50], "tuned_p95": t[i95],
                  "change_p95": t[i95] / d[i95] - 1.0}  # fmt: skip
    return out


def summary_text(path) -> str:
    """Default vs tuned on the validation set, printable (markdown table)."""
    data = read_tune(path)
    channels = list(data.channels.names)
    c = comparison(data)
    lines = [f"{path}: tuned {', '.join(data.attrs['tuned'])} ({data.attrs['mode']} mode, "
             f"{len(data.history['loss'])} steps, training law {data.attrs['train_switching']}); validation on "
             f"{data.attrs['n_val']} held-out samples with the {data.attrs['eval_switching']} law", "",
             "| metric | default p50 | default p95 | tuned p50 | tuned p95 | p95 change |",
             "|---|---:|---:|---:|---:|---:|"]  # fmt: skip

    def row(name, k=None):
        e = c[name]
        sel = (lambda x: x) if k is None else (lambda x: x[k])
        lines.append(f"| {name if k is None else f'{name}[{channels[k]}]'} | {sel(e['default_p50']):.4g} | "
                     f"{sel(e['default_p95']):.4g} | {sel(e['tuned_p50']):.4g} | {sel(e['tuned_p95']):.4g} | "
                     f"{100 * sel(e['change_p95']):+.1f} % |")  # fmt: skip

    row("rms_total_late")
    for k in range(len(channels)):
        row("peak_tau", k)
    lines.append("")
    lines.append("| gain | " + " | ".join(f"default[{ch}]" for ch in channels) + " | "
                 + " | ".join(f"tuned[{ch}]" for ch in channels) + " |")  # fmt: skip
    lines.append("|---|" + "---:|" * (2 * len(channels)))
    for g in GAIN_NAMES:
        d, t = data.gains["default"][g], data.gains["tuned"][g]
        lines.append(f"| {g} | " + " | ".join(f"{x:.4g}" for x in d) + " | " + " | ".join(f"{x:.4g}" for x in t)
                     + " |")  # fmt: skip
    s = {k[8:]: data.attrs[k] for k in data.attrs if k.startswith("seconds_")}
    lines.append("")
    lines.append(f"time: compile {s.get('compile', 0):.1f} s, training {s.get('train', 0):.1f} s "
                 f"({s.get('per_step', 0):.3f} s per step), validation {s.get('validation', 0):.1f} s")  # fmt: skip
    return "\n".join(lines)
