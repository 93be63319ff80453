"""Report of a Monte Carlo file: robustness histograms, percentile tables, the printable summary."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmjax.analysis.statistics import result_counts, unresolved, worst_index
from mmjax.config import Config
from mmjax.domain.catalog import ANGLE_STEP_BOUND, METRIC_INFO, OBSERVER_METRICS
from mmjax.domain.choices import Status
from mmjax.domain.specs import FailureSpec, parse_failure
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
from mmjax.reports.histograms import (
    CHANNEL_PARTS,
    histogram_figure,
    percentile_rows,
    robustness_histograms,
    write_percentile_tables,
)
from mmjax.reports.style import conditions_caption
from mmjax.store.laws import read_laws
from mmjax.store.montecarlo import McData, read_mc

# the base position errors exist for models with a pose only (the report keeps the metrics present)
REPORT_METRICS = (
    "rms_total_late",
    "rms_z1_late",
    "max_z1_late",
    "settling_time",
    "peak_tau",
    "chattering",
    "rms_obs_error_late",
    "rms_base_error_late",
    "max_base_error_late",
    "robustness",  # of mc.requirement, when set
)


def mc_runs(data: McData) -> dict:
    """{label: metrics of the finished rows}; the observer metrics are left out of a run without one."""
    rows = data.rows_done
    done = (lambda x: x) if rows.all() else (lambda x: x[rows])  # no copy of a complete run's columns
    labels, observers = data.cfg.variant_labels, data.cfg.variant_observers
    return {
        labels[v]: {k: done(x) for k, x in ms.items() if not (observers[v] == "none" and k in OBSERVER_METRICS)}
        for v, ms in data.metrics.items()
    }


def report_mc(path, out_dir=None, metric_names=REPORT_METRICS) -> list[str]:
    """Histograms (SMC + NDO and SMC alone overlaid) and percentile tables of a results file."""
    return [str(p) for p in document(path, out_dir, metric_names).files]


def failure_threshold(cfg: Config, channels) -> dict[str, FailureSpec]:
    """{"metric" or "metric[channel]": comparison} of each comparison of the config's failure spec (the dashed
    line on that metric's figure and the P(failure) of its table; of two comparisons on one metric, the first)."""
    out: dict[str, FailureSpec] = {}
    for c in parse_failure(cfg.mc.failure, channels=channels.names).comparisons:
        out.setdefault(c.label(channels.names), c)
    return out


def histogram_of(path, metric: str = "rms_total_late"):
    """The histogram `matplotlib.figure.Figure` of one metric of an ``mc.h5`` (every variant overlaid, the
    failure threshold, the percentile table), as the report draws it, not saved."""
    data = read_mc(path, (metric, CHANNEL_PARTS.get(metric, metric), "status"), draws=False)  # and its parts
    if not any(metric in m for m in data.metrics.values()):
        raise ValueError(f"metric: {metric!r} is not in {path}; allowed: {sorted(next(iter(data.metrics.values())))}")
    ch = data.channels
    return histogram_figure(
        mc_runs(data),
        metric,
        ch.names,
        failure_threshold(data.cfg, ch),
        units=ch.metric_units(),
        caption=conditions_caption(data.cfg, int(data.rows_done.sum())),
    )


def document(path, out_dir=None, metric_names=REPORT_METRICS) -> Document:
    """The report of an ``mc.h5``: conditions, P(failure), percentiles, result codes, histograms (drawn)."""
    data = read_mc(path, (*metric_names, "status", "max_angle_step"), draws=False)  # the columns shown
    out = report_folder(path, out_dir)
    cfg = data.cfg
    runs = mc_runs(data)
    ch = data.channels
    units = ch.metric_units()
    present = set().union(*(set(m) for m in runs.values()))
    names = [m for m in metric_names if m in present]
    n = int(data.rows_done.sum())
    samples = f"{n}" + ("" if data.complete else f" of {data.n_samples} (INCOMPLETE)")
    caption = conditions_caption(cfg, n)
    figs = robustness_histograms(
        runs, out, names, channels=ch.names, thresholds=failure_threshold(cfg, ch), units=units, caption=caption
    )
    doc = Document(
        f"Monte Carlo robustness: {cfg.run.name}",
        "Monte Carlo",
        Path(path),
        condition_rows(cfg, samples, laws=read_laws(data.attrs)),
        failure_table(data.failure, cfg.mc.failure, labels=cfg.variant_labels),
        [],
        provenance(data.attrs),
    )
    md, csv = write_percentile_tables(runs, out, names, channels=ch.names, units=units, header=doc.header_markdown())
    doc.sections = [
        percentile_section(runs, names, ch.names, units),
        Section(
            "Figures",
            [f"Histograms of every run over the same bins; dashed: the failure threshold. {caption}."],
            figures=[Figure(p, _fig_caption(p)) for p in figs],
        ),
    ]
    doc.files = [*figs, md, csv, md.with_suffix(".tex")]
    return doc


def _fig_caption(path) -> str:
    name = Path(path).stem.removeprefix("hist_")
    return f"{name}: {METRIC_INFO.get(name, ('', name))[1]}."


