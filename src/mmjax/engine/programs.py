"""Traced programs kept across processes, so that a warm start neither traces nor compiles.

JAX's persistent compilation cache (`mmjax.runtime.use_compilation_cache`) skips XLA's compile,
but it is keyed by the program, so every process still traces the function first. Tracing a
gradient through the checkpointed adjoint takes seconds (JAX transforms the step's jaxpr several
times: linearize, transpose, vmap), a Monte Carlo chunk about a second, far longer than loading
the compiled program. `compile_cached` (one device) and `lower_cached` (sharded, for the batch
runner's chunks) therefore store the traced program itself (`jax.export`, StableHLO) under a key
made of:

- the static inputs the caller names (`key`: everything the function closes over that changes
  the program, e.g. the tuning problem and the optimizer's settings, or a chunk's structure key),
- the arguments' tree structure, shapes and dtypes, and their shardings (mesh shape and partition),
- the source of the whole mmjax package, the JAX and jaxlib versions, the backend, the devices
  and the flags that change code generation (``XLA_FLAGS``, float64).

A second process with the same key deserializes the program (milliseconds) and compiles it, which
the persistent cache turns into a load. A key that cannot be made exactly (a closure, an object of
unknown type in `key`) is not cached: the function is traced and compiled as usual. Files are
written atomically; a damaged or outdated one is traced again and replaced.
"""

from __future__ import annotations

import collections
import dataclasses
import enum
import functools
import hashlib
import os
import pickle
import tempfile
from collections.abc import Mapping
from pathlib import Path

import jax
import numpy as np

from mmjax.runtime import program_cache_folder


class NoKey(TypeError):
    """`key` holds something whose identity cannot be written down exactly (then nothing is cached)."""


def fingerprint(obj) -> str:
    """An exact text for a static value: tuples, lists, dicts, numbers, strings, NumPy and (concrete) JAX
    arrays, and mmjax's own dataclasses, named tuples, enums, laws and module-level functions (by name: their
    code is in the source hash). Raises `NoKey` for anything else: closures, lambdas, and types or
    functions defined outside mmjax (a user's model: its code is not in the key)."""
    if obj is None or isinstance(obj, (bool, int, str, bytes)):
        return repr(obj)
    if isinstance(obj, jax.Array):
        try:  # a traced value has no value to write down (public API: JAX's error for reading one)
            obj = np.asarray(obj)
        except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
            raise NoKey("a traced value") from None
    if isinstance(obj, float):
        return obj.hex()
    if hasattr(obj, "cache_identity"):  # a law value (`mmjax.core.law`): by name and options, if mmjax's
        ident = obj.cache_identity()
        if ident is None:
            raise NoKey(f"{type(obj).__name__} {getattr(obj, 'name', '')!r} is not mmjax's")
        return f"{_name(type(obj))}{fingerprint(ident)}"
    if isinstance(obj, enum.Enum):
        return f"{_name(type(obj))}.{obj.name}"
    if isinstance(obj, (np.ndarray, np.generic)):
        a = np.asarray(obj)
        return f"array({a.dtype.str},{a.shape},{hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()})"
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = ",".join(f"{f.name}={fingerprint(getattr(obj, f.name))}" for f in dataclasses.fields(obj))
        return f"{_name(type(obj))}({fields})"
    if isinstance(obj, tuple) and hasattr(obj, "_fields"):
        return f"{_name(type(obj))}({','.join(fingerprint(x) for x in obj)})"
    if isinstance(obj, (tuple, list)):
        return f"{type(obj).__name__}({','.join(fingerprint(x) for x in obj)})"
    if isinstance(obj, Mapping):  # a dict, or a frozen config's `Table`
        items = sorted((fingerprint(k), fingerprint(v)) for k, v in obj.items())
        return "dict(" + ",".join(f"{k}:{v}" for k, v in items) + ")"
    if callable(obj) and hasattr(obj, "__qualname__") and hasattr(obj, "__module__"):
        if getattr(obj, "__closure__", None):
            raise NoKey(f"{obj.__qualname__} is a closure")
        return f"fn({_name(obj)})"
    raise NoKey(f"no exact key for a {type(obj).__name__}")


