"""A planner's reference read from a file (``reference.kind = "file"``): times and q_d samples, checked.

    [reference]
    kind = "file"
    file = "plan.csv"          # relative to the config file (a dict config: to the working folder)
    spline = "not-a-knot"      # or "clamped" (q̇_d = 0 at both ends), "natural" (q̈_d = 0 at both ends)

CSV: one row per sample, the time (s) first, then one column per channel (the model's q, in its order:
for a robot the kept joints, after base_x, base_y, base_yaw on a planar base); an optional first line of
names (``time`` and the channel names, in that order); ``#`` comments. NPZ: an array ``time`` (N,) and
either ``q`` (N, n) or one (N,) array per channel name. Times increase strictly; the samples cover
[0, simulation.horizon]. Nothing here imports JAX; the spline is `mmjax.core.spline`.
"""

from __future__ import annotations

import os

import numpy as np

from mmjax.config.schema import ConfigError

MIN_SAMPLES = 4  # the spline needs four (see mmjax.core.spline)


def _bad(path, msg):
    raise ConfigError(f"reference.file: {path}: {msg}")


def _csv(path: str, channels) -> tuple[np.ndarray, np.ndarray]:
    with open(path, encoding="utf-8") as f:
        lines = [(i + 1, ln.split("#", 1)[0].strip()) for i, ln in enumerate(f)]
    lines = [(i, ln) for i, ln in lines if ln]
    if not lines:
        _bad(path, "no samples")
    first = [x.strip() for x in lines[0][1].split(",")]
    try:
        [float(x) for x in first]
    except ValueError:  # a header of names
        want = ["time", *channels]
        if first != want:
            _bad(path, f"line {lines[0][0]}: the header names {first}, expected {want}")
        lines = lines[1:]
    rows = []
    for no, ln in lines:
        cells = ln.split(",")
        if len(cells) != len(channels) + 1:
            _bad(
                path,
                f"line {no}: {len(cells)} columns, expected {len(channels) + 1} (time and {len(channels)} "
                f"channels {list(channels)})",
            )
        try:
            rows.append([float(x) for x in cells])
        except ValueError:
            _bad(path, f"line {no}: not a number in {ln!r}")
    a = np.asarray(rows, np.float64).reshape(-1, len(channels) + 1)
    return a[:, 0], a[:, 1:]


def _npz(path: str, channels) -> tuple[np.ndarray, np.ndarray]:
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        _bad(path, f"not a readable NPZ file ({e})")
    with data:
        if "time" not in data.files:
            _bad(path, f"no array 'time' (arrays: {sorted(data.files)})")
        t = np.asarray(data["time"], np.float64)
        if "q" in data.files:
            q = np.asarray(data["q"], np.float64)
        elif all(c in data.files for c in channels):
            q = np.stack([np.asarray(data[c], np.float64) for c in channels], axis=-1)
        else:
            _bad(
                path,
                f"expected an array 'q' (N, {len(channels)}) or one per channel {list(channels)}, "
                f"got {sorted(data.files)}",
            )
    if t.ndim != 1 or q.shape != (len(t), len(channels)):
        _bad(path, f"expected time (N,) and q (N, {len(channels)}), got {t.shape} and {q.shape}")
    return t, q


def read_reference_file(path: str, channels, horizon: float) -> tuple[np.ndarray, np.ndarray]:
    """(times (N,), q_d (N, n)) of a reference file, checked: numbers, finite, at least four samples at strictly
    increasing times covering [0, horizon] (s).

    Raises:
        ConfigError: naming ``reference.file``, the file and what is wrong (the line or the time).
    """
    if not os.path.isfile(path):
        _bad(path, "no such file")
    if path.lower().endswith(".csv"):
        t, q = _csv(path, channels)
    elif path.lower().endswith(".npz"):
        t, q = _npz(path, channels)
    else:
        _bad(path, "expected a .csv or .npz file")
    if len(t) < MIN_SAMPLES:
        _bad(path, f"{len(t)} samples; the spline needs at least {MIN_SAMPLES}")
    bad = np.flatnonzero(~np.all(np.isfinite(np.c_[t, q]), axis=1))
    if bad.size:
        _bad(path, f"a value that is not finite in sample {int(bad[0])} (counting from 0)")
    back = np.flatnonzero(np.diff(t) <= 0)
    if back.size:
        j = int(back[0])
        _bad(path, f"times must increase: sample {j + 1} at t = {t[j + 1]:g} s follows t = {t[j]:g} s")
    if t[0] > 0 or t[-1] < horizon * (1 - 1e-12):
        _bad(path, f"the samples cover [{t[0]:g}, {t[-1]:g}] s; the run needs [0, {horizon:g}] s (simulation.horizon)")
    return t, q


def with_reference_path(raw, base_dir: str | None):
    """`raw` with ``reference.file`` made absolute from `base_dir` (the config file's folder); `raw` itself
    when it has none or it is absolute already."""
    ref = (raw or {}).get("reference")
    if not isinstance(ref, dict) or not isinstance(ref.get("file"), str) or os.path.isabs(ref["file"]):
        return raw
    return {**raw, "reference": {**ref, "file": os.path.join(base_dir or "", os.path.expanduser(ref["file"]))}}


def check_reference_file(cfg: dict, channels) -> None:
    """``reference.kind = "file"`` needs ``reference.file`` (made absolute, read and checked here); the key is
    refused with another kind."""
    r = cfg["reference"]
    if r["kind"] != "file":
        if r.get("file") is not None:
            raise ConfigError(f"reference.file: only for reference.kind = 'file' (kind is {r['kind']!r})")
        return
    if r.get("file") is None:
        raise ConfigError("reference.file: reference.kind = 'file' needs a file (CSV or NPZ: time, then q_d)")
    r["file"] = os.path.abspath(os.path.expanduser(r["file"]))
    read_reference_file(r["file"], channels, cfg["simulation"]["horizon"])
