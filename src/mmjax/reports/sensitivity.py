"""Report of a sensitivity file: tornado chart, scatter matrix, Sobol bars, the printable summary."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmjax.reports.document import Document, Figure, Section, Table, condition_rows, provenance, report_folder
from mmjax.reports.style import new_figure, save_figure
from mmjax.store.laws import read_laws
from mmjax.store.sensitivity import SensitivityData, read_sensitivity

TORNADO_MEASURE = "spearman"
MEASURE_NAMES = {"spearman": "Spearman", "pearson": "Pearson", "prcc": "PRCC", "src": "SRC"}


def main_output(data: SensitivityData) -> int:
    """Index of the output the figures are about (``main_target``, else the first)."""
    name = str(data.attrs.get("main_target", data.outputs[0]))
    return data.outputs.index(name) if name in data.outputs else 0


def ranked_inputs(data: SensitivityData, out: int, measure: str = TORNADO_MEASURE, top: int | None = None):
    """Input indices by decreasing |measure| against output `out` (NaN last)."""
    v = np.abs(data.correlation[measure]["value"][out])
    order = np.argsort(np.where(np.isfinite(v), -v, np.inf))
    return order[:top] if top else order


def tornado_figure(data: SensitivityData, path, measure: str = TORNADO_MEASURE, top: int = 15) -> Path:
    """The figure of `tornado_chart_figure` (of the main output) saved at `path`; returns the PNG path."""
    return save_figure(tornado_chart_figure(data, measure, top=top), path)


def tornado_chart_figure(
    data: SensitivityData, measure: str = TORNADO_MEASURE, output: int | None = None, top: int = 15
):
    """The tornado chart (`draw_tornado`) of output column `output` (index; default the main output); a
    `matplotlib.figure.Figure`, not saved."""
    fig = new_figure((8, 0.35 * min(top, len(data.inputs)) + 1.5))
    draw_tornado(fig.subplots(), data, measure, output, top)
    return fig


def draw_tornado(ax, data: SensitivityData, measure: str = TORNADO_MEASURE, output: int | None = None, top: int = 15):
    """Horizontal bars of correlation `measure` (and PRCC beside it; dimensionless, −1 to 1) of output column
    `output` (index; default the main output) against its `top` inputs by |measure|, with their bootstrap
    intervals, into the matplotlib Axes `ax`. Returns `ax`."""
    out = main_output(data) if output is None else int(output)
    idx = ranked_inputs(data, out, measure, top)[::-1]
    y = np.arange(len(idx))
    bars = ((measure, 0.18, "C0"), ("prcc", -0.18, "C1")) if measure != "prcc" else (("prcc", 0.0, "C1"),)
    for m, off, color in bars:
        c = data.correlation[m]
        v, lo, hi = c["value"][out, idx], c["lo"][out, idx], c["hi"][out, idx]
        ax.barh(y + off, v, height=0.36 if len(bars) > 1 else 0.6, color=color, label=MEASURE_NAMES.get(m, m))
        ax.errorbar(v, y + off, xerr=np.abs(np.stack([v - lo, hi - v])), fmt="none", ecolor="k", lw=0.8, capsize=2)
    ax.axvline(0, color="k", lw=0.8)
    ax.set_yticks(y, [data.inputs[i] for i in idx], fontsize=8)
    ax.set_xlim(-1.05, 1.05)
    conf = float(data.attrs["confidence"])
    n = int(data.n_rows[out]) if data.n_rows is not None else int(data.attrs["n_used"])
    ax.set_xlabel(f"correlation with {data.outputs[out]} ({conf:.0%} bootstrap intervals, {n} rows)")
    ax.set_title(f"tornado: what drives {data.outputs[out]}")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(True, axis="x", alpha=0.3)
    return ax


def scatter_matrix_figure(data: SensitivityData, path, top: int = 4) -> Path:
    """Scatter matrix of the top inputs and the main output, histograms on the diagonal."""
    out = main_output(data)
    idx = list(ranked_inputs(data, out, top=top))
    cols = [data.X[:, i] for i in idx] + [data.Y[:, out]]
    labels = [data.inputs[i] for i in idx] + [data.outputs[out]]
    k = len(cols)
    fig = new_figure((2.2 * k, 2.2 * k))
    axes = fig.subplots(k, k, squeeze=False)
    for r in range(k):
        for c in range(k):
            ax = axes[r, c]
            if r == c:
                x = cols[r][np.isfinite(cols[r])]
                ax.hist(x, bins=30, color="C0", alpha=0.8)
            else:
                ax.plot(cols[c], cols[r], ".", ms=1.5, alpha=0.4, color="C0")
            if r == k - 1:
                ax.set_xlabel(labels[c], fontsize=7)
            if c == 0:
                ax.set_ylabel(labels[r], fontsize=7)
            ax.tick_params(labelsize=6)
    fig.suptitle(f"scatter matrix: top {len(idx)} inputs of {data.outputs[out]} (histograms on the diagonal)")
    return save_figure(fig, path)


def sobol_figure(data: SensitivityData, path, top: int = 15) -> Path:
    """The figure of `sobol_bars_figure` (every target) saved at `path`; returns the PNG path."""
    return save_figure(sobol_bars_figure(data, top=top), path)


def sobol_bars_figure(data: SensitivityData, targets=None, top: int = 15):
    """Sobol bars (`draw_sobol`), one panel per target index in `targets` (default every target); a
    `matplotlib.figure.Figure`, not saved."""
    targets = list(range(len(data.sobol_targets)) if targets is None else targets)
    fig = new_figure((9, 3.2 * len(targets)))
    axes = fig.subplots(len(targets), 1, squeeze=False)
    for t, ax in zip(targets, axes[:, 0], strict=True):
        draw_sobol(ax, data, t, top)
    return fig


def draw_sobol(ax, data: SensitivityData, target: int = 0, top: int = 15):
    """First-order and total Sobol indices (fractions of the target's variance, dimensionless) with their
    intervals of Sobol target `target` (index), top inputs by total index, into the matplotlib Axes `ax`.
    Returns `ax`."""
    t = int(target)
    ST, STc, S1, S1c = (data.sobol[k][t] for k in ("ST", "ST_conf", "S1", "S1_conf"))
    idx = np.argsort(-np.nan_to_num(ST))[:top]
    x = np.arange(len(idx))
    ax.bar(x - 0.2, S1[idx], 0.4, yerr=S1c[idx], capsize=2, label="first order S1", color="C0")
    ax.bar(x + 0.2, ST[idx], 0.4, yerr=STc[idx], capsize=2, label="total ST", color="C3")
    ax.set_xticks(x, [data.inputs[i] for i in idx], rotation=45, ha="right", fontsize=7)
    ax.set_ylabel("Sobol index")
    ax.set_title(
        f"Sobol indices of {data.sobol_targets[t]} ({data.attrs.get('base_samples')} base samples, "
        f"{float(data.attrs['confidence']):.0%} intervals)"
    )
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def report_sensitivity(path, out_dir=None) -> list[str]:
    """Tornado chart, scatter matrix and (from a config) Sobol bars of a ``sensitivity.h5``."""
    return [str(p) for p in document(path, out_dir).files]


def document(path, out_dir=None) -> Document:
    """The report of a ``sensitivity.h5``: conditions, correlations and Sobol indices (tables), figures (drawn)."""
    data = read_sensitivity(path)
    out = report_folder(path, out_dir)
    figs = [
        Figure(
            tornado_figure(data, out / "sensitivity_tornado.png"),
            "Rank correlations of the main metric with every sampled quantity, with bootstrap intervals.",
        ),
        Figure(
            scatter_matrix_figure(data, out / "sensitivity_scatter_matrix.png"),
            "The most influential quantities against each other and the metric; histograms on the diagonal.",
        ),
    ]
    if data.sobol is not None:
        figs.append(
            Figure(
                sobol_figure(data, out / "sensitivity_sobol.png"),
                "First-order and total Sobol indices with their intervals.",
            )
        )
    o = main_output(data)
    c = data.correlation[TORNADO_MEASURE]
    corr = Table(
        ["quantity", "Spearman", "interval"],
        [
            [data.inputs[i], f"{c['value'][o, i]:+.3f}", f"[{c['lo'][o, i]:+.3f}, {c['hi'][o, i]:+.3f}]"]
            for i in ranked_inputs(data, o)
        ],
        f"Rank correlation with {data.outputs[o]}.",
    )
    tables = [corr]
    if data.sobol is not None:
        for t, name in enumerate(data.sobol_targets):
            tables.append(
                Table(
                    ["quantity", "total index ST", "interval"],
                    [
                        [n, f"{st:.3g}", f"[{lo:.3g}, {hi:.3g}]"]
                        for n, st, lo, hi in top_sobol(data, t, top=len(data.inputs))
                    ],
                    f"Total Sobol indices of {name}.",
                )
            )
    doc = Document(
        f"Sensitivity: {data.cfg.run.name}",
        "sensitivity",
        Path(path),
        condition_rows(data.cfg, samples_text(data), failure=False, laws=read_laws(data.attrs)),
        None,
        [Section("Sensitivity", [f"Source: {data.attrs['source']}."], tables=tables), Section("Figures", figures=figs)],
        provenance(data.attrs),
    )
    doc.files = [f.path for f in figs]
    return doc


def samples_text(data: SensitivityData) -> str:
    """What the statistics are over: the Saltelli design's closed loops, or the Monte Carlo file's samples."""
    rows = f"correlations over {len(data.X)} rows"
    if "design_rows" in data.attrs:
        return (
            f"{int(data.attrs['design_rows'])} closed loops (Saltelli design, {int(data.attrs['base_samples'])} "
            f"base samples); {rows}"
        )
    if "dependent_samples" in data.attrs:
        return (
            f"{int(data.attrs['dependent_samples'])} closed loops (samples of the dependent inputs: no Sobol "
            f"indices, which assume independent ones); {rows}"
        )
    return f"{len(data.X)} Monte Carlo samples of {data.attrs['source']}; {rows}"


def top_sobol(data: SensitivityData, target: int = 0, top: int = 3) -> list[tuple[str, float, float, float]]:
    """(input, ST, ST − conf, ST + conf) of the `top` inputs by total index of a target."""
    ST, c = data.sobol["ST"][target], data.sobol["ST_conf"][target]
    return [
        (data.inputs[i], float(ST[i]), float(ST[i] - c[i]), float(ST[i] + c[i]))
        for i in np.argsort(-np.nan_to_num(ST))[:top]
    ]


def summary_text(path) -> str:
    data = read_sensitivity(path)
    out = main_output(data)
    n = int(data.n_rows[out]) if data.n_rows is not None else int(data.attrs["n_used"])
    lines = [
        f"sensitivity of {len(data.outputs)} metric columns to {len(data.inputs)} sampled quantities "
        f"({n} rows for {data.outputs[out]}; source {data.attrs['source']})"
    ]
    c = data.correlation[TORNADO_MEASURE]
    lines.append(f"strongest Spearman correlations with {data.outputs[out]}:")
    for i in ranked_inputs(data, out, top=5):
        v, lo, hi = c["value"][out, i], c["lo"][out, i], c["hi"][out, i]
        lines.append(f"  {data.inputs[i]:>28}: {v:+.3f} [{lo:+.3f}, {hi:+.3f}]")
    if data.sobol is not None:
        for t, name in enumerate(data.sobol_targets):
            lines.append(f"top total Sobol indices of {name}:")
            for inp, st, lo, hi in top_sobol(data, t):
                lines.append(f"  {inp:>28}: ST {st:.3f} [{lo:.3f}, {hi:.3f}]")
    if data.gradients is not None:
        g = data.gradients
        lines.append(f"local sensitivities d/dp (mean over {len(g['at'])} samples) of {g['targets'][0]}:")
        J = g["jacobian"][:, 0, :]
        for j in np.argsort(-np.abs(J.mean(0)))[:5]:
            lines.append(f"  {g['parameters'][j]:>28}: {J[:, j].mean():+.4g} (std {J[:, j].std():.3g})")
    return "\n".join(lines)
