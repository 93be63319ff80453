"""Monte Carlo results files (``mc.h5``): assemble from chunks, read back, merge shards.

Layout (h5py; every axis a named dimension, see `mmjax.store.files.put`, so xarray opens it)::

    attrs: kind="mmjax.mc", schema_version, config (JSON), config_hash, provenance, n_samples,
           chunk_size, channels, channel_units, input_units, laws (JSON, `mmjax.store.laws`), complete,
           n_chunks_done; with mc.half_width or mc.target_cov: stop_rule, stopped_early, max_samples
           (mc.samples) and, where the rule was met, stopped_at (= n_samples: the samples kept)
    /sample (N,), /channel (n,), /statistic (7,)   dimension scales (coordinates)
    /chunks_done (n_chunks,) bool             which chunks are in the file
    /draws/<name> (N, ...)                    per-sample drawn parameters and disturbances
    /<variant>/metrics/<name> (N[, n])        per-sample metrics (variant: ndo | none)
    /<variant>/stats/<name> (7[, n])          mean, std, p50, p90, p95, p99, max
    /<variant>/worst/<name> ([n])             index of the worst sample
    /<variant> attrs: failure_spec, failure_k, failure_n, failure_p, failure_ci_low/high, confidence

Rows of chunks not (yet) run are NaN (status −1). Written by `atomic_h5`: the
file is always the previous complete version or the new one, never torn.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from mmjax.analysis.failure import FailureEstimate, failure_probability
from mmjax.analysis.statistics import batch_statistics, worst_index
from mmjax.config import Config, step_count
from mmjax.domain.catalog import METRIC_INFO, NOT_SUMMARIZED, STATISTICS, ChannelInfo, draw_dims, draw_info, metric_dims
from mmjax.runtime import PROVENANCE_KEYS, jax_text, now, same_jax
from mmjax.store.files import (
    ResultsFileError,
    atomic_h5,
    atomic_h5_update,
    dimension_scale,
    open_results,
    put,
    read_channels,
    read_config,
    storage_rows,
    write_header,
)
from mmjax.store.laws import FileLaws, read_laws

KIND = "mmjax.mc"


def write_mc_file(
    path,
    cfg: Config,
    prov: dict,
    channels: ChannelInfo,
    n_samples: int,
    chunk_size: int,
    schema: tuple[dict, dict],
    chunks: Mapping[int, dict],
    laws: FileLaws | None = None,
    attrs: dict | None = None,
) -> tuple[Path, bool]:
    """Write ``mc.h5`` from chunk arrays {c: {"draws/x": rows, "<variant>/<metric>": rows}} (laws: see
    `mmjax.store.files.write_header`; attrs: more file attributes, e.g. where a run stopped early).

    schema: ({metric: (shape, dtype)}, {draw: (shape, dtype)}) of one sample. `chunks` may read
    each chunk when asked (`mmjax.engine.journal.LazyChunks`): the datasets are written in blocks
    of a few chunks and the statistics computed one metric at a time, so memory holds a block and
    one metric column, not the run. Returns (path, complete).
    """
    metric_schema, draw_schema = schema
    n_chunks = -(-n_samples // chunk_size)
    cfg = Config.of(cfg)
    variants = cfg.variant_names
    done = np.zeros(n_chunks, bool)
    done[[int(c) for c in chunks]] = True
    complete = bool(done.all())
    rows_done = np.repeat(done, chunk_size)[:n_samples]
    with atomic_h5(path) as f:
        write_header(
            f,
            KIND,
            cfg,
            prov,
            channels,
            laws,
            n_samples=n_samples,
            chunk_size=chunk_size,
            complete=complete,
            n_chunks_done=int(done.sum()),
            **(attrs or {}),
        )
        f.attrs["end_time"] = now()
        dimension_scale(f, "sample", np.arange(n_samples), "Monte Carlo sample index")
        dimension_scale(f, "channel", channels.names, "channel (joint or base coordinate)")
        dimension_scale(f, "statistic", STATISTICS, "statistic over the samples")
        put(f, "chunks_done", done, description="the chunk is in the file", dims=("chunk",))
        targets = {}  # key in a chunk -> dataset
        columns = [(f"draws/{k}", f"draws/{k}", k, sd) for k, sd in draw_schema.items()]
        columns += [(f"{v}/{k}", f"{v}/metrics/{k}", k, sd) for v in variants for k, sd in metric_schema.items()]
        for key, name, short, (shape, dt) in columns:
            if key.startswith("draws/"):
                (unit, desc), trailing = draw_info(short), draw_dims(short, len(shape))
            else:
                (unit, desc), trailing = METRIC_INFO[short], metric_dims(short)
            targets[key] = put(
                f,
                name,
                None,
                channels.dataset_units(unit),
                desc,
                chunk_rows=chunk_size,
                dims=("sample", *trailing),
                shape=(n_samples, *shape),
                dtype=dt,
            )
        write_rows(targets, chunks, chunk_size, storage_rows(n_samples, chunk_size))
        labels = cfg.variant_labels
        for v in variants:
            g = f[v]
            g.attrs["label"] = labels[v]
            if not rows_done.any():
                continue
            for k in metric_schema:
                if k in NOT_SUMMARIZED:
                    continue
                column = g[f"metrics/{k}"][()]
                done_rows = column[rows_done]
                unit, desc = METRIC_INFO[k]
                put(
                    g,
                    f"stats/{k}",
                    batch_statistics(done_rows),
                    channels.dataset_units(unit),
                    f"statistics of: {desc}",
                    dims=("statistic", *metric_dims(k)),
                    statistics=list(STATISTICS),
                    n_finite=np.isfinite(done_rows).sum(0),
                )  # the samples each statistic is over
                # the global sample index (rows not in this file are NaN, never the worst)
                put(
                    g,
                    f"worst/{k}",
                    worst_index(column),
                    dims=metric_dims(k),
                    description=f"sample index of the largest {k}",
                )
            metrics = DoneColumns(g["metrics"], rows_done)
            est = failure_probability(metrics, cfg.mc.failure, cfg.mc.confidence, channels=channels.names)
            g.attrs.update(
                {
                    "failure_spec": cfg.mc.failure,
                    "failure_k": est.k,
                    "failure_n": est.n,
                    "failure_p": est.p_hat,
                    "failure_ci_low": est.lo,
                    "failure_ci_high": est.hi,
                    "confidence": cfg.mc.confidence,
                }
            )
    return Path(path), complete


def write_rows(targets: dict, chunks: Mapping[int, dict], chunk_size: int, block_rows: int) -> None:
    """Fill datasets `targets` {key: (N, ...) dataset} from `chunks`, one block of whole HDF5 chunks at a time.

    Each chunk is read once; a block whose chunks are all there is written in one piece per dataset
    (whole HDF5 chunks: compressed once), else chunk by chunk.
    """
    per_block = max(1, block_rows // chunk_size)

    def column(part: dict, key: str, ds) -> np.ndarray:
        """A chunk's rows of `key`; NaN rows for a metric the chunk's version did not compute (a journal
        resumed by a later version: ``max_angle_step`` is newer than mmjax 0.1.0's journals)."""
        if key in part:
            return part[key]
        n = len(next(iter(part.values())))
        return np.full((n, *ds.shape[1:]), np.nan, ds.dtype)

    blocks: dict[int, list[int]] = {}
    for c in sorted(int(c) for c in chunks):
        blocks.setdefault(c // per_block, []).append(c)
    for b, cs in blocks.items():
        parts = [chunks[c] for c in cs]
        if cs == list(range(b * per_block, b * per_block + len(cs))):  # contiguous from the block start
            lo = cs[0] * chunk_size
            for key, ds in targets.items():
                rows = np.concatenate([column(p, key, ds) for p in parts])
                ds[lo : lo + len(rows)] = rows
            continue
        for c, arrays in zip(cs, parts, strict=True):
            for key, ds in targets.items():
                rows = column(arrays, key, ds)
                ds[c * chunk_size : c * chunk_size + len(rows)] = rows


class DoneColumns(Mapping):
    """{metric: its finished rows} of a ``<variant>/metrics`` group, each read when asked."""

    def __init__(self, group, rows_done: np.ndarray):
        self.group, self.rows_done = group, rows_done

    def __getitem__(self, name):
        return self.group[name][()][self.rows_done]

    def __contains__(self, name):
        return name in self.group

    def __iter__(self):
        return iter(self.group)

    def __len__(self):
        return len(self.group)


@dataclasses.dataclass
class McData:
    """A Monte Carlo file read back: metrics[variant][name] (N, ...), draws[name] (N, ...).

    failure[variant]: the stored `FailureEstimate` (absent while no chunk is done).
    """

    cfg: Config
    channels: ChannelInfo
    metrics: dict
    draws: dict
    chunks_done: np.ndarray
    chunk_size: int
    failure: dict
    attrs: dict

    @property
    def complete(self) -> bool:
        return bool(self.chunks_done.all())

    @property
    def n_samples(self) -> int:
        return int(self.attrs["n_samples"])

    @property
    def rows_done(self) -> np.ndarray:
        """(N,) bool: the samples whose chunk is in the file."""
        return np.repeat(self.chunks_done, self.chunk_size)[: self.n_samples]


def read_mc(path, metric_names=None, draws: bool = True, allow_draws_fault: bool = False) -> McData:
    """A Monte Carlo file read back; `metric_names`: only these metrics (those present), `draws`: whether
    to read the draws (a report of a million samples reads the few columns it shows).

    A file with the stored-draws fault of mmjax 0.1.0 (`draws_fault`) is refused with the repair command,
    unless `allow_draws_fault` (`mmjax repair` reads it so).
    """
    with open_results(path, KIND) as f:
        fault = draws_fault(f.attrs)
        if fault is not None and not allow_draws_fault:
            n = int(f.attrs["n_samples"])
            raise ResultsFileError(
                f"{path}: its draws/* are wrong in {fault.wrong(n)} of {n} samples "
                f"({fault.text()}); the metrics are right. Rebuild the draws in place with "
                f"`mmjax repair {path}`"
            )
        cfg = read_config(f.attrs)
        variants = cfg.variant_names
        wanted = (lambda k: True) if metric_names is None else set(metric_names).__contains__
        metrics = {v: {k: f[f"{v}/metrics/{k}"][()] for k in f[f"{v}/metrics"] if wanted(k)} for v in variants}
        draws = {k: f[f"draws/{k}"][()] for k in f["draws"]} if draws and "draws" in f else {}
        failure = {}
        for v in variants:
            a = f[v].attrs
            if "failure_k" in a:
                failure[v] = FailureEstimate(
                    int(a["failure_k"]),
                    int(a["failure_n"]),
                    float(a["failure_p"]),
                    float(a["failure_ci_low"]),
                    float(a["failure_ci_high"]),
                )
        return McData(
            cfg,
            read_channels(f.attrs),
            metrics,
            draws,
            f["chunks_done"][()],
            int(f.attrs["chunk_size"]),
            failure,
            dict(f.attrs),
        )


# ----------------------------------------------------------------------------- the stored-draws fault of 0.1.0

# mmjax 0.1.0 ran long chunks in pieces (from 1,000 steps on, chunk sizes a multiple of 128 above 128, in
# pieces of 128 rows) and, with two or more observer variants, kept each piece's draws once per variant: piece
# j of a chunk stored the draws of piece j // V. The metrics were right. The rule below is what 0.1.0 did,
# frozen (not the runner's piece rule of today, which may change).
DRAWS_FAULT_VERSIONS = ("0.1.0",)
FAULT_PIECE_ROWS, FAULT_MIN_STEPS = 128, 1000
REPAIRED = "draws_repaired"  # the attribute that records a repair (`rewrite_draws`)


@dataclasses.dataclass(frozen=True)
class DrawsFault:
    """How the fault laid out a file's draws: chunks of `chunk_size` rows in `pieces` pieces, `variants` variants."""

    chunk_size: int
    pieces: int
    variants: int

    def source_rows(self, n_rows: int) -> np.ndarray:
        """(n_rows,) the row whose draws the faulty version stored in each row."""
        chunk, local = np.divmod(np.arange(n_rows), self.chunk_size)
        rows = self.chunk_size // self.pieces
        piece, within = np.divmod(local, rows)
        return chunk * self.chunk_size + piece // self.variants * rows + within

    def wrong(self, n_rows: int) -> int:
        """How many of `n_rows` rows hold another row's draws."""
        return int(np.sum(self.source_rows(n_rows) != np.arange(n_rows)))

    def text(self) -> str:
        return (
            f"the stored-draws fault of mmjax 0.1.0: chunks of {self.chunk_size} in {self.pieces} pieces, "
            f"{self.variants} observer variants"
        )


def draws_fault(attrs) -> DrawsFault | None:
    """The fault of a Monte Carlo file, judged from what its attributes record (the mmjax version, chunk size,
    observer variants and step count; a repaired file records ``draws_repaired``); None when not affected."""
    if attrs.get("kind") != KIND or str(attrs.get("mmjax_version")) not in DRAWS_FAULT_VERSIONS:
        return None
    if REPAIRED in attrs:
        return None
    cfg = read_config(attrs)
    sim = cfg.simulation
    n_steps = step_count(sim.horizon, sim.dt, "simulation.horizon")
    return layout_fault(int(attrs["chunk_size"]), len(cfg.variant_names), n_steps)


def layout_fault(chunk_size: int, n_variants: int, n_steps: int) -> DrawsFault | None:
    """The fault of mmjax 0.1.0 for chunks of `chunk_size` rows, `n_variants` variants, `n_steps` steps (a file's
    layout or a journal's); None where that version stored every draw in its place."""
    whole = chunk_size % FAULT_PIECE_ROWS == 0 and chunk_size > FAULT_PIECE_ROWS
    pieces = chunk_size // FAULT_PIECE_ROWS if whole and n_steps >= FAULT_MIN_STEPS else 1
    return DrawsFault(chunk_size, pieces, n_variants) if pieces > 1 and n_variants > 1 else None


def rewrite_draws(path, draws: dict[str, np.ndarray], note: str) -> Path:
    """Replace the ``draws/*`` datasets of `path` with `draws` {name: (N, ...)} and record `note` as its
    `REPAIRED` attribute, atomically (`atomic_h5_update`)."""
    with atomic_h5_update(path) as f:
        for k, v in draws.items():
            f[f"draws/{k}"][...] = v
        f.attrs[REPAIRED] = note
    return Path(path)


def merge_mc(paths, out_path, allow_partial: bool = False) -> tuple[Path, bool]:
    """Join the files of several shards (same config) into the file one process would write.

    Refused: an output that is one of the inputs, the same file twice, shards of another config, chunk size,
    jax or jaxlib, shards that overlap (a chunk in two of them), and a missing chunk unless `allow_partial`
    (the file then says ``partial``).
    """
    paths = [Path(p) for p in paths]
    out_path = Path(out_path)
    resolved = [p.resolve() for p in paths]
    if out_path.resolve() in resolved:
        raise ValueError(f"--out {out_path}: is one of the input shards; merge writes a new file, give another --out")
    for i, r in enumerate(resolved):
        if r in resolved[:i]:
            raise ValueError(f"{paths[i]}: given twice; every shard once")
    parts = [read_mc(p) for p in paths]
    first = parts[0]
    for p, part in zip(paths, parts, strict=True):
        if part.attrs["config_hash"] != first.attrs["config_hash"] or part.chunk_size != first.chunk_size:
            raise ValueError(f"{p}: results of a different config or chunk size than {paths[0]}; cannot merge")
        if not same_jax(part.attrs, first.attrs):
            raise ValueError(
                f"{p}: made by {jax_text(part.attrs)}, {paths[0]} by {jax_text(first.attrs)}; shards of "
                "two JAX versions are not merged (their numbers differ in the last digits)"
            )
    cfg, n, cs = first.cfg, first.n_samples, first.chunk_size
    owner: dict[int, Path] = {}
    chunks = {}
    for p, part in zip(paths, parts, strict=True):
        for c in np.flatnonzero(part.chunks_done):
            if int(c) in owner:
                raise ValueError(f"{p}: chunk {int(c)} is also in {owner[int(c)]}; shards must not overlap")
            owner[int(c)] = p
            rows = slice(c * cs, min((c + 1) * cs, n))
            arrays = {f"draws/{k}": v[rows] for k, v in part.draws.items()}
            for var, ms in part.metrics.items():
                arrays.update({f"{var}/{k}": v[rows] for k, v in ms.items()})
            chunks[int(c)] = arrays
    missing = [c for c in range(len(first.chunks_done)) if c not in owner]
    if missing and not allow_partial:
        raise ValueError(
            f"chunks {missing[:8]}{' ...' if len(missing) > 8 else ''} are in none of the shards "
            f"({len(missing)} of {len(first.chunks_done)}); rerun the missing shards, or pass "
            "--allow-partial to write a partial file"
        )
    var0 = cfg.variant_names[0]
    schema = (
        {k: (v.shape[1:], v.dtype) for k, v in first.metrics[var0].items()},
        {k: (v.shape[1:], v.dtype) for k, v in first.draws.items()},
    )
    # the shards' provenance; a repaired shard's record goes along (its draws are right: see `draws_fault`)
    prov = {k: first.attrs[k] for k in (*PROVENANCE_KEYS, REPAIRED) if k in first.attrs}
    prov["merged_from"] = ", ".join(str(p) for p in paths)
    if missing:
        prov["partial"] = f"{len(missing)} of {len(first.chunks_done)} chunks missing"
    return write_mc_file(out_path, cfg, prov, first.channels, n, cs, schema, chunks, laws=read_laws(first.attrs))
