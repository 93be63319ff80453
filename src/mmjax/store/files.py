"""Every write and read of a results file goes through here: atomic replacement, headers, datasets.

- `atomic_file(path)`: write to a temporary name beside `path`
  (``.<name>.tmp<host>.<pid>``), fsync, rename over `path`; an error or a kill
  leaves the previous file (or none), never a torn one.
- `atomic_h5(path)`: the same for an HDF5 file opened for writing; `atomic_h5_update(path)` for
  changing an existing one (a copy is changed, then renamed over it).
- `write_header` / `read_header`: the attributes every results file carries
  (CF Conventions, kind, schema_version, config JSON and hash, provenance, channel names and units,
  the laws it names described, `mmjax.store.laws`; ``normal_truncation`` where the config truncates a
  normal parameter).
- `open_results(path, kind)`: open a results file for reading, with a clear
  error naming the file when it is missing, not HDF5, truncated or another kind (the kinds: `KINDS`,
  filled by the table of job kinds, `mmjax.kinds`).
- `put` writes a dataset with its units, description and named dimensions (`dimension_scale`:
  a coordinate axis), so xarray and netCDF tools open every group, stored as `dataset_options`
  says (chunked, compressed); `rows_from_chunks` lays the journal's chunks out as per-row arrays.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
from collections.abc import Iterator, Sequence
from pathlib import Path

import h5py
import numpy as np

from mmjax.config import Config, config_hash, differences, from_json
from mmjax.config.uncertainty import truncations
from mmjax.domain.catalog import POSE_DIM, ChannelInfo
from mmjax.domain.choices import NOT_RUN, Status
from mmjax.store.laws import LAWS_ATTR, FileLaws, laws_json

SCHEMA_VERSION = 2  # of the file layouts; readers accept files without the attribute as version 1
# 2: every axis a named netCDF dimension (see `put`), string coordinates UTF-8; the datasets of 1 kept
KINDS: list[str] = []  # the ``kind`` attribute of each kind of results file, as `mmjax.kinds` registers them


def register_kind(kind: str) -> None:
    """Let `open_results` read results files whose ``kind`` attribute is `kind` (`mmjax.kinds.register` calls it)."""
    if kind not in KINDS:
        KINDS.append(kind)


class ResultsFileError(ValueError):
    """A results file that cannot be read as the kind asked for; the message names the file."""


class ConfigMismatch(RuntimeError):
    """The output folder holds results of a different config (nothing there was changed)."""


class OutputError(OSError):
    """An output folder that cannot be written; the message names it."""


def prepare_output(folder) -> Path:
    """Make sure `folder` is (or can be made) a writable folder, before anything runs."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"--out {folder}: is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".write-test.{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise OutputError(f"--out {folder}: cannot write there ({e.strerror or e})") from None
    return folder


def refuse_other_config(path, config_json: str, overwrite: bool = False) -> None:
    """Refuse to replace results file `path` if it holds results of another config (unless `overwrite`).

    A file that is not a readable results file is refused too: it is not ours to replace.
    """
    path = Path(path)
    if overwrite or not path.exists():
        return
    try:
        with h5py.File(path, "r") as f:
            old = f.attrs.get("config")
    except OSError:
        raise ConfigMismatch(
            f"{path} exists and is not a readable results file; nothing was changed. "
            "Use another --out folder, or --overwrite to replace it."
        ) from None
    if old is None:
        raise ConfigMismatch(
            f"{path} exists and is not an mmjax results file; nothing was changed. "
            "Use another --out folder, or --overwrite to replace it."
        )
    if config_hash(old) != config_hash(config_json):
        changed = ", ".join(differences(old, config_json))
        raise ConfigMismatch(
            f"{path} holds results of a different config (differs in {changed}); nothing was "
            "changed. Use another --out folder, or --overwrite to replace them."
        )


def temporary_path(path: Path) -> Path:
    """Where `atomic_file` writes before renaming: hidden, beside the target, per process (and host: a shared
    file system)."""
    return path.with_name(f".{path.name}.tmp{socket.gethostname()}.{os.getpid()}")


