"""Figures of single simulations, after the paper's Fig. 2–4 (host side; matplotlib figures, no pyplot)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmjax.analysis.statistics import unit_of
from mmjax.config import Config
from mmjax.domain.catalog import METRIC_INFO, OBSERVER_METRICS, ChannelInfo
from mmjax.domain.choices import ObserverKind, Status, variant_label
from mmjax.reports.document import Document, Figure, Section, Table, condition_rows, provenance, report_folder
from mmjax.reports.style import RUN_COLORS, add_caption, conditions_caption, new_figure, save_figure
from mmjax.store.laws import read_laws
from mmjax.store.simulation import read_simulation

STYLES = {
    ObserverKind.NDO: dict(color=RUN_COLORS["SMC + NDO"], lw=1.4),
    ObserverKind.NONE: dict(color=RUN_COLORS["SMC alone"], lw=1.1, ls="--"),
}
OUTSIDE = dict(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8, frameon=False)


def _titles(fig, title: str, caption: str) -> None:
    """The figure's title (what is drawn, and of which run) and its conditions caption."""
    fig.suptitle(title, fontsize=11)
    add_caption(fig, caption)


def _label(variant: str, labels: dict | None) -> str:
    """A run's name in figures: its `labels` entry (the config's, `mmjax.config.Config.variant_labels`), else the
    paper's ("SMC + NDO")."""
    return (labels or {}).get(variant) or variant_label(variant)


def _channel_label(ch: ChannelInfo, i):
    return f"{ch.names[i]} [{ch.units[i]}]"


def tracking_figure(
    runs: dict, model: ChannelInfo, path, title: str = "", caption: str = "", labels: dict | None = None
) -> str:
    """Fig. 2: position tracking (left) and tracking error (right, log |z1|), one row per channel."""
    n = model.n
    fig = new_figure((12, 2.4 * n + 0.8))
    axes = fig.subplots(n, 2, sharex=True, squeeze=False)
    first = next(iter(runs.values()))
    t = np.asarray(first["t"])
    for i in range(n):
        ax = axes[i, 0]
        ax.plot(t, first["q_d"][:, i], color="k", lw=2.2, alpha=0.35, label="desired $q_d$")
        for name, tr in runs.items():
            ax.plot(t, tr["q"][:, i], label=_label(name, labels), **STYLES.get(name, {}))
        ax.set_ylabel(_channel_label(model, i))
        ax = axes[i, 1]
        lows = []
        for name, tr in runs.items():
            err = np.abs(np.asarray(tr["q"][:, i]) - np.asarray(tr["q_d"][:, i]))
            ax.semilogy(t, np.maximum(err, 1e-12), label=_label(name, labels), **STYLES.get(name, {}))
            positive = err[1:][err[1:] > 0]
            if positive.size:
                lows.append(np.percentile(positive, 1))
        if lows:  # the error starts at exactly 0: keep the axis on the run, not on 1e-12
            ax.set_ylim(bottom=max(min(lows) / 3, 1e-12))
        ax.set_ylabel(f"|z1| [{model.units[i]}]")
        ax.grid(True, which="major", alpha=0.3)
    axes[0, 0].set_title("Position tracking")
    axes[0, 1].set_title("Tracking error |q − q_d|")
    h0, l0 = axes[0, 0].get_legend_handles_labels()
    axes[0, 1].legend(h0, l0, **OUTSIDE)
    for ax in axes[:, 0]:
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    _titles(fig, "Fig. 2: tracking" + (f", {title}" if title else ""), caption)
    return str(save_figure(fig, path))


def control_figure(
    runs: dict, model: ChannelInfo, path, title: str = "", caption: str = "", labels: dict | None = None
) -> str:
    """Fig. 3: control input per channel (axis on the bulk of the signal; each run's peak in the legend)."""
    n = model.n
    fig = new_figure((10.5, 2.2 * n + 0.8))
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)
    for i in range(n):
        ax = axes[i, 0]
        for name, tr in runs.items():
            peak = float(np.max(np.abs(tr["tau"][:, i])))
            lab = f"{_label(name, labels)}\npeak |τ| {peak:.4g} {model.torque_units[i]}"
            ax.plot(tr["t"], tr["tau"][:, i], label=lab, **STYLES.get(name, {}))
        ax.set_ylabel(f"τ_{model.names[i]} [{model.torque_units[i]}]")
        # the initial transient dominates; zoom the axis to the bulk of the signal
        vals = np.concatenate([np.asarray(tr["tau"][:, i]) for tr in runs.values()])
        lo, hi = np.percentile(vals, [0.5, 99.5])
        pad = 0.15 * (hi - lo + 1e-9)
        ax.set_ylim(lo - pad, hi + pad)
        ax.grid(True, alpha=0.3)
        ax.legend(**OUTSIDE)
    axes[-1, 0].set_xlabel("t [s]")
    _titles(
        fig,
        "Fig. 3: control input"
        + (f", {title}" if title else "")
        + "\n(axes clipped to the 0.5–99.5 % range of the signal; the peak of each run beside it)",
        caption,
    )
    return str(save_figure(fig, path))


