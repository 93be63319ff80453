"""The Python API, which the CLI stands on: one function per job, each returning a result object.

``config`` is a dict (raw or validated), a TOML path, or None for the paper's
scenario; ``overrides`` are ``section.key=value`` strings (as ``--set``) or a dict of Python values
(``{"controller.c1": 8, "mc.observers": ["ndo"]}``). Bad
input raises `mmjax.ConfigError` naming the key, before anything compiles.
Every job writes its results file under ``out`` (default ``results/<run.name>``),
draws its report there, and returns the result read back from that file. Every job runs in
float64 (`mmjax.runtime.float64`) and leaves the process's JAX settings as they were;
`configure` applies the CLI's process-wide settings (XLA CPU flags, a device per core, float64,
the compilation cache) for a script that wants its speed.
"""

from __future__ import annotations

import functools
import inspect
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

from mmjax import reports
from mmjax.config import NONE as NO_UNIT
from mmjax.config import SECTION_KEYS, ConfigError, ConfigFileError, Overrides, override_items, to_toml
from mmjax.domain.catalog import ChannelInfo
from mmjax.domain.choices import variant_label
from mmjax.engine.batch import RunStats
from mmjax.engine.lock import FolderLocked
from mmjax.engine.output import output_folder
from mmjax.engine.spec import LAW_ARGUMENTS, RunSpec, laws_lent, named_by, resolve_config
from mmjax.jobs.montecarlo import assemble_monte_carlo, replay_sample
from mmjax.jobs.repair import Repair, repair_file
from mmjax.jobs.sensitivity import sensitivity_from_mc
from mmjax.kinds import KINDS, JobKind, job
from mmjax.kinds import load as _load
from mmjax.kinds import report as _report
from mmjax.reports.compare import compare_runs
from mmjax.reports.simulation import simulation_figures
from mmjax.reports.style import conditions_caption
from mmjax.results import (
    ComparisonResult,
    MonteCarloResult,
    RareEventResult,
    ReplayResult,
    SensitivityResult,
    SimulationResult,
    SweepResult,
    TuneResult,
    VerifyResult,
    WorstCaseResult,
)
from mmjax.runtime import VERSION, configure, float64, float64_scope
from mmjax.store.files import ConfigMismatch, OutputError, ResultsFileError, file_kind, open_results, read_config
from mmjax.store.montecarlo import merge_mc

ConfigSource = Mapping | str | os.PathLike | None
load = float64(_load)  # the result object of a results file of any kind
JOB_FORMATS = ("html", "md")  # what a job's own report writes (`report` adds report.pdf)


def takes_laws(names: bool = True):
    """A job that also takes ``model=``, ``controller=`` and ``observer=`` values (a `mmjax.Model`,
    `mmjax.Controller`, `mmjax.Observer`, keyword-only, default None) beside its config: lent to the registries
    under their own names while it runs (`mmjax.engine.spec.laws_lent`), and, if `names`, set as the config's
    ``model.name``, ``controller.law``, ``observer.kind`` (``overrides``); a job of a results file (`names`
    False) gets the code of the laws the file names."""

    def decorate(job):
        signature = inspect.signature(job)
        extra = [inspect.Parameter(a, inspect.Parameter.KEYWORD_ONLY, default=None) for a in LAW_ARGUMENTS]

        @functools.wraps(job)
        def run(*args, model=None, controller=None, observer=None, **kwargs):
            values = dict(model=model, controller=controller, observer=observer)
            if names and any(v is not None for v in values.values()):
                kwargs["overrides"] = named_by(kwargs.get("overrides"), **values)
            with laws_lent(**values):
                return job(*args, **kwargs)

        run.__signature__ = signature.replace(parameters=[*signature.parameters.values(), *extra])
        return run

    return decorate


def _spec(
    config: ConfigSource, overrides: Overrides | None, samples: int | None = None, kind: JobKind | None = None
) -> RunSpec:
    extra: Overrides | None = overrides
    if samples is not None:
        if not isinstance(samples, int) or isinstance(samples, bool) or samples < 1:
            raise ConfigError(f"samples: expected a positive integer, got {samples!r}")
        if isinstance(overrides, Mapping):
            extra = {**overrides, "mc.samples": samples}
        else:
            extra = [*(overrides or []), f"mc.samples={samples}"]
    spec = RunSpec.from_config(resolve_config(config, extra))
    section = kind.requires if kind is not None else None
    if section is not None and getattr(spec.config, section) is None:
        raise ConfigError(f"{section}: this config has no [{section}] section; see sweeps/{section}_*.toml")
    return spec