@contextlib.contextmanager
def atomic_file(path) -> Iterator[Path]:
    """Yield a temporary path to write; on success fsync it and rename it over `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(path)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_bytes(path, data: bytes) -> Path:
    """Write `data` to `path` atomically."""
    with atomic_file(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


@contextlib.contextmanager
def atomic_h5(path) -> Iterator[h5py.File]:
    """An HDF5 file open for writing that replaces `path` only once it is complete."""
    with atomic_file(path) as tmp:
        with h5py.File(tmp, "w") as f:
            yield f


@contextlib.contextmanager
def atomic_h5_update(path) -> Iterator[h5py.File]:
    """The existing HDF5 file `path` open for changing, atomically: a copy is changed and renamed over it once
    complete (an error or a kill leaves `path` as it was)."""
    with atomic_file(path) as tmp:
        shutil.copyfile(path, tmp)
        with h5py.File(tmp, "r+") as f:
            yield f


def write_header(
    f: h5py.File, kind: str, cfg: Config, prov: dict, channels: ChannelInfo, laws: FileLaws | None = None, **attrs
) -> None:
    """The attributes every results file carries (cfg: the run's `Config`, or a validated dict; laws: the
    descriptions of laws not registered here, from the file this one is made from)."""
    cfg = Config.of(cfg)
    f.attrs.update(prov)
    f.attrs.update(
        {
            "Conventions": CONVENTIONS,
            "kind": kind,
            "schema_version": SCHEMA_VERSION,
            "config": cfg.json,
            "config_hash": cfg.hash,
            "channels": list(channels.names),
            "channel_units": list(channels.units),
            "input_units": list(channels.torque_units),
            "arm_channels": list(channels.arm),
            LAWS_ATTR: laws_json(cfg, laws),
        }
    )
    trunc = truncations(cfg.uncertainty)
    if trunc:  # where the config truncates a normal: "m0 ±2σ; J2 ±3σ" (the others are untruncated)
        f.attrs["normal_truncation"] = "; ".join(f"{k} ±{v:g}σ" for k, v in trunc.items())
    f.attrs.update(attrs)


def read_channels(attrs) -> ChannelInfo:
    """Channel names and units from a file's attributes."""
    names = [str(c) for c in attrs["channels"]]
    units = [str(u) for u in attrs.get("channel_units", [""] * len(names))]
    torque = [str(u) for u in attrs.get("input_units", [""] * len(names))]
    arm = [int(i) for i in attrs["arm_channels"]] if "arm_channels" in attrs else None
    return ChannelInfo(names, units, torque, arm)


def read_config(attrs) -> Config:
    """The config a results file records, frozen (`mmjax.config.Config`; keys newer than the file at
    their defaults)."""
    return Config.of(from_json(attrs["config"]))


def file_kind(path) -> str:
    """The ``kind`` attribute of a results file; `ResultsFileError` naming the file if it has none."""
    with open_results(path) as f:
        return str(f.attrs["kind"])


@contextlib.contextmanager
def open_results(path, kind: str | None = None) -> Iterator[h5py.File]:
    """Open a results file for reading, checking that it is one (of `kind`, if given)."""
    path = Path(path)
    if path.is_dir():
        raise ResultsFileError(f"{path}: is a folder, not a results file (.h5)")
    if not path.exists():
        raise ResultsFileError(f"{path}: no such results file")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise ResultsFileError(f"{path}: not a readable HDF5 results file ({e})") from None
    try:
        found = f.attrs.get("kind")
        if found not in KINDS:
            raise ResultsFileError(f"{path}: not an mmjax results file (no known 'kind' attribute)")
        if kind is not None and found != kind:
            raise ResultsFileError(f"{path}: a {found!r} results file, not {kind!r}")
        version = int(f.attrs.get("schema_version", 1))
        if version > SCHEMA_VERSION:
            raise ResultsFileError(
                f"{path}: written by a newer mmjax (schema_version {version} > {SCHEMA_VERSION}); upgrade mmjax"
            )
        yield f
    except KeyError as e:
        raise ResultsFileError(f"{path}: incomplete or damaged results file (missing {e})") from None
    finally:
        f.close()


STORAGE_ROWS = 16384  # rows per HDF5 chunk of a per-row dataset, about (a whole number of journal chunks)