UNRESOLVED_COLUMN = f"angle step > {ANGLE_STEP_BOUND:g} rad"


def unresolved_note(runs: dict) -> str:
    """A sentence on the samples of `runs` ({label: metrics}) that moved an angle past `ANGLE_STEP_BOUND` in
    one step, "" when none did or the files have no ``max_angle_step`` (a model without angles)."""
    counts = {k: unresolved_split(m) for k, m in runs.items() if "max_angle_step" in m}
    if not any(k for k, _ in counts.values()):
        return ""
    per = "; ".join(f"{label}: {k} ({d} of them diverged or non-finite)" for label, (k, d) in counts.items())
    return (
        f"Samples that moved an angle more than {ANGLE_STEP_BOUND:g} rad in a step ({per}): their trajectories "
        "past that step are not resolved by the fixed-step integration; their metrics and fail_time are not "
        "reliable there (docs/guide/precision.md)."
    )


def unresolved_split(metrics) -> tuple[int, int]:
    """(samples past `ANGLE_STEP_BOUND`, those of them diverged or non-finite) of one run's metrics."""
    mark = unresolved(metrics["max_angle_step"])
    status = np.asarray(metrics["status"]).reshape(-1)
    failed = (status == Status.DIVERGED) | (status == Status.NON_FINITE)
    return int(mark.sum()), int((mark & failed).sum())


def percentile_section(runs: dict, names, channels, units) -> Section:
    """The percentile table (units in a column) and the result codes of `runs` (with the samples past
    `ANGLE_STEP_BOUND`, when the runs have ``max_angle_step``), as a report section."""
    cols = ("run", "metric", "channel", "unit", "mean", "p50", "p95", "p99", "max", "worst_index", "n_nonfinite")
    fmt = lambda v: (f"{v:.4g}" if np.isfinite(v) else "—") if isinstance(v, float) else str(v)  # noqa: E731
    rows = [[fmt(r[c]) for c in cols] for r in percentile_rows(runs, names, channels, units=units)]
    tables = [
        Table(
            list(cols),
            rows,
            "Percentiles over the finished samples (non-finite values counted apart)",
            align="llll" + "r" * (len(cols) - 4),
        )
    ]
    counts = {k: result_counts(m["status"]) for k, m in runs.items() if "status" in m}
    if counts:
        codes = list(dict.fromkeys(c for cs in counts.values() for c in cs))
        marked = all("max_angle_step" in runs[k] for k in counts)
        extra = (lambda k: [str(unresolved_split(runs[k])[0])]) if marked else (lambda k: [])  # noqa: E731
        rows = [[k, str(sum(cs.values())), *(str(cs.get(c, 0)) for c in codes), *extra(k)] for k, cs in counts.items()]
        tables.append(
            Table(
                ["run", "N", *codes, *([UNRESOLVED_COLUMN] if marked else [])],
                rows,
                "Result codes" + (f"; {UNRESOLVED_COLUMN}: not resolved past that step" if marked else ""),
            )
        )
    note = unresolved_note(runs)
    return Section("Percentiles", text=[note] if note else [], tables=tables)


def summary_text(data: McData | str | Path) -> str:
    """Failure probabilities and key percentiles, printable."""
    path = None
    if not isinstance(data, McData):
        path, data = data, read_mc(data, ("rms_total_late", "status", "max_angle_step"), draws=False)
    a = data.attrs
    lines = [
        f"{path or 'Monte Carlo'}: {int(a['n_chunks_done'])}/{len(data.chunks_done)} chunks, "
        f"{data.n_samples} samples{'' if data.complete else ' (INCOMPLETE)'}"
    ]
    if "stop_rule" in a:
        lines.append(
            f"stopped early at n = {int(a['stopped_at'])} of at most {int(a['max_samples'])}: {a['stop_rule']}"
            if a["stopped_early"]
            else f"not stopped early ({a['stop_rule']} not met before {int(a['max_samples'])} samples)"
        )
    rows = data.rows_done
    labels = data.cfg.variant_labels
    for v, est in data.failure.items():
        m = data.metrics[v]
        x = m["rms_total_late"][rows]
        finite = x[np.isfinite(x)]
        p50, p95 = np.percentile(finite, [50, 95]) if finite.size else (np.nan, np.nan)
        worst = int(np.flatnonzero(rows)[worst_index(x)]) if finite.size else -1
        counts = result_counts(m["status"][rows])
        lines.append(
            f"{labels[v]:>10}: P({data.cfg.mc.failure}) = {est.p_hat:.4f} [{est.lo:.4f}, {est.hi:.4f}] "
            f"({est.k}/{est.n}); rms_total_late p50 {p50:.3e} p95 {p95:.3e} max "
            f"{np.max(finite) if finite.size else np.nan:.3e} (worst sample {worst}); diverged {counts['diverged']}, "
            f"non-finite {counts['non_finite']}, saturated {counts['saturated']}"
        )
    note = unresolved_note({labels[v]: {k: x[rows] for k, x in data.metrics[v].items()} for v in data.failure})
    if note:
        lines.append(note)
    return "\n".join(lines)
