"""Report of a verify file: the decision, the test's path with its boundaries, the fixed-size comparison."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmjax.reports.document import Document, Figure, Section, Table, condition_rows, provenance, report_folder
from mmjax.reports.style import new_figure, save_figure
from mmjax.store.laws import read_laws
from mmjax.store.verify import VerifyData, read_verify


def method_text(a) -> str:
    """The test in words: 'SPRT of p0 = 0.0005 against p1 = 0.0015, α = 0.01, β = 0.01'."""
    err = f"α = {float(a['alpha']):g}, β = {float(a['beta']):g}"
    if a["method"] == "sprt":
        delta = float(a["indifference"])
        return f"SPRT of p0 = {float(a['p0']):g} against p1 = {float(a['p1']):g} (δ = {delta:g}), {err}"
    return f"Clopper–Pearson bounds at β/{int(a['looks'])} and α/{int(a['looks'])} (Bonferroni over the chunks), {err}"


def draw_path(ax, data: VerifyData):
    """Failures k against samples n after each chunk, with the test's boundaries and where it stopped, into the
    matplotlib Axes `ax`. Returns `ax`."""
    p, a = data.path, data.attrs
    n = p["n"]
    ax.step(n, p["k"], where="post", color="k", lw=1.5, label="failures k")
    acc = np.where(p["accept"] >= 0, p["accept"], np.nan)
    rej = np.where(p["reject"] <= n, p["reject"], np.nan)
    ax.plot(n, acc, color="C2", ls="--", label="'P < bound' at or below")
    ax.plot(n, rej, color="C3", ls="--", label="'P ≥ bound' at or above")
    if len(n):
        ax.axvline(int(a["n"]), color="C0", ls=":", label=f"stop: {a['decision']} at n = {int(a['n'])}")
    fixed = int(a["fixed_n_zero"])
    ax.axvline(fixed, color="C7", ls="-.", lw=0.8, label=f"fixed-size Clopper–Pearson n (no failure): {fixed}")
    ax.set_xlabel("samples n")
    ax.set_ylabel("failures k")
    ax.set_title(f"P({a['failure_spec']}) < {float(a['bound']):g}?")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    return ax


def path_figure(data: VerifyData):
    """`draw_path` on a new `matplotlib.figure.Figure` (not saved)."""
    fig = new_figure((7, 4))
    draw_path(fig.subplots(), data)
    return fig


def document(path, out_dir=None) -> Document:
    """The report of a ``verify.h5``: conditions, the decision (summary and table), the path figure."""
    data = read_verify(path)
    out = report_folder(path, out_dir)
    a = data.attrs
    fig = Figure(
        save_figure(path_figure(data), out / "verify_path.png"),
        "Failures against samples after each chunk, with the sequential test's boundaries; the test stops at the "
        "first chunk whose count crosses one.",
    )
    rows = [
        ["decision", str(a["decision"])],
        ["rollouts used", f"{int(a['n'])} ({int(a['k'])} failures)"],
        ["test", method_text(a)],
        ["fixed-size Clopper–Pearson n, no failure", str(int(a["fixed_n_zero"]))],
        ["fixed-size n at the observed rate", str(int(a["fixed_n_rate"])) if int(a["fixed_n_rate"]) >= 0 else "–"],
    ]
    doc = Document(
        f"Verify: {data.cfg.run.name}",
        "verify",
        Path(path),
        condition_rows(data.cfg, failure=False, laws=read_laws(a))
        + [("failure", str(a["failure_spec"])), ("variant", str(a["variant"]))],
        None,
        [
            Section("Decision", summary_text(path).splitlines(), tables=[Table(["", "value"], rows, align="ll")]),
            Section("Figures", figures=[fig]),
        ],
        provenance(a),
    )
    doc.files = [fig.path]
    return doc


def summary_text(path) -> str:
    """The decision, the rollouts used and the fixed-size test's, printable."""
    data = read_verify(path)
    a = data.attrs
    c, b = float(a["confidence"]), float(a["bound"])
    rate = int(a["fixed_n_rate"])
    lines = [
        f"{path}: P({a['failure_spec']}) < {b:g} ({a['variant']})? {a['decision']} after {int(a['n'])} rollouts "
        f"({int(a['k'])} failures; at most {int(a['max_rollouts'])})",
        f"test: {method_text(a)}",
        f"a fixed-size one-sided Clopper–Pearson test at {1 - float(a['beta']):g} needs "
        f"n > ln(1 − c)/ln(1 − bound): {int(a['fixed_n_zero'])} rollouts with no failure; at the observed rate "
        f"{float(a['p_hat']):.3g}: {rate if rate >= 0 else 'none decides'}",
        f"P(failure) = {float(a['p_hat']):.4g} [{float(a['ci_low']):.4g}, {float(a['ci_high']):.4g}] "
        f"(two-sided Clopper–Pearson at {c:g}; indicative after a sequential stop)",
    ]
    return "\n".join(lines)