def _name(obj) -> str:
    """module.qualname of an mmjax class or function defined at a module's top level."""
    module = obj.__module__ or ""
    if "<" in obj.__qualname__ or not (module == "mmjax" or module.startswith("mmjax.")):
        raise NoKey(f"{module}.{obj.__qualname__} is local, a lambda or not mmjax's")
    return f"{module}.{obj.__qualname__}"


@functools.cache
def _source_digest() -> str:
    """sha256 of every .py file of the mmjax package (names and contents)."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _environment() -> str:
    import jaxlib

    devices = jax.local_devices()
    return fingerprint(
        (
            jax.__version__,
            jaxlib.__version__,
            devices[0].platform,
            devices[0].device_kind,
            len(devices),
            jax.config.jax_enable_x64,
            os.environ.get("XLA_FLAGS", ""),
            _source_digest(),
        )
    )


def _abstract(leaf) -> tuple:
    a = jax.typeof(leaf)
    return (tuple(a.shape), str(a.dtype), bool(getattr(a, "weak_type", False)))


_COMPILED: collections.OrderedDict = collections.OrderedDict()  # digest -> compiled call, this process
_COMPILED_MAX = 32


def compile_cached(fn, args: tuple, key, name: str):
    """``fn(*args)`` compiled, as a callable taking pytrees structured like `args` (one device).

    key: the static inputs of `fn` (see `fingerprint`); it must name everything `fn` closes over
    that changes the program. name: a readable prefix for the cache file. The same call in the same
    process returns the same compiled function. Without a program cache folder
    (``MMJAX_CACHE_DIR=off``) this is ``jax.jit(fn).lower(*args).compile()``; without an exact key
    too, kept in this process only (by ``key``'s Python equality, like jit's static arguments).
    """
    leaves, in_tree = jax.tree.flatten(args)
    try:
        digest = program_key(name, key, args)
    except NoKey:  # not kept across processes; within this one by Python equality of key, as jit's static args
        digest = ("local", name, key, str(in_tree), tuple(_abstract(x) for x in leaves))
        try:
            hash(digest)
        except TypeError:
            return jax.jit(fn).lower(*args).compile()
    if digest in _COMPILED:
        _COMPILED.move_to_end(digest)
        return _COMPILED[digest]
    _COMPILED[digest] = lower_cached(fn, args, key, name).compile()
    if len(_COMPILED) > _COMPILED_MAX:
        _COMPILED.popitem(last=False)
    return _COMPILED[digest]


def lower_cached(fn, args: tuple, key, name: str, in_shardings=None, out_shardings=None):
    """``jax.jit(fn, in_shardings, out_shardings).lower(*args)``, from the stored program when there is one.

    Returns a `Program` (``out_info``, ``compile()``); key and name as for `compile_cached`.
    in_shardings: one `NamedSharding` per argument (a tree prefix of `args`, as for `jax.jit`);
    out_shardings: one for every output. Without a folder or an exact key, nothing is stored.
    """
    sharded = {} if in_shardings is None else {"in_shardings": in_shardings, "out_shardings": out_shardings}
    flat_in = None if in_shardings is None else jax.tree.leaves(jax.tree.broadcast(in_shardings, args))
    folder = program_cache_folder()
    try:
        layout = None if flat_in is None else [_sharding_text(s) for s in (*flat_in, out_shardings)]
        if folder is None:
            raise NoKey("no program cache folder")
        digest = program_key(name, (key, layout), args)
    except NoKey:
        return Program(jax.jit(fn, **sharded).lower(*args), args, name, flat_in)
    return _stored_program(fn, args, folder / f"{name}-{digest}.program", name, flat_in, out_shardings)


def _sharding_text(s) -> str:
    """A sharding as the program sees it: the mesh's shape and axes and the partition (not the device ids,
    which differ between the processes of a multi-host run)."""
    if not isinstance(s, jax.sharding.NamedSharding):
        raise NoKey(f"no exact key for a {type(s).__name__}")
    return f"{dict(s.mesh.shape)}:{s.spec}"


def eval_shape_cached(fn, args: tuple, key, name: str):
    """``jax.eval_shape(fn, *args)`` (a tree of `jax.ShapeDtypeStruct`), kept in the program cache
    under the same kind of key as `compile_cached` (tracing for shapes alone also takes seconds)."""
    folder = program_cache_folder()
    try:
        path = None if folder is None else folder / f"{name}-{program_key(name, key, args)}.shapes"
    except NoKey:
        path = None
    try:
        tree, shapes = pickle.loads(path.read_bytes())
        return jax.tree.unflatten(tree, [jax.ShapeDtypeStruct(s, np.dtype(d)) for s, d in shapes])
    except Exception:  # no folder, no file, or a damaged one
        out = jax.eval_shape(fn, *args)
    if path is not None:
        leaves, tree = jax.tree.flatten(out)
        _write(path, pickle.dumps((tree, [(tuple(x.shape), np.dtype(x.dtype).str) for x in leaves])))
    return out


def program_key(name: str, key, args) -> str:
    """The cache key of program `name` for the static inputs `key` and arguments like `args` (raises `NoKey`)."""
    leaves, in_tree = jax.tree.flatten(args)
    text = fingerprint((name, key, str(in_tree), [_abstract(x) for x in leaves], _environment()))
    return hashlib.sha256(text.encode()).hexdigest()[:32]


class Program:
    """A lowered program (`lower_cached`): ``out_info``, its outputs' shapes and dtypes, and ``compile()``.

    The compiled callable takes pytrees structured like the example arguments and first puts them on
    the program's shardings (a compiled program, unlike `jax.jit`, takes no other placement: e.g. the
    results of another program, committed to one device)."""

    def __init__(self, lowered, args, name: str, flat_in=None, out_tree=None):
        # lowered: of the function itself, or (out_tree given) of its flat form: leaves in, leaves out
        self.lowered, self.name, self.flat_in, self.out_tree = lowered, name, flat_in, out_tree
        self.in_tree = jax.tree.structure(args)
        info = lowered.out_info
        self.out_info = info if out_tree is None else jax.tree.unflatten(out_tree, info)

    def compile(self):
        compiled, in_tree, out_tree, flat_in, name = (
            self.lowered.compile(),
            self.in_tree,
            self.out_tree,
            self.flat_in,
            self.name,
        )

        def call(*a):
            leaves, tree = jax.tree.flatten(a)
            if tree != in_tree:
                raise TypeError(f"{name}: called with arguments structured as {tree}, compiled for {in_tree}")
            if flat_in is not None:
                leaves = jax.device_put(leaves, flat_in)
            if out_tree is None:
                return compiled(*jax.tree.unflatten(in_tree, leaves))
            return jax.tree.unflatten(out_tree, compiled(*leaves))

        return call


def _stored_program(fn, args, path: Path, name: str, flat_in=None, out_shardings=None) -> Program:
    """`lower_cached`'s program from the file at `path`, traced (and stored) now when there is none."""
    leaves, in_tree = jax.tree.flatten(args)
    sharded = {} if flat_in is None else {"in_shardings": tuple(flat_in), "out_shardings": out_shardings}
    loaded = _load(path)
    if loaded is None:
        out_tree = []

        def flat(*lv):
            out_leaves, tree = jax.tree.flatten(fn(*jax.tree.unflatten(in_tree, lv)))
            out_tree[:] = [tree]
            return out_leaves

        exported = jax.export.export(jax.jit(flat, **sharded))(*leaves)
        loaded = exported, out_tree[0]
        _write(path, pickle.dumps({"exported": bytes(exported.serialize()), "out_tree": out_tree[0]}))
    exported, out_tree = loaded
    return Program(jax.jit(exported.call, **sharded).lower(*leaves), args, name, flat_in, out_tree)


def _load(path: Path):
    """(Exported, out treedef) from a program file, or None when it is missing or unreadable."""
    try:
        entry = pickle.loads(path.read_bytes())
        return jax.export.deserialize(bytearray(entry["exported"])), entry["out_tree"]
    except Exception:  # missing, damaged, written by another version: trace again
        return None


def _write(path: Path, data: bytes) -> None:
    """Write a cache file atomically (a temporary file renamed over it); errors only cost a trace."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except OSError:  # a read-only or full cache folder
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
