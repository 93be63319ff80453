"""Figures and tables from results files (host side: matplotlib Agg, NumPy, SciPy).

`report(path, out_dir)` draws the report of any results file (simulate, Monte
Carlo, sweep, tune, worst case, sensitivity) from the file alone; `summary(path)` is its printable summary.
"""

from __future__ import annotations

from pathlib import Path

from mmjax.reports import montecarlo, sensitivity, sweep, tune, worst
from mmjax.reports.heatmaps import heatmap, stability_boundary_mesh
from mmjax.reports.histograms import percentile_table_markdown, robustness_histograms, write_percentile_tables
from mmjax.reports.margins import margin_rows
from mmjax.reports.montecarlo import report_mc
from mmjax.reports.scale_lines import scale_lines
from mmjax.reports.sensitivity import report_sensitivity
from mmjax.reports.simulation import report_simulation, simulation_figures
from mmjax.reports.simulation import summary_text as simulation_summary
from mmjax.reports.sweep import report_sweep
from mmjax.reports.tune import loss_curve_figure, report_tune
from mmjax.reports.worst import report_worst
from mmjax.store.files import file_kind
from mmjax.store.simulation import read_simulation


def report(path, out_dir=None) -> list[str]:
    """Every figure and table of a results file (written next to it unless `out_dir`); their paths."""
    kind = file_kind(path)
    draw = {"mmjax.simulate": report_simulation, "mmjax.mc": report_mc, "mmjax.sweep": report_sweep,
            "mmjax.tune": report_tune, "mmjax.worst": report_worst,
            "mmjax.sensitivity": report_sensitivity}[kind]  # fmt: skip
    return draw(Path(path), out_dir)


def summary(path) -> str:
    """The printable summary of a results file of any kind."""
    kind = file_kind(path)
    if kind == "mmjax.simulate":
        data = read_simulation(path)
        return simulation_summary(data.cfg, data.channels, data.metrics)
    return {"mmjax.mc": montecarlo.summary_text, "mmjax.sweep": sweep.summary_text,
            "mmjax.tune": tune.summary_text, "mmjax.worst": worst.summary_text,
            "mmjax.sensitivity": sensitivity.summary_text}[kind](path)  # fmt: skip


__all__ = [
    "heatmap",
    "loss_curve_figure",
    "margin_rows",
    "percentile_table_markdown",
    "report",
    "report_mc",
    "report_simulation",
    "report_sweep",
    "report_sensitivity",
    "report_tune",
    "report_worst",
    "robustness_histograms",
    "scale_lines",
    "simulation_figures",
    "stability_boundary_mesh",
    "summary",
    "write_percentile_tables",
]