def disturbance_figure(run: dict, model: ChannelInfo, path, title: str = "", caption: str = "") -> str:
    """Fig. 4: external disturbance, lumped disturbance and the NDO's estimate."""
    n = model.n
    fig = new_figure((10.5, 2.2 * n + 0.8))
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)
    for i in range(n):
        ax = axes[i, 0]
        ax.plot(run["t"], run["d"][:, i], color="k", lw=2.2, alpha=0.35, label="external d")
        ax.plot(run["t"], run["d_lumped"][:, i], color="C2", lw=1.0, ls=":", label="lumped (true)")
        ax.plot(run["t"], run["d_hat"][:, i], color="C0", lw=1.2, label="estimate d̂")
        ax.set_ylabel(f"d_{model.names[i]} [{model.torque_units[i]}]")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(**OUTSIDE)
    axes[-1, 0].set_xlabel("t [s]")
    _titles(fig, "Fig. 4: external disturbance and its NDO estimate" + (f", {title}" if title else ""), caption)
    return str(save_figure(fig, path))


def path_figure(
    runs: dict, model: ChannelInfo, path, title: str = "", caption: str = "", labels: dict | None = None
) -> str:
    """Base path in the x–y plane (desired vs driven), base position error and arm angles.

    For models with a pose; `runs` trajectories hold ``pose`` and ``pose_d`` (T, n_pose).
    """
    first = next(iter(runs.values()))
    t = np.asarray(first["t"])
    pose_d = np.asarray(first.get("pose_d", np.full_like(first["pose"], np.nan)))
    has_d = bool(np.all(np.isfinite(pose_d[:, :2])))
    arm = list(model.arm)
    n_right = len(arm) + (1 if has_d else 0)
    fig = new_figure((12, max(5.0, 2.0 * n_right + 1.0)))
    grid = fig.add_gridspec(max(n_right, 1), 2, width_ratios=(1.15, 1.0))
    ax = fig.add_subplot(grid[:, 0])
    if has_d:
        ax.plot(pose_d[:, 0], pose_d[:, 1], color="k", lw=5, alpha=0.2, solid_capstyle="round", label="desired path")
    for name, tr in runs.items():
        pose = np.asarray(tr["pose"])
        ax.plot(pose[:, 0], pose[:, 1], label=f"driven, {_label(name, labels)}", **STYLES.get(name, {}))
        ax.plot(pose[-1, 0], pose[-1, 1], marker="s", ms=6, color=STYLES.get(name, {}).get("color"))
    start = np.asarray(first["pose"])[0]
    ax.plot(start[0], start[1], marker="o", ms=8, color="k", ls="none", label="start")
    reach = 0.06 * max(np.ptp(pose_d[:, 0]) if has_d else 1.0, np.ptp(pose_d[:, 1]) if has_d else 1.0, 0.5)
    ax.annotate(
        "",
        xy=(start[0] + reach * np.cos(start[2]), start[1] + reach * np.sin(start[2])),
        xytext=(start[0], start[1]),
        arrowprops=dict(arrowstyle="->", color="k", lw=1.5),
    )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("Base path (axle midpoint); ■ end of run")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    row = 0
    right = []
    if has_d:
        axe = fig.add_subplot(grid[0, 1])
        lows = []
        for name, tr in runs.items():
            e = np.hypot(*(np.asarray(tr["pose"])[:, :2] - np.asarray(tr["pose_d"])[:, :2]).T)
            axe.semilogy(t, np.maximum(e, 1e-12), label=_label(name, labels), **STYLES.get(name, {}))
            positive = e[1:][e[1:] > 0]
            if positive.size:
                lows.append(np.percentile(positive, 2))
        if lows:  # the error starts at exactly 0: keep the axis on the bulk of the run
            axe.set_ylim(bottom=max(min(lows) / 3, 1e-12))
        axe.set_ylabel("|(x, y) − (x_d, y_d)| [m]")
        axe.set_title("Base position error of the reconstructed pose")
        axe.grid(True, which="major", alpha=0.3)
        axe.legend(loc="lower right", fontsize=8)
        right.append(axe)
        row = 1
    for j, i in enumerate(arm):
        axa = fig.add_subplot(grid[row + j, 1], sharex=right[0] if right else None)
        axa.plot(t, first["q_d"][:, i], color="k", lw=2.2, alpha=0.35, label="desired")
        for name, tr in runs.items():
            axa.plot(t, tr["q"][:, i], label=_label(name, labels), **STYLES.get(name, {}))
        axa.set_ylabel(_channel_label(model, i))
        axa.grid(True, alpha=0.3)
        if j == 0:
            axa.set_title("Arm joint angles (gray: desired)")
        right.append(axa)
    if right:
        right[-1].set_xlabel("t [s]")
        for a in right[:-1]:
            a.tick_params(labelbottom=False)
    _titles(fig, "Fig. 5: base path" + (f", {title}" if title else ""), caption)
    return str(save_figure(fig, path))