def _job(
    name: str,
    config: ConfigSource,
    overrides: Overrides | None,
    out,
    report: bool,
    samples: int | None = None,
    **options,
):
    """Run job `name` of the table (`mmjax.kinds`) on a config, and `_finish` it."""
    spec = _spec(config, overrides, samples, kind=job(name))
    return _finish(job(name).start(spec, out, **options), output_folder(spec, out), report)


def _finish(run, folder, report: bool):
    """The result of what a job did (`run`: ``.path``, and ``.complete`` where it may not be), read back from
    its file, its report (`JOB_FORMATS`) drawn into `folder` first if `report` and the file is complete."""
    figs = _report(run.path, folder, JOB_FORMATS) if report and getattr(run, "complete", True) else []
    return load(run.path, [Path(p) for p in figs], run if isinstance(run, RunStats) else None)


@float64
@takes_laws()
def simulate(
    config: ConfigSource = None,
    *,
    out=None,
    overrides: Overrides | None = None,
    write: bool = True,
    figures: bool = True,
    overwrite: bool = False,
) -> SimulationResult:
    """One scenario (the paper's by default): ``simulate.h5`` and Fig. 2–4 (Fig. 5 on a base path).

    With ``write=False`` nothing is written and the result holds the arrays only (path None).
    """
    spec = _spec(config, overrides, kind=job("simulate"))
    run = job("simulate").start(spec, out, write=write, overwrite=overwrite)
    figs = []
    if figures:
        folder = output_folder(spec, out)
        folder.mkdir(parents=True, exist_ok=True)
        labels = {v.name: v.label for v in spec.variants} | spec.config.variant_labels
        labels = {v: labels.get(v, variant_label(v, spec.controller.name)) for v in run.trajectories}
        label = " vs ".join(labels.values())
        figs = [
            Path(p)
            for p in simulation_figures(
                run.trajectories, ChannelInfo.of(spec.model), folder, label, conditions_caption(spec.config), labels
            )
        ]
    if write:
        result = load(run.path, figs)
    else:
        result = SimulationResult(None, spec.config, {}, ChannelInfo.of(spec.model), figs)
        result.metrics, result.trajectories = run.metrics, run.trajectories
    result.compile_seconds, result.run_seconds = run.compile_seconds, run.run_seconds
    return result


@float64
@takes_laws()
def monte_carlo(
    config: ConfigSource,
    *,
    samples: int | None = None,
    out=None,
    overrides: Overrides | None = None,
    shard: tuple[int, int] | str = (0, 1),
    progress: bool | None = None,
    report: bool = True,
    max_chunks: int | None = None,
    overwrite: bool = False,
) -> MonteCarloResult:
    """A Monte Carlo robustness run (resumable): ``mc.h5``, histograms and percentile tables.

    samples: overrides ``mc.samples``; shard: (rank, world), "RANK/WORLD" or "auto" (from Slurm, a
    Kubernetes indexed Job, jax.distributed) to split one run over processes: sharing one ``out``
    folder (the last to finish writes ``mc.h5``; see `assemble`), or each its own (join the files
    with `merge`); max_chunks: stop after this many chunks (trial runs).
    """
    spec = _spec(config, overrides, samples, kind=job("mc"))
    stats = job("mc").start(spec, out, shard=shard, progress=progress, max_chunks=max_chunks, overwrite=overwrite)
    if stats.path is None:  # a shard of a shared folder, others still running: nothing to read yet
        return MonteCarloResult(None, spec.config, {}, ChannelInfo.of(spec.model), times=stats)
    return _finish(stats, output_folder(spec, out), report)


