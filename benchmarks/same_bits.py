"""Same bits: every results file under OLD equal to NEW's, dataset by dataset (numpy.array_equal, NaN equal to
NaN) and attribute by attribute (provenance and times left out), and the text results (.csv, .md) equal but for
the folder's path. For a refactor that must leave every results file bitwise unchanged.

The configs beside this script cover every marginal (normal truncated and not, lognormal, beta, triangular,
data, uniform), rank and Gaussian correlations with ties and the payload, friction, offsets, tau_max_rel, sensor
bias and noise, the implementation families and the disturbance bias (``worst.baseline = false``: the baseline's
sample count follows the wall time). Run each job on both trees, e.g. with the old tree exported by
``git archive BASE src | tar -x -C /tmp/old``::

    for c in A B C D E; do for j in mc sweep worst rare sensitivity; do
      PYTHONPATH=/tmp/old/src mmjax -q $j benchmarks/same_bits/$c.toml --out /tmp/old_out/$c/$j
      PYTHONPATH=src mmjax -q $j benchmarks/same_bits/$c.toml --out /tmp/new_out/$c/$j
    done; done   # E's rare is refused on both (sensor noise)
    python benchmarks/same_bits.py /tmp/old_out /tmp/new_out
"""

import json
import sys
from pathlib import Path

import h5py
import numpy as np

IGNORE = {
    "start_time",
    "end_time",
    "git_commit",
    "mmjax_version",
    "platform",
    "python_version",
    "devices",
    "jax_version",
    "jaxlib_version",
    "h5py_version",
    "numpy_version",
    "scipy_version",
    "optax_version",
    "matplotlib_version",
    "salib_version",
    "xla_flags",
    "seconds",
    "elapsed",
    "wall_time",
    "created",
    "DIMENSION_LIST",
    "REFERENCE_LIST",
    "time_s",
    "rollout_seconds",
    "compile_seconds",
    "wall_seconds",
}


def eq(a, b):
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype.kind in "fc":
        return np.array_equal(a, b, equal_nan=True)
    return np.array_equal(a, b)


def norm_config(text):
    """The config JSON without worst.baseline (whose baseline sample follows the wall time)."""
    c = json.loads(text)
    if isinstance(c.get("worst"), dict):
        c["worst"].pop("baseline", None)
    return json.dumps(c, sort_keys=True)


def attrs_diff(path, x, y, out):
    for k in set(x.attrs) | set(y.attrs):
        if k in IGNORE or "time" in k or "second" in k:
            continue
        if k == "config" and k in x.attrs and k in y.attrs:
            if norm_config(x.attrs[k]) != norm_config(y.attrs[k]):
                out.append(f"{path}@config differs")
            continue
        if (
            k == "config_hash"
            and "config" in x.attrs
            and "config" in y.attrs
            and (norm_config(x.attrs["config"]) == norm_config(y.attrs["config"]))
        ):
            continue
        if k not in x.attrs or k not in y.attrs:
            out.append(f"{path}@{k}: only in one")
        elif not eq(x.attrs[k], y.attrs[k]):
            out.append(f"{path}@{k}: {x.attrs[k]!r} != {y.attrs[k]!r}"[:300])


def compare(a: Path, b: Path) -> list[str]:
    out = []
    with h5py.File(a) as fa, h5py.File(b) as fb:
        na, nb = [], []
        fa.visit(na.append), fb.visit(nb.append)
        if set(na) != set(nb):
            out.append(f"{a}: members differ {set(na) ^ set(nb)}")
        attrs_diff("/", fa, fb, out)
        n = 0
        for name in sorted(set(na) & set(nb)):
            x, y = fa[name], fb[name]
            attrs_diff(name, x, y, out)
            if isinstance(x, h5py.Dataset):
                n += 1
                if not eq(x[()], y[()]):
                    out.append(f"{a}:{name}: data differ")
    return out, n


ra, rb = Path(sys.argv[1]), Path(sys.argv[2])
bad, files, datasets = [], 0, 0
for p in sorted(ra.rglob("*.h5")):
    q = rb / p.relative_to(ra)
    if not q.exists():
        bad.append(f"{q}: missing")
        continue
    d, n = compare(p, q)
    bad += d
    files += 1
    datasets += n
for p in sorted(list(ra.rglob("*.csv")) + list(ra.rglob("*.md"))):
    q = rb / p.relative_to(ra)
    if not q.exists() or p.read_text().replace(str(ra), "ROOT") != q.read_text().replace(str(rb), "ROOT"):
        bad.append(f"{q}: text differs or missing")
print("\n".join(bad) if bad else f"ALL EQUAL: {files} h5 files, {datasets} datasets")