def simulation_figures(
    runs: dict, model: ChannelInfo, out_dir, title: str = "", caption: str = "", labels: dict | None = None
) -> list[str]:
    """Fig. 2–4 (and, for a model with a pose, the path figure) from trajectories
    {variant: trajectory dict}; `title` says which run (e.g. "sample 17 of mc.h5"), `caption` the
    conditions (`conditions_caption`). Returns the PNG paths."""
    out = Path(out_dir)
    kw = dict(title=title, caption=caption)
    paths = [
        tracking_figure(runs, model, out / "fig2_tracking.png", **kw, labels=labels),
        control_figure(runs, model, out / "fig3_control.png", **kw, labels=labels),
    ]
    if ObserverKind.NDO in runs:
        paths.append(disturbance_figure(runs[ObserverKind.NDO], model, out / "fig4_disturbance.png", **kw))
    first = next(iter(runs.values()))
    if "pose" in first and np.shape(first["pose"])[-1] >= 2:  # models with a mobile base
        paths.append(path_figure(runs, model, out / "fig5_path.png", **kw, labels=labels))
    return paths


def report_simulation(path, out_dir=None) -> list[str]:
    """Fig. 2–4 (Fig. 5 for a base path) of a ``simulate.h5``, next to it unless `out_dir`."""
    return [str(p) for p in document(path, out_dir).files]


def document(path, out_dir=None) -> Document:
    """The report of a ``simulate.h5``: conditions, the metrics of each variant, Fig. 2–4 (5) (drawn)."""
    data = read_simulation(path)
    out = report_folder(path, out_dir)
    cfg = data.cfg
    labels = cfg.variant_labels
    label = " vs ".join(_label(v, labels) for v in data.trajectories)
    figs = simulation_figures(data.trajectories, data.channels, out, label, conditions_caption(cfg), labels)
    ch = data.channels
    units = ch.metric_units()
    per_rows, run_rows = [], []
    for v, m in data.metrics.items():
        for name in ("rms_z1_late", "max_z1_late", "peak_tau", "chattering", "rms_obs_error_late"):
            if name in m and not (v == ObserverKind.NONE and name in OBSERVER_METRICS):
                vals = np.atleast_1d(np.asarray(m[name], float))
                unit = ", ".join(dict.fromkeys(unit_of(units, name, j) for j in range(ch.n)))
                per_rows.append([_label(v, labels), name, unit, *(f"{x:.4g}" for x in vals)])
        settle = float(m["settling_time"])
        base = f"{float(m['rms_base_error_late']):.4g}" if "rms_base_error_late" in m else "—"
        run_rows.append(
            [
                _label(v, labels),
                f"{settle:.4g}" if np.isfinite(settle) else "did not settle",
                base,
                Status(int(m["status"])).label,
            ]
        )
    tables = [
        Table(["run", "metric", "unit", *ch.names], per_rows, "Per channel", align="lll" + "r" * ch.n),
        Table(
            ["run", "settling time [s]", "base position error RMS, late [m]", "status"],
            run_rows,
            "Per run",
            align="lrrl",
        ),
    ]
    text = [f"{n}: {METRIC_INFO[n][1]}." for n in ("rms_z1_late", "max_z1_late", "peak_tau", "chattering")]
    figures = [Figure(Path(p), FIG_CAPTIONS.get(Path(p).stem, "")) for p in figs]
    conditions = condition_rows(cfg, "1 (nominal)", failure=False, laws=read_laws(data.attrs))
    sections = [Section("Metrics", [" ".join(text)], tables), Section("Figures", figures=figures)]
    return Document(
        f"Simulation: {cfg.run.name}",
        "simulate",
        Path(path),
        conditions,
        None,
        sections,
        provenance(data.attrs),
        [Path(p) for p in figs],
    )


