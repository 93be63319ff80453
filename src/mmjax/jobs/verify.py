"""The verify job: decide "P(failure) < bound" by a sequential test (`mmjax.analysis.sequential`), stopping at the
first chunk after which the answer is known.

The samples are a Monte Carlo run's (`mmjax.jobs.montecarlo`): sample i draws from ``fold_in(key(run.seed), i)``,
in chunks of ``mc.chunk_size`` through the same compiled chunk program, so its rows are bitwise those of
``mc.h5`` of the same config. Each chunk is journaled under ``verify.chunks/`` (a killed run resumes, replaying
the journal into the test) and fed to the test in chunk order (`mmjax.jobs.stopping.ChunkOrder`): where it stops
is a function of the sample stream alone. ``verify.h5`` (`mmjax.store.verify`) holds the decision, the test's
path per chunk, each sample's failure, and what a fixed-size Clopper–Pearson test would have needed.
"""

from __future__ import annotations

from mmjax.analysis.failure import failure_mask
from mmjax.analysis.sequential import Monitor, make_test
from mmjax.domain.catalog import ChannelInfo
from mmjax.domain.specs import parse_failure
from mmjax.engine.batch import Progress, RunStats, group_of, run_journaled
from mmjax.engine.chunks import layout_for, layout_record
from mmjax.engine.compiled import chunk_request, compile_chunks
from mmjax.engine.journal import ChunkJournal
from mmjax.engine.output import output_folder, run_folder
from mmjax.engine.rows import mc_arguments
from mmjax.engine.spec import RunSpec
from mmjax.jobs.stopping import ChunkOrder
from mmjax.runtime import provenance
from mmjax.store.verify import write_verify_file


def run_verify(
    spec: RunSpec, out_dir=None, progress: bool | None = None, max_chunks: int | None = None, overwrite: bool = False
) -> RunStats:
    """Run (or resume) the verify job of `spec` (its ``[verify]``); returns what the runner did (``.path``:
    ``verify.h5``; ``.complete``: decided, or undecided after ``max_rollouts``). max_chunks: stop after this many
    chunks (an incomplete file: rerun to resume)."""
    with run_folder(output_folder(spec, out_dir), "verify.h5", spec.config.json, overwrite) as out:
        return _verify(spec, out, progress, max_chunks, overwrite)


def _verify(spec: RunSpec, out, progress, max_chunks, overwrite) -> RunStats:
    cfg, section = spec.config, spec.config.verify
    variant = section.variant or cfg.variant_names[0]
    text = section.failure or cfg.mc.failure
    channels = ChannelInfo.of(spec.model)
    failure = parse_failure(text, channels=channels.names)
    layout = layout_for(section.max_rollouts or cfg.mc.samples, cfg.mc.chunk_size, spec.n_steps)
    test = make_test(
        section.method,
        section.bound,
        section.confidence,
        section.indifference,
        layout.n_chunks,
        section.alpha,
        section.beta,
    )
    journal = ChunkJournal(out / "verify.chunks", cfg.json, layout_record(layout), overwrite)
    monitor, looked = Monitor(test), []  # looked: (failed, status) of each chunk fed to the test, in order

    def summarize(arrays):
        return failure_mask(failure, group_of(arrays, variant), channels.names), arrays[f"{variant}/status"]

    def look(c, chunk) -> bool:
        looked.append(chunk)
        return monitor.add(len(chunk[0]), int(chunk[0].sum())) or c == layout.n_chunks - 1

    stopper = ChunkOrder(summarize, look)
    if stopper.replay(journal, layout):
        max_chunks = 0  # decided (or at max_rollouts) before: nothing to run

    def assemble(chunks, schema):
        complete = stopper.stopped_at is not None
        info = dict(failure_spec=text, variant=variant, max_rollouts=layout.n_rows, chunk_size=layout.chunk_size)
        path = write_verify_file(out / "verify.h5", cfg, provenance(spec.seed), channels, test, monitor, looked, info)
        return path, complete

    stats = run_journaled(
        journal,
        layout,
        lambda: compile_chunks({variant: chunk_request(spec, variant, layout.call_rows)}),
        lambda rows: {variant: mc_arguments(spec, rows, variant=variant)},
        assemble,
        lambda: None,
        spec.n_steps,
        Progress(f"verify {spec.name}", "sample", 1, progress),
        (0, 1),
        max_chunks,
        stopper,
    )
    stats.complete = stopper.stopped_at is not None
    return stats
