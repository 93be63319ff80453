"""The table of job kinds: one `JobKind` per kind of results file, the one place that names its pieces.

A record holds the kind's results-file ``kind`` attribute and file name, its config sections, its runner
(`mmjax.jobs`), its store reader and writer (`mmjax.store`), its result class (`mmjax.results`), its
report document and its summary (`mmjax.reports`). `load`, `report` and `summary` read any results file
through it, `mmjax.store.files.KINDS` (what `open_results` accepts) is filled from it, and the API and the
CLI (`mmjax <job> --help` lists the record's sections) take their jobs from it. A new kind is one
`register(JobKind(...))`: its files then load, report and summarize.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mmjax.engine.batch import RunStats
from mmjax.jobs.montecarlo import run_monte_carlo
from mmjax.jobs.rare import run_rare
from mmjax.jobs.sensitivity import run_sensitivity
from mmjax.jobs.simulate import run_simulation
from mmjax.jobs.sweep import make_sweep_plan, run_sweep
from mmjax.jobs.tune import run_tune
from mmjax.jobs.verify import run_verify
from mmjax.jobs.worst import run_worst
from mmjax.reports import (
    FORMATS,
    montecarlo,
    rare,
    report_folder,
    sensitivity,
    simulation,
    sweep,
    tune,
    verify,
    worst,
    write_report,
)
from mmjax.results import (
    MonteCarloResult,
    RareEventResult,
    Result,
    SensitivityResult,
    SimulationResult,
    SweepResult,
    TuneResult,
    VerifyResult,
    WorstCaseResult,
)
from mmjax.store import montecarlo as mc_store
from mmjax.store import rare as rare_store
from mmjax.store import sensitivity as sensitivity_store
from mmjax.store import simulation as simulation_store
from mmjax.store import sweep as sweep_store
from mmjax.store import tune as tune_store
from mmjax.store import verify as verify_store
from mmjax.store import worst as worst_store
from mmjax.store.files import ResultsFileError, file_kind, register_kind


@dataclasses.dataclass(frozen=True)
class JobKind:
    """One kind of results file and the job that writes it.

    name: the job's CLI command ("mc"); kind: the file's ``kind`` attribute ("mmjax.mc"); file: its name
    ("mc.h5"); sections: the config sections the job reads (`mmjax <name> --help` lists their keys);
    requires: the section a config must have for it (None: none); run: ``run(spec, out_dir, **options)`` ->
    what the job did (``.path``: the file; a `RunStats` for the chunked jobs); read: ``read(path)`` -> the
    stored data (``cfg``, ``attrs``, ...); write: the store's writer (None where the file is derived);
    result: the `mmjax.results.Result` class, built by ``result.from_data(data, path, figures, times)``;
    document: ``document(path, out_dir)`` -> its report's `mmjax.reports.Document`; summary:
    ``summary(path)`` -> its printable summary.
    """

    name: str
    kind: str
    file: str
    result: type[Result]
    read: Callable
    document: Callable
    summary: Callable
    sections: tuple[str, ...] = ()
    requires: str | None = None
    run: Callable | None = None
    write: Callable | None = None

    def start(self, spec: Any, out_dir: Any, **options: Any) -> Any:
        """Run the job of this kind (`run`): what it did; a kind whose files are derived has no job."""
        if self.run is None:
            raise ValueError(f"{self.name}: {self.file} is derived from other results files; no job writes it")
        return self.run(spec, out_dir, **options)


KINDS: dict[str, JobKind] = {}  # kind attribute -> record, in the order registered


def register(record: JobKind) -> JobKind:
    """Add `record` to the table (replacing a record of the same kind); its files then open, load, report and
    summarize. Returns it."""
    if not record.kind or not record.name:
        raise ValueError(f"register: a job kind needs a name and a kind, got {record.name!r}, {record.kind!r}")
    KINDS[record.kind] = record
    register_kind(record.kind)
    return record


def job(name: str) -> JobKind:
    """The record of the job called `name` ("mc", "sweep", ...)."""
    for record in KINDS.values():
        if record.name == name:
            return record
    raise KeyError(f"no job kind {name!r}; known: {[r.name for r in KINDS.values()]}")


def kind_of(path) -> JobKind:
    """The record of a results file's kind (`ResultsFileError` naming the file if it is none of the table's)."""
    kind = file_kind(path)
    if kind not in KINDS:
        raise ResultsFileError(f"{path}: a {kind!r} results file, which no job kind reads")
    return KINDS[kind]


def load(path, figures=(), times: RunStats | None = None) -> Result:
    """The result object of a results file of any kind in the table (figures: the files drawn of it; times:
    what this process's run did)."""
    record = kind_of(path)
    return record.result.from_data(record.read(path), path, figures, times)


def report(path, out_dir=None, formats=FORMATS, dpi: float | None = None) -> list[str]:
    """The report of a results file of any kind (written next to it unless `out_dir`): figures (PNG at `dpi`)
    and markdown tables, ``report.html`` if "html" in `formats`, ``report.pdf`` (and a vector PDF beside each
    PNG) if "pdf"; "md" alone writes the figures and tables only. Returns the paths written."""
    record = kind_of(path)
    out = report_folder(path, out_dir)
    return write_report(lambda: record.document(Path(path), out), formats, dpi, out)


def summary(path) -> str:
    """The printable summary of a results file of any kind."""
    return kind_of(path).summary(path)


def run_sweep_spec(spec, out_dir=None, **options) -> RunStats:
    """The sweep job of a run spec (its `make_sweep_plan`; options: those of `mmjax.jobs.sweep.run_sweep`)."""
    return run_sweep(make_sweep_plan(spec), out_dir, **options)


TABLE = (
    JobKind(
        "simulate",
        simulation_store.KIND,
        "simulate.h5",
        SimulationResult,
        simulation_store.read_simulation,
        simulation.document,
        simulation.file_summary,
        ("simulation",),
        None,
        run_simulation,
        simulation_store.write_simulation,
    ),
    JobKind(
        "mc",
        mc_store.KIND,
        "mc.h5",
        MonteCarloResult,
        mc_store.read_mc,
        montecarlo.document,
        montecarlo.summary_text,
        ("mc", "uncertainty"),
        None,
        run_monte_carlo,
        mc_store.write_mc_file,
    ),
    JobKind(
        "sweep",
        sweep_store.KIND,
        "sweep.h5",
        SweepResult,
        sweep_store.read_sweep,
        sweep.document,
        sweep.summary_text,
        ("sweep", "sweep.axes"),
        "sweep",
        run_sweep_spec,
        sweep_store.write_sweep_file,
    ),
    JobKind(
        "tune",
        tune_store.KIND,
        "tune.h5",
        TuneResult,
        tune_store.read_tune,
        tune.document,
        tune.summary_text,
        ("tune",),
        "tune",
        run_tune,
        tune_store.write_tune_file,
    ),
    JobKind(
        "worst",
        worst_store.KIND,
        "worst.h5",
        WorstCaseResult,
        worst_store.read_worst,
        worst.document,
        worst.summary_text,
        ("worst",),
        None,
        run_worst,
        worst_store.write_worst_file,
    ),
    JobKind(
        "sensitivity",
        sensitivity_store.KIND,
        "sensitivity.h5",
        SensitivityResult,
        sensitivity_store.read_sensitivity,
        sensitivity.document,
        sensitivity.summary_text,
        ("sensitivity",),
        None,
        run_sensitivity,
        sensitivity_store.write_sensitivity_file,
    ),
    JobKind(
        "rare",
        rare_store.KIND,
        "rare.h5",
        RareEventResult,
        rare_store.read_rare,
        rare.document,
        rare.summary_text,
        ("rare",),
        None,
        run_rare,
        rare_store.write_rare_file,
    ),
    JobKind(
        "verify",
        verify_store.KIND,
        "verify.h5",
        VerifyResult,
        verify_store.read_verify,
        verify.document,
        verify.summary_text,
        ("verify", "mc"),
        None,
        run_verify,
        verify_store.write_verify_file,
    ),
)  # a table: one record per kind, its fields in `JobKind`'s order
for record in TABLE:
    register(record)

__all__ = ["KINDS", "TABLE", "JobKind", "job", "kind_of", "load", "register", "report", "run_sweep_spec", "summary"]