@float64
@takes_laws()
def compare(
    source,
    other=None,
    *,
    variants: Sequence[str] | None = None,
    samples: int | None = None,
    out=None,
    overrides: Overrides | None = None,
    progress: bool | None = None,
    overwrite: bool = False,
    formats: str | Sequence[str] = reports.FORMATS,
    dpi: float | None = None,
) -> ComparisonResult:
    """Variants side by side on the same samples: P(failure) with the exact McNemar test, paired
    bootstrap differences of the metrics, who fails where the other does not, overlaid histograms and
    exceedance curves, in ``compare/`` (``report.html``, ``report.pdf``, ``compare.md``, ``compare.csv``).

    source: an ``mc.h5`` (its variants, or `variants`; the first is the reference), or a config (its
    Monte Carlo run first, resumable: ``[[mc.variants]]``, see `mmjax.config.validation.check_variants`);
    other: a second ``mc.h5`` of the same samples (then one variant of each); dpi: of the PNGs.
    out: a config's run folder (``compare/`` goes beside its ``mc.h5``), or for results files the folder of
    the comparison (default ``compare/`` beside the first); `samples` and `overrides` apply to a config only.
    """
    paths = [Path(source)] if other is None else [Path(source), Path(other)]
    from_config = other is None and not _is_results_file(source)
    if not from_config and (samples is not None or overrides):
        given = "samples (--samples)" if samples is not None else "overrides (--set)"
        raise ConfigError(
            f"compare: {given} applies when compare runs a config; {source} is a results file, "
            "whose samples and config are fixed"
        )
    if from_config:
        mc = monte_carlo(
            source, samples=samples, out=out, overrides=overrides, progress=progress, report=False, overwrite=overwrite
        )
        if not mc.complete:
            raise ConfigError(f"compare: the Monte Carlo run in {mc.path.parent} is not complete yet")
        paths = [mc.path]
    comparison = compare_runs(paths, variants)
    where = None if from_config else out  # a config's run: compare/ beside its mc.h5
    files = reports.report_comparison(paths, where, variants, formats, dpi, comparison=comparison)
    return ComparisonResult(comparison, [Path(p) for p in files])


def _is_results_file(source) -> bool:
    return isinstance(source, (str, os.PathLike)) and Path(source).suffix == ".h5"


@float64
@takes_laws(names=False)
def assemble(folder, *, allow_partial: bool = False, report: bool = True) -> MonteCarloResult:
    """Write ``<folder>/mc.h5`` from the chunks the shards of a Monte Carlo run left in ``<folder>/mc.chunks``.

    Nothing is compiled or run. A missing chunk is refused (ValueError naming it) unless `allow_partial`.
    """
    return _finish(assemble_monte_carlo(folder, allow_partial), Path(folder), report)


@float64
@takes_laws()
def sweep(
    config: ConfigSource,
    *,
    samples: int | None = None,
    out=None,
    overrides: Overrides | None = None,
    progress: bool | None = None,
    report: bool = True,
    max_chunks: int | None = None,
    overwrite: bool = False,
) -> SweepResult:
    """A sweep over gains and uncertainty levels (resumable): ``sweep.h5``, heatmaps, lines, margins.

    samples: Monte Carlo samples per design point (overrides ``mc.samples``).
    """
    return _job(
        "sweep", config, overrides, out, report, samples, progress=progress, max_chunks=max_chunks, overwrite=overwrite
    )


@float64
@takes_laws()
def tune(
    config: ConfigSource,
    *,
    out=None,
    overrides: Overrides | None = None,
    progress: bool | None = None,
    report: bool = True,
    overwrite: bool = False,
) -> TuneResult:
    """Gradient tuning of the gains through the rollout (optax): ``tune.h5``, tuned TOML, loss curve."""
    return _job("tune", config, overrides, out, report, progress=progress, overwrite=overwrite)


@float64
def report(path, out=None, formats: str | Sequence[str] = reports.FORMATS, dpi: float | None = None) -> list[Path]:
    """The report of a results file of any kind (next to it unless `out`): figures, markdown tables,
    ``report.html`` (self-contained) and ``report.pdf`` (vector); `formats`: any of "html", "pdf", "md"
    (a list or "html,pdf"; "md" alone: figures and tables only); dpi: of the PNGs (default 130)."""
    return [Path(p) for p in _report(path, out, formats, dpi)]


@float64
@takes_laws()
def rare_event(
    config: ConfigSource,
    *,
    out=None,
    overrides: Overrides | None = None,
    progress: bool | None = None,
    report: bool = True,
    overwrite: bool = False,
) -> RareEventResult:
    """P(``mc.failure``) far out in the tail, by subset simulation and by cross-entropy importance sampling in
    standard normal space over the ``[uncertainty]`` box (resumable by level): ``rare.h5`` with each estimate,
    its coefficient of variation, interval and rollouts, the levels and their samples, and its figures.
    ``[rare]`` (optional) sets the method, the samples per level, p0, the cross-entropy iterations."""
    return _job("rare", config, overrides, out, report, progress=progress, overwrite=overwrite)


