"""Report of a worst-case file: search convergence, the worst case in the box, the baseline, the replay."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmjax.analysis.statistics import unit_of
from mmjax.config.worst import FAILURE_TARGET, parse_target
from mmjax.domain.catalog import ROBUSTNESS
from mmjax.domain.specs import parse_failure
from mmjax.reports.document import Document, Figure, Section, Table, condition_rows, provenance, report_folder
from mmjax.reports.simulation import simulation_figures
from mmjax.reports.style import new_figure, save_figure
from mmjax.store.laws import read_laws
from mmjax.store.worst import WorstData, read_worst


def search_figure(data: WorstData, path) -> Path:
    """The figure of `search_history_figure` saved at `path`; returns the PNG path."""
    return save_figure(search_history_figure(data), path)


def search_history_figure(data: WorstData):
    """The target along the ascent for every start (`draw_search`) beside the histograms of the screen and
    the random baseline (`draw_baseline`); a `matplotlib.figure.Figure`, not saved."""
    fig = new_figure((12, 4))
    ax, axb = fig.subplots(1, 2)
    draw_search(ax, data)
    draw_baseline(axb, data)
    return fig


def target_label(data: WorstData) -> str:
    """The searched target with its unit, for an axis: 'rms_tau[theta1] [N·m]'."""
    text, failure = str(data.attrs["target"]), data.cfg.mc.failure
    if text == FAILURE_TARGET:
        if len(parse_failure(failure).comparisons) > 1:
            return f"{text} (margin 1 ± (x − t)/|t|, max over or, min over and, of {failure}; > 1: fails)"
        return f"{text} (margin 1 ± (x − t)/|t| of {failure}; > 1: fails)"
    metric, ch = parse_target("worst.metric", text, data.channels.names, failure)
    unit = unit_of(data.channels.metric_units(), metric, ch)
    return f"{text} [{unit}]" if unit else text


START_COLORS = {"corner": "C0", "sobol": "C2", "screen": "C4", "random": "C1"}


def _finite(x) -> np.ndarray:
    x = np.asarray(x, np.float64)
    return x[np.isfinite(x)]


def draw_search(ax, data: WorstData):
    """The target (smoothed law, search horizon) per ascent step of every start, coloured by how the start was
    picked, the polish of the best start, the worst of the random baseline (dotted) and the worst case
    (configured law, dashed; the last line), into the matplotlib Axes `ax`. Returns `ax`."""
    v = data.history["value"]
    kinds = data.starts["kind"]
    for i in range(v.shape[1]):
        ax.plot(
            v[:, i],
            color=START_COLORS.get(kinds[i], "C7"),
            lw=0.8,
            alpha=0.7,
            label=f"ascent from {kinds[i]}" if kinds.index(kinds[i]) == i else None,
        )
    if len(data.polish):
        ax.plot(np.arange(len(data.polish)) + len(v), data.polish, color="k", lw=1.5, label="polish (best start)")
    b = _finite(data.baseline)
    if b.size:
        ax.axhline(b.max(), color="C0", ls=":", lw=1.2, label=f"worst of the random baseline: {b.max():.4g}")
    w = float(data.worst["value"])
    origin = data.worst.get("origin", "")
    ax.axhline(w, color="C3", ls="--", lw=1, label=f"worst case (configured law, from {origin}): {w:.4g}")
    ax.set_xlabel("ascent step")
    ax.set_ylabel(target_label(data))
    ax.set_title(f"{len(kinds)} starts, {int(data.attrs['n_converged'])} converged to the worst case")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    return ax


def draw_baseline(ax, data: WorstData):
    """Histograms (densities) of the target over the screening design and over the random Monte Carlo batch
    of the same wall time, each start's re-evaluated best point (ticks), the worst of the baseline (dotted)
    and the worst case (dashed), into the matplotlib Axes `ax`; every value with the configured law.
    Returns `ax`."""
    b = _finite(data.baseline)
    origin = np.asarray(data.evaluated.get("origin", []), dtype=str)
    scr = _finite(np.asarray(data.evaluated.get("value", []))[origin == "screen"]) if origin.size else np.zeros(0)
    both = np.concatenate([b, scr, _finite(data.starts["value"]), [float(data.worst["value"])]])
    bins = np.linspace(both.min(), both.max(), 41) if np.ptp(both) > 0 else 40
    if b.size:
        ax.hist(
            b, bins=bins, density=True, color="C0", alpha=0.6, label=f"random baseline ({len(data.baseline)} samples)"
        )
    if scr.size:
        ax.hist(
            scr, bins=bins, density=True, histtype="step", color="C4", lw=1.5, label=f"screen ({scr.size} Sobol points)"
        )
    ends = _finite(data.starts["value"])
    ax.plot(ends, np.zeros_like(ends), "|", color="k", ms=14, mew=1.2, label="each start's best (re-evaluated)")
    if b.size:
        ax.axvline(b.max(), color="C0", ls=":", lw=1.2, label=f"worst random: {b.max():.4g}")
    w = float(data.worst["value"])
    ax.axvline(w, color="C3", ls="--", label=f"worst case: {w:.4g}")
    ax.set_xlabel(target_label(data))
    ax.set_ylabel("density")
    ratio = f": the worst case is {w / b.max():.4f}x its worst" if b.size and b.max() > 0 else ""
    ax.set_title(f"against a random batch of the same wall time{ratio}", fontsize=9)
    ax.legend(fontsize=7)
    return ax


def box_figure(data: WorstData, path) -> Path:
    """Where the worst case lies in the box (0 = lo, 1 = hi), with every start's best point."""
    d = len(data.names)
    fig = new_figure((max(6, 0.3 * d + 2), 4))
    ax = fig.subplots()
    x = np.arange(d)
    for u in data.starts["u"]:
        ax.plot(x, u, ".", color="C7", ms=3, alpha=0.5)
    ax.plot(x, data.worst["u"], "o", color="C3", label="worst case")
    ax.set_xticks(x, data.names, rotation=60, ha="right", fontsize=7)
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("position in the box (0 = lo, 1 = hi)")
    ax.set_title("the worst case (red) and each start's best point (grey)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def report_worst(path, out_dir=None) -> list[str]:
    """Search and box figures, and Fig. 2–4 of the replayed worst case, of a ``worst.h5``."""
    return [str(p) for p in document(path, out_dir).files]


def document(path, out_dir=None) -> Document:
    """The report of a ``worst.h5``: conditions, the worst case (table), the search, the figures (drawn)."""
    data = read_worst(path)
    out = report_folder(path, out_dir)
    a, w = data.attrs, data.worst
    figs = [
        Figure(
            search_figure(data, out / "worst_search.png"),
            "The target along the ascent of every start (smoothed law) beside the screen and the random baseline "
            "(configured law); the worst case is the worst of every point evaluated.",
        ),
        Figure(box_figure(data, out / "worst_box.png"), "Where the worst case lies in the box (0: low, 1: high)."),
    ]
    if data.trajectory:
        replay = out / "worst_replay"
        replay.mkdir(exist_ok=True)
        variant = data.cfg.observer.name
        figs += [
            Figure(Path(p), f"The worst case replayed with the configured law: {Path(p).stem}.")
            for p in simulation_figures({variant: data.trajectory}, data.channels, replay)
        ]
    rows = []
    for i, n in enumerate(data.names):
        rel = w["relative_to_nominal"][i]
        rows.append(
            [
                n,
                f"{w['x'][i]:.5g}",
                f"[{data.box['lo'][i]:.4g}, {data.box['hi'][i]:.4g}]",
                f"{rel:+.1%}" if np.isfinite(rel) else "–",
                f"{w['u'][i]:.2f}",
            ]
        )
    summary = summary_text(path).splitlines()
    n_head = next(i for i, line in enumerate(summary) if line.lstrip().startswith("coordinate"))
    doc = Document(
        f"Worst case: {data.cfg.run.name}",
        "worst case",
        Path(path),
        condition_rows(data.cfg, failure=False, laws=read_laws(a)) + [("target", str(a["target"]))],
        None,
        [
            Section(
                "Worst case",
                summary[:n_head],
                tables=[Table(["coordinate", "value", "box [lo, hi]", "vs nominal", "in box (0–1)"], rows)],
            ),
            Section("Figures", figures=figs),
        ],
        provenance(data.attrs),
    )
    doc.files = [f.path for f in figs]
    return doc


def summary_text(path) -> str:
    data = read_worst(path)
    a, w = data.attrs, data.worst
    b = data.baseline[np.isfinite(data.baseline)]
    vs = float(w["value_search"])
    smoothed = f"; {vs:.6g} smoothed over the search horizon" if np.isfinite(vs) else ""
    lines = [
        f"worst case of {a['target']}: {float(w['value']):.6g} (configured law{smoothed}), from "
        f"{w.get('origin', 'the search')}: the worst of {len(data.evaluated['value'])} points evaluated"
    ]
    rob = w.get("metrics", {}).get(ROBUSTNESS)
    if rob is not None:  # the requirement's own value at the worst case: falsified where < 0
        verdict = "falsified" if float(rob) < 0 else "not falsified"
        lines.append(f"robustness of mc.requirement there: {float(rob):.6g} ({verdict}; configured law, exact)")
    if "seconds_screen" in a:
        scr = _finite(np.asarray(data.evaluated["value"])[np.asarray(data.evaluated["origin"], str) == "screen"])
        worst_scr = f", worst {scr.max():.6g}" if scr.size else ""
        lines.append(f"screen: {int(a['screen'])} Sobol points in {float(a['seconds_screen']):.1f} s{worst_scr}")
    lines += [
        f"search: {int(a['starts'])} starts x {int(a['steps'])} steps in {float(a['seconds_search']):.1f} s "
        f"(+ polish {float(a['seconds_polish']):.1f} s; compile {float(a['seconds_search_compile']):.1f} s; "
        f"{a.get('gradient_mode', 'reverse')} mode); "
        f"{int(a['n_converged'])} of {int(a['starts'])} starts converged to it "
        f"(within {float(a['converge_tol']):.0%})"
    ]
    if b.size:
        lines.append(
            f"random Monte Carlo of the search's wall time ({float(a['seconds_baseline']):.1f} s): "
            f"{len(data.baseline)} samples, worst {b.max():.6g}; the worst case is "
            f"{float(w['value']) / b.max():.3f}x that"
        )
    lines.append(f"{'coordinate':>28} {'value':>12} {'box [lo, hi]':>24} {'vs nominal':>11} {'in box':>7}")
    for i, n in enumerate(data.names):
        rel = w["relative_to_nominal"][i]
        rel_text = f"{rel:+.1%}" if np.isfinite(rel) else "-"
        lines.append(
            f"{n:>28} {w['x'][i]:>12.5g} [{data.box['lo'][i]:>10.4g}, {data.box['hi'][i]:>10.4g}] "
            f"{rel_text:>11} {w['u'][i]:>7.2f}"
        )
    return "\n".join(lines)
