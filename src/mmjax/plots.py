"""Figures of single simulations, after the paper's Fig. 2–4 (host side, matplotlib Agg)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

DPI = 130
LABELS = {"ndo": "SMC + NDO", "none": "SMC alone"}
STYLES = {"ndo": dict(color="C0", lw=1.4), "none": dict(color="C3", lw=1.1, ls="--")}


def _channel_label(model, i):
    return f"{model.channels[i]} [{model.units[i]}]"


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return str(path)


def tracking_figure(runs: dict, model, path) -> str:
    """Fig. 2: position tracking (left) and tracking error (right, log |z1|), one row per channel."""
    n = model.n
    fig, axes = plt.subplots(n, 2, figsize=(11, 2.4 * n), sharex=True, squeeze=False)
    first = next(iter(runs.values()))
    t = np.asarray(first["t"])
    for i in range(n):
        ax = axes[i, 0]
        ax.plot(t, first["q_d"][:, i], color="k", lw=2.2, alpha=0.35, label="desired $q_d$")
        for name, tr in runs.items():
            ax.plot(t, tr["q"][:, i], label=LABELS.get(name, name), **STYLES.get(name, {}))
        ax.set_ylabel(_channel_label(model, i))
        ax = axes[i, 1]
        for name, tr in runs.items():
            err = np.abs(np.asarray(tr["q"][:, i]) - np.asarray(tr["q_d"][:, i]))
            ax.semilogy(
                t, np.maximum(err, 1e-12), label=LABELS.get(name, name), **STYLES.get(name, {})
            )
        ax.set_ylabel(f"|z1| [{model.units[i]}]")
        ax.grid(True, which="major", alpha=0.3)
    axes[0, 0].set_title("Position tracking")
    axes[0, 1].set_title("Tracking error |q − q_d|")
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[0, 1].legend(loc="upper right", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    return _save(fig, path)


def control_figure(runs: dict, model, path) -> str:
    """Fig. 3: control input per channel."""
    n = model.n
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.2 * n), sharex=True, squeeze=False)
    for i in range(n):
        ax = axes[i, 0]
        for name, tr in runs.items():
            ax.plot(tr["t"], tr["tau"][:, i], label=LABELS.get(name, name), **STYLES.get(name, {}))
        ax.set_ylabel(f"τ_{model.channels[i]} [{model.torque_units[i]}]")
        # the initial transient dominates; zoom the axis to the bulk of the signal
        vals = np.concatenate([np.asarray(tr["tau"][:, i]) for tr in runs.values()])
        lo, hi = np.percentile(vals, [0.5, 99.5])
        pad = 0.15 * (hi - lo + 1e-9)
        ax.set_ylim(lo - pad, hi + pad)
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_title("Control input (axis clipped to the 0.5–99.5 % range; peak in the table)")
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    return _save(fig, path)


def disturbance_figure(run: dict, model, path) -> str:
    """Fig. 4: external disturbance, lumped disturbance and the NDO's estimate."""
    n = model.n
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.2 * n), sharex=True, squeeze=False)
    for i in range(n):
        ax = axes[i, 0]
        ax.plot(run["t"], run["d"][:, i], color="k", lw=2.2, alpha=0.35, label="external d")
        ax.plot(run["t"], run["d_lumped"][:, i], color="C2", lw=1.0, ls=":", label="lumped (true)")
        ax.plot(run["t"], run["d_hat"][:, i], color="C0", lw=1.2, label="estimate d̂")
        ax.set_ylabel(f"d_{model.channels[i]} [{model.torque_units[i]}]")
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_title("External disturbance and its NDO estimate")
    axes[0, 0].legend(loc="lower right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    return _save(fig, path)


def simulation_figures(runs: dict, model, out_dir) -> list[str]:
    """Fig. 2–4 from trajectories {variant: trajectory dict}; returns the PNG paths."""
    out = Path(out_dir)
    paths = [
        tracking_figure(runs, model, out / "fig2_tracking.png"),
        control_figure(runs, model, out / "fig3_control.png"),
    ]
    if "ndo" in runs:
        paths.append(disturbance_figure(runs["ndo"], model, out / "fig4_disturbance.png"))
    return paths