FIG_CAPTIONS = {
    "fig2_tracking": "Fig. 2: joint positions against the reference (left) and the tracking error |z1| (right, log).",
    "fig3_control": "Fig. 3: control input per channel.",
    "fig4_disturbance": "Fig. 4: the external disturbance, the lumped disturbance the observer should estimate, d̂.",
    "fig5_path": "Fig. 5: the base path in the plane, its position error and the arm angles.",
}


def observer_pairs(cfg: Config, variants: list[str]) -> list[tuple[str, str]]:
    """(variant without an observer, variant with one) of `variants` that run the same controller (the same
    law and values): the pairs whose tracking ratio shows what the observer is worth. A variant the config
    does not list (simulate's run without the observer, ``output.compare_without_observer``) is an observer's."""
    observers = {v: cfg.variant_observers.get(v, v) for v in variants}
    given = {v.name: v.controller for v in cfg.mc.variants}
    law = {v: given.get(v, cfg.controller) for v in variants}
    return [
        (a, b)
        for a in variants
        if observers[a] == ObserverKind.NONE
        for b in variants
        if observers[b] != ObserverKind.NONE and law[b] == law[a]
    ]


def summary_text(cfg: Config, channels: ChannelInfo, metrics: dict, compile_seconds=None, run_seconds=None) -> str:
    """The figures the paper's scenario must show, per variant, as printable text."""
    t0 = cfg.simulation.transient
    T = cfg.simulation.horizon
    lines = []
    fmt = lambda v: "[" + ", ".join(f"{x:.3e}" for x in np.atleast_1d(v)) + "]"  # noqa: E731
    for variant, m in metrics.items():
        lines.append(
            f"{variant:>5}: tracking RMS over t ∈ [{t0:g}, {T:g}] s per channel "
            f"{channels.names}: {fmt(m['rms_z1_late'])}"
        )
        if variant != ObserverKind.NONE:  # no observer, no estimate
            lines.append(
                f"{'':>5}  disturbance-estimate RMS error over [{t0:g}, {T:g}] s: {fmt(m['rms_obs_error_late'])}"
            )
        settle = float(m["settling_time"])
        settled = f"settling time {settle:.3f} s" if np.isfinite(settle) else "did not settle"
        lines.append(f"{'':>5}  peak |τ| {fmt(m['peak_tau'])}, {settled}, status {Status(int(m['status'])).label}")
        if "rms_base_error_late" in m:  # models with a pose
            lines.append(
                f"{'':>5}  base position error over [{t0:g}, {T:g}] s: RMS "
                f"{float(m['rms_base_error_late']):.3e} m, max "
                f"{float(m['max_base_error_late']):.3e} m (whole run RMS "
                f"{float(m['rms_base_error']):.3e} m)"
            )
    # simulate's run without the observer (output.compare_without_observer) is not among the config's variants
    labels = {v: cfg.variant_labels.get(v) or variant_label(v, cfg.controller.name) for v in metrics}
    for alone, with_observer in observer_pairs(cfg, list(metrics)):
        ratio = metrics[alone]["rms_z1_late"] / metrics[with_observer]["rms_z1_late"]
        lines.append(
            f"tracking RMS ratio {labels[alone]} / {labels[with_observer]} per channel: "
            f"{', '.join(f'{r:.0f}x' if r >= 10 else f'{r:.2g}x' for r in ratio)}"
        )
    for v in compile_seconds or {}:
        lines.append(f"{v:>5}: compile {compile_seconds[v]:.2f} s, run {run_seconds[v]:.3f} s")
    return "\n".join(lines)


def file_summary(path) -> str:
    """The printable summary of a ``simulate.h5`` (`summary_text` of what it stores)."""
    data = read_simulation(path)
    return summary_text(data.cfg, data.channels, data.metrics)