@float64
@takes_laws()
def verify(
    config: ConfigSource,
    *,
    spec: str | None = None,
    bound: float | None = None,
    confidence: float | None = None,
    out=None,
    overrides: Overrides | None = None,
    progress: bool | None = None,
    report: bool = True,
    max_chunks: int | None = None,
    overwrite: bool = False,
) -> VerifyResult:
    """Decide "P(failure) < bound" by a sequential test on the samples a Monte Carlo run of `config` draws,
    chunk by chunk, stopping once the answer is known (resumable): ``verify.h5`` with the decision, the rollouts
    used, the test's path and what a fixed-size Clopper–Pearson test needs. spec, bound, confidence: set
    ``verify.failure`` (default ``mc.failure``), ``verify.bound``, ``verify.confidence``; ``[verify]`` sets the
    rest (method, indifference, alpha, beta, max_rollouts)."""
    given = {k: v for k, v in (("failure", spec), ("bound", bound), ("confidence", confidence)) if v is not None}
    extra: Overrides
    if isinstance(overrides, Mapping):
        extra = {**overrides, **{f"verify.{k}": v for k, v in given.items()}}
    else:
        extra = [*(overrides or []), *(f"verify.{k}={json.dumps(v)}" for k, v in given.items())]
    return _job("verify", config, extra, out, report, progress=progress, max_chunks=max_chunks, overwrite=overwrite)


@float64
@takes_laws()
def worst_case(
    config: ConfigSource,
    *,
    out=None,
    overrides: Overrides | None = None,
    progress: bool | None = None,
    report: bool = True,
    overwrite: bool = False,
) -> WorstCaseResult:
    """The worst point of the ``[uncertainty]`` box for ``worst.metric`` (multi-start projected gradient ascent
    through the rollout, re-evaluated with the configured law; resumable by phase): ``worst.h5``, its figures
    and the replay of the worst case. ``[worst]`` (optional) sets starts, steps, learning rates, the metric."""
    return _job("worst", config, overrides, out, report, progress=progress, overwrite=overwrite)


@float64
@takes_laws()
def sensitivity(
    source,
    *,
    out=None,
    overrides: Overrides | None = None,
    progress: bool | None = None,
    report: bool = True,
    overwrite: bool = False,
    max_chunks: int | None = None,
) -> SensitivityResult:
    """Global sensitivity: from a Monte Carlo results file (``mc.h5``: correlations with bootstrap intervals),
    or from a config (dict or TOML: a Saltelli design through the batch runner, resumable, Sobol indices,
    correlations, exact local gradients): ``sensitivity.h5``, tornado chart, scatter matrix, Sobol bars."""
    if isinstance(source, (str, os.PathLike)) and str(source).endswith(".h5"):
        if file_kind(source) != "mmjax.mc":
            raise ResultsFileError(
                f"{source}: a {file_kind(source)!r} results file; sensitivity reads Monte Carlo "
                "files (mmjax.mc) or a config"
            )
        run = sensitivity_from_mc(source, out, overwrite=overwrite)
        return _finish(run, run.path.parent, report)
    spec = _spec(source, overrides, kind=job("sensitivity"))
    run = job("sensitivity").start(spec, out, progress=progress, overwrite=overwrite, max_chunks=max_chunks)
    if not run.complete:
        raise RuntimeError(
            f"sensitivity: {run.stats.chunks_run} chunks run, the design is not complete; run it again to resume"
        )
    return _finish(run, output_folder(spec, out), report)