def storage_rows(n_rows: int, chunk_rows: int | None) -> int:
    """Rows per HDF5 chunk of a per-row dataset of `n_rows`: a whole number of `chunk_rows` near STORAGE_ROWS."""
    step = chunk_rows or STORAGE_ROWS
    return max(1, min(n_rows, step * max(1, STORAGE_ROWS // step)))


def dataset_options(shape: tuple, chunk_rows: int | None = None) -> dict:
    """How every results dataset is stored: gzip + shuffle when large, in chunks of whole journal chunks of rows."""
    if int(np.prod(shape)) <= 64:
        return {}
    kw = dict(compression="gzip", shuffle=True)
    if chunk_rows:
        kw["chunks"] = (storage_rows(shape[0], chunk_rows), *shape[1:])
    return kw


# ----------------------------------------------------------------------------- datasets and dimensions
# Every dataset's axes are named netCDF dimensions (HDF5 dimension scales), so that
# ``xarray.open_datatree(path, engine="h5netcdf")`` and netCDF tools open every group, and every
# dimension has coordinates (a 1-D dataset made its scale, `dimension_scale`): its values where the
# writer has them (sample, channel, statistic, step, t, sweep axes), else made at the root when first
# used (`dimension`): the labels of `DIMENSION_LABELS`, or the index 0, 1, ... described by
# `DIMENSION_INFO`. Variables carry CF ``units`` and ``long_name``, status codes CF ``flag_values`` and
# ``flag_meanings`` (`status_flags`), every file ``Conventions`` (`CONVENTIONS`).

CONVENTIONS = "CF-1.10"  # the CF version whose attributes the files carry (groups: CF >= 1.8)
DIMENSION_INFO = {  # long_name of the index coordinate of a dimension made without values
    "chunk": "journal chunk (chunk c holds the rows c·chunk_size to (c + 1)·chunk_size − 1)",
    "multisine_mode": "mode of the multisine disturbance",
    "noise_mode": "mode of the band-limited noise disturbance",
    "disturbance_step": "step of the step disturbance",
    POSE_DIM: "component of a base pose (x, y in m; psi in rad)",
}
DIMENSION_LABELS = {POSE_DIM: ("x", "y", "psi")}  # string coordinates where the entries have names


def find_dimension(group: h5py.Group, name: str) -> h5py.Dataset | None:
    """The dimension scale `name` visible from `group` (in it or an ancestor, as netCDF scopes them)."""
    while True:
        obj = group.get(name)
        if isinstance(obj, h5py.Dataset) and obj.is_scale:
            return obj
        if group.name == "/":
            return None
        group = group.parent


def dimension(f: h5py.Group, name: str, size: int) -> h5py.Dataset:
    """The dimension `name` of `size` entries visible from `f`; if missing, made at the root with coordinates:
    its `DIMENSION_LABELS` (of that size), else the index 0 .. size − 1 (int64, `DIMENSION_INFO`)."""
    ds = find_dimension(f, name)
    if ds is None:
        labels = DIMENSION_LABELS.get(name, ())
        values = list(labels) if len(labels) == size else np.arange(size, dtype=np.int64)
        ds = dimension_scale(f.file, name, values, DIMENSION_INFO.get(name, f"index along {name}"))
    if len(ds) != size:
        raise ValueError(f"{f.name}: dimension {name!r} has {len(ds)} entries, not {size}")
    return ds


def annotate(ds: h5py.Dataset, units: str | Sequence[str] | None, description: str | None) -> None:
    """CF-style ``units`` ("1": dimensionless or a count) and ``long_name`` (and ``description``).

    units: one unit string; or one per channel where they differ (a base's m beside an arm's rad): then no
    ``units``, which CF, pint and cf_xarray read as the one unit of the whole variable, but
    ``component_units``, the unit of each channel (of each pose entry; for a scalar over channels, such as
    rms_total, of each channel it combines), see `mmjax.domain.catalog.dataset_units`.
    """
    if isinstance(units, tuple | list):
        ds.attrs["component_units"] = np.array([str(u) for u in units], dtype=h5py.string_dtype())
    else:
        ds.attrs["units"] = "1" if units in (None, "") else units
    ds.attrs["long_name"] = description or ds.name.rsplit("/", 1)[-1]
    if description:
        ds.attrs["description"] = description


def put(
    f: h5py.File,
    name: str,
    data,
    units: str | None = None,
    description: str | None = None,
    chunk_rows: int | None = None,
    dims: tuple[str, ...] = (),
    shape: tuple | None = None,
    dtype=None,
    **attrs,
) -> h5py.Dataset:
    """A dataset (stored as `dataset_options` says) with CF units and long_name, and named dimensions.

    data: its values; or None with `shape` and `dtype`: an empty one holding `fill_value`, to be
    filled in blocks of rows (a file written from chunks, never all in memory).
    dims: the names of its axes, first to last (`dimension` makes those not yet in the file); an
    axis not named gets its own dimension ``<name>_dim<i>``. Name them all.
    """
    if data is None:
        kw = dict(shape=tuple(shape), dtype=dtype)
        if np.dtype(dtype).kind in "fi":
            kw["fillvalue"] = fill_value(dtype)
    else:
        data = np.asarray(data)
        kw = dict(data=data)
        if data.dtype.kind in "USO":  # labels: variable-length UTF-8, as netCDF strings
            text = [v.decode() if isinstance(v, bytes) else str(v) for v in data.ravel().tolist()]
            kw = dict(data=np.array(text, dtype=object).reshape(data.shape), dtype=h5py.string_dtype())
        shape = data.shape
    ds = f.create_dataset(name, **kw, **dataset_options(shape, chunk_rows))
    annotate(ds, units, description)
    if name.rsplit("/", 1)[-1] == "status":
        ds.attrs.update(status_flags(ds.dtype))
    ds.attrs.update(attrs)
    dims = tuple(dims)
    if len(dims) > len(shape):
        raise ValueError(f"{ds.name}: {len(dims)} dimension names {dims} for {len(shape)} axes")
    base = ds.name.rsplit("/", 1)[-1]
    shadow = find_dimension(ds.parent, base)
    if shadow is not None:  # xarray would show that coordinate in place of this variable
        raise ValueError(f"{ds.name}: the dimension {shadow.name!r} has its name; rename one of them")
    dims += tuple(f"{base}_dim{i}" for i in range(len(dims), len(shape)))
    for i, d in enumerate(dims):
        ds.dims[i].attach_scale(dimension(ds.parent, d, shape[i]))
    return ds


def dimension_scale(f: h5py.File, name: str, values, description: str = "", units: str | None = None) -> h5py.Dataset:
    """A 1-D dataset made the dimension scale named after it (its last path part), so xarray names the
    axis and uses `values` as its coordinates (strings: variable-length UTF-8)."""
    values = np.asarray(values)
    if values.dtype.kind in "USO":
        text = [v.decode() if isinstance(v, bytes) else str(v) for v in values.tolist()]
        ds = f.create_dataset(name, data=text, dtype=h5py.string_dtype())
    else:
        ds = f.create_dataset(name, data=values)
    ds.make_scale(name.rsplit("/", 1)[-1])
    annotate(ds, units, description)
    return ds


def status_flags(dtype) -> dict:
    """CF ``flag_values`` (of `dtype`, as the variable) and ``flag_meanings`` of a ``status`` variable: the
    result codes (`mmjax.domain.choices.Status`) and `NOT_RUN`."""
    codes = {NOT_RUN: "not_run", **{int(s): s.label for s in Status}}
    return {"flag_values": np.array(list(codes), dtype), "flag_meanings": " ".join(codes.values())}


def fill_value(dtype) -> float | int:
    """What a row not yet run holds: NaN, or `NOT_RUN` for integers (status)."""
    return NOT_RUN if np.issubdtype(dtype, np.integer) else np.nan


def rows_from_chunks(n_rows, chunk_size, n_chunks, draw_schema, metric_schema, variants, chunks):
    """Per-row arrays {"draws/x", "<variant>/metrics/m": (n_rows, ...)} filled from the finished chunks.

    chunks: {c: {"draws/x": rows, "<variant>/<metric>": rows}} as the batch runner writes them.
    Rows of chunks not present hold `fill_value`. Returns (data, done (n_chunks,) bool).
    """
    data = {}
    for k, (shape, dt) in draw_schema.items():
        data[f"draws/{k}"] = np.full((n_rows, *shape), fill_value(dt), dt)
    for v in variants:
        for k, (shape, dt) in metric_schema.items():
            data[f"{v}/metrics/{k}"] = np.full((n_rows, *shape), fill_value(dt), dt)
    done = np.zeros(n_chunks, bool)
    for c, arrays in chunks.items():
        lo = c * chunk_size
        for key, rows in arrays.items():
            group, name = key.split("/", 1)
            target = f"draws/{name}" if group == "draws" else f"{group}/metrics/{name}"
            data[target][lo : lo + len(rows)] = rows
        done[c] = True
    return data, done
