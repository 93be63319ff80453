"""Report of a Monte Carlo file: robustness histograms, percentile tables, the printable summary."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmjax.analysis.statistics import result_counts
from mmjax.domain.choices import variant_label
from mmjax.domain.specs import FailureSpec
from mmjax.reports.histograms import robustness_histograms, write_percentile_tables
from mmjax.store.montecarlo import McData, read_mc

# the base position errors exist for models with a pose only (the report keeps the metrics present)
REPORT_METRICS = ("rms_total_late", "rms_z1_late", "max_z1_late", "settling_time", "peak_tau", "chattering",
                  "rms_obs_error_late", "rms_base_error_late", "max_base_error_late")  # fmt: skip


def report_mc(path, out_dir=None, metric_names=REPORT_METRICS) -> list[str]:
    """Histograms (SMC + NDO and SMC alone overlaid) and percentile tables of a results file."""
    data = read_mc(path, (*metric_names, "status"), draws=False)  # the columns shown, not the whole file
    out = Path(out_dir) if out_dir is not None else Path(path).parent
    rows = data.rows_done
    done = (lambda x: x) if rows.all() else (lambda x: x[rows])  # no copy of a complete run's columns
    runs = {variant_label(v): {k: done(x) for k, x in ms.items()} for v, ms in data.metrics.items()}
    ch = data.channels
    spec = FailureSpec.parse(data.cfg["mc"]["failure"], channels=ch.names)
    label = spec.metric if spec.channel is None else f"{spec.metric}[{ch.names[spec.channel]}]"
    units = ch.metric_units()
    names = [m for m in metric_names if m in next(iter(runs.values()))]
    figs = robustness_histograms(runs, out, names, channels=ch.names, thresholds={label: spec.threshold}, units=units)
    md, csv = write_percentile_tables(runs, out, names, channels=ch.names, units=units)
    return [str(p) for p in figs] + [str(md), str(csv)]


def summary_text(data: McData | str | Path) -> str:
    """Failure probabilities and key percentiles, printable."""
    path = None
    if not isinstance(data, McData):
        path, data = data, read_mc(data, ("rms_total_late", "status"), draws=False)
    a = data.attrs
    lines = [f"{path or 'Monte Carlo'}: {int(a['n_chunks_done'])}/{len(data.chunks_done)} chunks, "
             f"{data.n_samples} samples{'' if data.complete else ' (INCOMPLETE)'}"]  # fmt: skip
    rows = data.rows_done
    for v, est in data.failure.items():
        m = data.metrics[v]
        x = m["rms_total_late"][rows]
        finite = x[np.isfinite(x)]
        p50, p95 = np.percentile(finite, [50, 95]) if finite.size else (np.nan, np.nan)
        worst = int(np.flatnonzero(rows)[np.argmax(np.where(np.isfinite(x), x, -np.inf))]) if finite.size else -1
        counts = result_counts(m["status"][rows])
        lines.append(
            f"{variant_label(v):>10}: P({data.cfg['mc']['failure']}) = {est.p_hat:.4f} [{est.lo:.4f}, {est.hi:.4f}] "
            f"({est.k}/{est.n}); rms_total_late p50 {p50:.3e} p95 {p95:.3e} max "
            f"{np.max(finite) if finite.size else np.nan:.3e} (worst sample {worst}); diverged {counts['diverged']}, "
            f"non-finite {counts['non_finite']}, saturated {counts['saturated']}"
        )
    return "\n".join(lines)