@float64
@takes_laws(names=False)
def replay(path, sample: int, *, variant: str | None = None, out=None, figures: bool = True) -> ReplayResult:
    """Sample `sample` of a Monte Carlo file run again with full trajectories (and Fig. 2–4 of it)."""
    r = replay_sample(path, sample, variant)
    figs = []
    if figures:
        folder = Path(out) if out is not None else Path(path).parent / f"replay_{r.variant}_{sample}"
        folder.mkdir(parents=True, exist_ok=True)
        title = f"sample {sample} of {Path(path).name} ({variant_label(r.variant)})"
        caption = conditions_caption(r.config, extra=f"replayed sample {sample}")
        figs = [Path(p) for p in simulation_figures({r.variant: r.trajectory}, r.channels, folder, title, caption)]
    return ReplayResult(
        Path(path),
        r.config,
        {},
        r.channels,
        figs,
        sample=sample,
        variant=r.variant,
        trajectory=r.trajectory,
        metrics=r.metrics,
        stored=r.stored,
    )


@float64
def merge(paths: Sequence, out, allow_partial: bool = False) -> MonteCarloResult:
    """Join the ``mc.h5`` files of ``shard`` runs into the file one process would have written.

    Refuses an output that is an input, a shard given twice, overlapping shards and missing chunks
    (unless `allow_partial`: the file then records what is missing).
    """
    path, _ = merge_mc([Path(p) for p in paths], Path(out), allow_partial)
    return load(path)


@float64
@takes_laws(names=False)
def repair(path) -> Repair:
    """Rebuild, in place and atomically, the draws of an ``mc.h5`` that mmjax 0.1.0 stored in the wrong rows
    (its stored-draws fault: two observer variants, chunks run in pieces). The rows that were right stay bit
    for bit; a file the fault does not affect is refused, unchanged."""
    return repair_file(path)


@float64
def resolved_config(source: ConfigSource = None, overrides: Overrides | None = None) -> dict:
    """The config a run would use: every default filled in, validated (`mmjax config` prints it as TOML).

    `source`: a dict (raw or validated), a TOML path, None (the paper's scenario), or a results file
    (``.h5``, of any kind) whose stored config is returned as the run that wrote it resolved it;
    `overrides` (``section.key=value``, as ``--set``) are applied to either, and the result validated again.
    """
    if isinstance(source, (str, os.PathLike)) and str(source).lower().endswith((".h5", ".hdf5")):
        with open_results(source) as f:
            try:
                stored = read_config(f.attrs).to_dict()  # the plain tables, as the run resolved them
            except ValueError as e:  # JSON that does not decode
                raise ResultsFileError(f"{source}: its config attribute is not valid JSON ({e})") from None
        if not overrides:
            return stored
        source = stored
    return resolve_config(source, overrides)


def resolved_config_toml(source: ConfigSource = None, overrides: Overrides | None = None) -> str:
    """`resolved_config` as TOML text (what `mmjax config` prints), headed by a comment naming its source;
    `tomllib.loads` of it, validated, is that config again (None values, which TOML cannot hold, are left out
    and filled in again as defaults)."""
    cfg = resolved_config(source, overrides)
    what = source if isinstance(source, (str, os.PathLike)) else "a dict" if source else "the paper's scenario"
    given = (
        "".join(f" --set {k}={v!r}" for k, v, _ in override_items(overrides))
        if isinstance(overrides, Mapping)
        else "".join(f" --set {x}" for x in overrides or [])
    )
    return to_toml(cfg, f"mmjax config of {what}{given}")


def versions() -> dict[str, str]:
    """The versions of mmjax, JAX and jaxlib (`mmjax --version`)."""
    import jax
    import jaxlib

    return {"mmjax": VERSION, "jax": jax.__version__, "jaxlib": jaxlib.__version__}


# the errors a user can cause, besides ConfigError: a results folder of another config or in use, an output
# folder that cannot be written, a file that is not a readable results file of the kind asked for
__all__ = [
    "NO_UNIT",
    "SECTION_KEYS",  # the declared keys of every config section: `mmjax <job> --help` lists them
    "ConfigError",
    "ConfigFileError",
    "ConfigMismatch",
    "FolderLocked",
    "OutputError",
    "ResultsFileError",
    "assemble",
    "compare",
    "ComparisonResult",
    "JobKind",
    "KINDS",  # the table of job kinds (`mmjax.kinds`): each kind's sections, runner, reader, result, report
    "configure",
    "float64_scope",
    "load",
    "merge",
    "monte_carlo",
    "rare_event",
    "repair",
    "replay",
    "report",
    "resolved_config",
    "resolved_config_toml",
    "sensitivity",
    "simulate",
    "sweep",
    "tune",
    "verify",
    "versions",
    "worst_case",
]
