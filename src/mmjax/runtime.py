"""The runtime, set up in one place: XLA CPU flags, host devices, float64, the compilation cache, provenance.

``import mmjax`` changes none of the user's JAX settings. mmjax's own work runs in float64 within
`float64` (a context manager and decorator around every job of `mmjax.api`), and the process-wide
settings below are applied only by `configure()`: the CLI calls it first, the tutorials'
`mmjax.notebook.setup` calls it, and a script of yours calls ``mmjax.configure()`` right after
``import mmjax``, before its first JAX computation, to get the same speed as the CLI:

- **XLA CPU code generation** (only when JAX will run on the CPU, see
  `cpu_backend`; a GPU or TPU compiles as XLA chooses):
  - *multi-output fusion*: XLA's CPU compiler by default fuses a producer
    into every consumer and so *recomputes* it in each: the RK4 step (9 state
    outputs, each depending on the whole chain of trigonometry, mass matrices,
    solves and control law) was evaluated ~7 times over. With
    ``xla_cpu_use_multi_output_fusion`` it stops duplicating and fuses
    siblings into loops with several outputs instead (2-core CPU: 2.2× faster
    in float64, 3.4× in float32, results equal to a few ulp);
  - *the time-step loop as one function*: XLA's CPU runtime runs each of the
    ~200 fusions of the step body as a separate task per iteration; with
    ``xla_cpu_small_while_loop_byte_threshold`` raised, every while loop is
    compiled into one function (no per-fusion dispatch, results bitwise equal);
  - *512-bit vectors* (``--xla_cpu_prefer_vector_width=512``) where the CPU
    has AVX-512 (XLA prefers 256 by default; results bitwise equal).
  Together ~1.7× on the Monte Carlo chunk (see README, Performance). Added to
  ``XLA_FLAGS`` unless the user set ``xla_backend_extra_options`` (resp. the
  vector width) or ``MMJAX_XLA_CPU_FLAGS=0`` (``MMJAX_XLA_MOF=0``: the same).
- **One host device per core** (CPU only). XLA runs one CPU device's program on one
  core, so Monte Carlo chunks are sharded over as many devices as cores.
  ``MMJAX_CPU_DEVICES=N`` sets the count; an explicit
  ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS`` is left alone.
- **float64 everywhere** (``jax_enable_x64``) for the process, as the CLI runs.
- **Compile once per machine** (`use_compilation_cache`): JAX's persistent
  compilation cache in ``MMJAX_CACHE_DIR`` (default
  ``$XDG_CACHE_HOME/mmjax/jax``, i.e. ``~/.cache/mmjax/jax``), at most
  ``MMJAX_CACHE_MAX_BYTES`` (default 2 GiB; JAX evicts the least recently used
  entries), so a second identical run and every shard worker after the first load the
  compiled chunk instead of compiling it again. ``MMJAX_CACHE_DIR=off`` turns it off;
  a ``JAX_COMPILATION_CACHE_DIR`` the user set is left alone. The folder may
  be deleted at any time (it only costs a compile). Its ``programs/``
  subfolder keeps traced programs (`program_cache_folder`,
  `mmjax.engine.programs`), so a warm start skips tracing as well.

The flags and the device count take effect only before the backend starts (the first JAX
computation). `provenance()` records them, with the versions, commit and devices, in every
results file.
"""

from __future__ import annotations

import contextlib
import datetime
import functools
import os
import platform
import subprocess
from collections.abc import Mapping
from pathlib import Path

VERSION = "0.1.1"  # of mmjax (the package re-exports it as mmjax.__version__)
MOF_OPTION = "xla_cpu_use_multi_output_fusion"
WHOLE_LOOP_OPTION = "xla_cpu_small_while_loop_byte_threshold=1099511627776"  # every while loop (< 1 TiB)
VECTOR_WIDTH_FLAG = "--xla_cpu_prefer_vector_width=512"


def _backend_started() -> bool:
    """Whether JAX's backends have started (XLA reads ``XLA_FLAGS`` and the CPU device count once, then).

    JAX has no public query for it: JAX's own ``xla_bridge.backends_are_initialized`` where it is (JAX 0.10
    to 0.12), guarded; else the public rule that ``jax_num_cpu_devices`` cannot change once they have
    (`_backend_started_by_config`)."""
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):
        return _backend_started_by_config()


def _backend_started_by_config() -> bool:
    """`_backend_started` by public API only: JAX refuses (RuntimeError) to change ``jax_num_cpu_devices``
    after its backends have started; a change that is accepted is undone at once."""
    import jax

    value = jax.config.jax_num_cpu_devices
    try:
        jax.config.update("jax_num_cpu_devices", value + 1 if value > 0 else 1)
    except RuntimeError:
        return True
    jax.config.update("jax_num_cpu_devices", value)
    return False


def cpu_backend() -> bool:
    """Whether JAX's default backend will be the CPU: ``JAX_PLATFORMS`` (or ``jax_platforms``) starts
    with ``cpu``, or no accelerator plugin (CUDA, ROCm, TPU) is installed. Decided before JAX starts."""
    import importlib.util

    import jax

    platforms = (os.environ.get("JAX_PLATFORMS") or jax.config.jax_platforms or "").strip().lower()
    if platforms:
        return platforms.split(",")[0] == "cpu"
    plugins = ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin", "jax_rocm7_plugin", "libtpu")
    return not any(importlib.util.find_spec(name) for name in plugins)


def _has_avx512() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            return any(line.startswith("flags") and " avx512f" in line for line in f)
    except OSError:
        return False


def enable_cpu_codegen() -> bool:
    """Set the XLA CPU code-generation flags above if the backend has not started and runs on the CPU;
    True if multi-output fusion is (or will be) on."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_backend_extra_options" in flags:  # the user's own choice
        return MOF_OPTION in flags
    off = os.environ.get("MMJAX_XLA_CPU_FLAGS", "1") == "0" or os.environ.get("MMJAX_XLA_MOF", "1") == "0"
    if off or _backend_started() or not cpu_backend():
        return False
    flags = f"{flags} --xla_backend_extra_options={MOF_OPTION},{WHOLE_LOOP_OPTION}"
    if "xla_cpu_prefer_vector_width" not in flags and _has_avx512():
        flags = f"{flags} {VECTOR_WIDTH_FLAG}"
    os.environ["XLA_FLAGS"] = flags.strip()
    return True


def use_all_cores() -> int:
    """One XLA CPU device per core (``MMJAX_CPU_DEVICES`` overrides), before JAX starts.

    Returns the number of devices asked for (1 when JAX had already started,
    0 when XLA_FLAGS decides).
    """
    import jax

    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return 0
    if not cpu_backend():  # devices are the accelerators; the CPU client keeps its default
        return 1
    n = int(os.environ.get("MMJAX_CPU_DEVICES", os.cpu_count() or 1))
    try:
        jax.config.update("jax_num_cpu_devices", max(n, 1))
    except RuntimeError:  # the backend is already initialized
        return 1
    return n


CACHE_OFF = ("", "0", "off", "none", "false")
CACHE_MIN_COMPILE_SECONDS = 0.1  # compiles shorter than this are not worth a file
CACHE_MAX_BYTES = 2 << 30  # the cache's cap (MMJAX_CACHE_MAX_BYTES overrides)


def cache_folder() -> Path | None:
    """The persistent compilation cache folder (``MMJAX_CACHE_DIR``, default ``~/.cache/mmjax/jax``); None: off."""
    env = os.environ.get("MMJAX_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in CACHE_OFF else Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "mmjax" / "jax"


def program_cache_folder() -> Path | None:
    """Where `mmjax.engine.programs` keeps traced programs: ``programs/`` in the compilation cache
    folder (a user's ``JAX_COMPILATION_CACHE_DIR`` included); None when the cache is off."""
    env = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    folder = Path(env).expanduser() if env else cache_folder()
    return None if folder is None else folder / "programs"


def use_compilation_cache() -> Path | None:
    """Turn on JAX's persistent compilation cache in `cache_folder()`; the folder used, or None (off).

    A ``JAX_COMPILATION_CACHE_DIR`` set by the user wins (and is returned).
    """
    import jax

    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    folder = cache_folder()
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only home: run without the cache rather than fail
        return None
    drop_entries_without_access_time(folder)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_SECONDS)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    jax.config.update("jax_compilation_cache_max_size", int(os.environ.get("MMJAX_CACHE_MAX_BYTES", CACHE_MAX_BYTES)))
    return folder


def drop_entries_without_access_time(folder: Path) -> None:
    """Delete cache entries that have no access-time file beside them (``<key>-cache`` without
    ``<key>-atime``: written before the size cap, by mmjax 0.1.0). JAX's size-capped cache reads the access
    time of every entry when it evicts, and fails on such an entry, so that nothing new is cached."""
    try:
        for entry in folder.glob("*-cache"):
            if not entry.with_name(entry.name.removesuffix("-cache") + "-atime").exists():
                entry.unlink(missing_ok=True)
    except OSError:  # another process is at it; the next start tries again
        pass


_CONFIGURED = False


def configure() -> None:
    """All of the above, for this process: the CLI's set-up, and a script's that wants the CLI's speed
    (call it before the first JAX computation; later, only float64 and the cache take effect)."""
    import jax

    global _CONFIGURED
    if _CONFIGURED:  # once per process (the CLI's main, a notebook's set-up and a script may each ask)
        return
    _CONFIGURED = True
    enable_cpu_codegen()
    use_all_cores()
    jax.config.update("jax_enable_x64", True)
    use_compilation_cache()


@contextlib.contextmanager
def float64_scope():
    """float64 within the block only (`jax.enable_x64`), whatever the process's setting."""
    import jax

    with jax.enable_x64(True):
        yield


def float64(fn):
    """Run `fn` within `float64_scope` (the jobs of `mmjax.api`: their arrays and programs are float64)."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with float64_scope():
            return fn(*args, **kwargs)

    return wrapped


def _git_commit() -> str:
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        if out.returncode == 0:
            dirty = subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                cwd=here,
                capture_output=True,
                text=True,
                timeout=5,
            ).stdout.strip()
            return out.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return "unknown"


def now() -> str:
    """UTC time, ISO 8601 to the second."""
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


# what `provenance` records (results files add end_time; merged files merged_from and partial)
PROVENANCE_KEYS = (
    "mmjax_version",
    "jax_version",
    "jaxlib_version",
    "numpy_version",
    "optax_version",
    "h5py_version",
    "scipy_version",
    "salib_version",
    "matplotlib_version",
    "python_version",
    "platform",
    "git_commit",
    "devices",
    "xla_flags",
    "jax_enable_x64",
    "seed",
    "start_time",
)


JAX_KEYS = ("jax_version", "jaxlib_version")  # what pieces of one run (chunks, shards) must agree on


def jax_versions() -> dict[str, str]:
    """{"jax_version", "jaxlib_version"} of this process, as journals and results files record them."""
    import jax
    import jaxlib

    return {"jax_version": jax.__version__, "jaxlib_version": jaxlib.__version__}


def jax_text(record: Mapping) -> str:
    """The JAX of a record (provenance, a journal's meta), e.g. "JAX 0.10.2 (jaxlib 0.10.2)"."""
    return f"JAX {record.get('jax_version', '?')} (jaxlib {record.get('jaxlib_version', '?')})"


def same_jax(a: Mapping, b: Mapping) -> bool:
    """Whether two records were made by the same jax and jaxlib; a record without them (a journal of
    mmjax <= 0.1.1) matches any. JAX changes results in their last digits between versions, so pieces
    of one run (chunks, shards) made by two of them are not joined."""
    return all(str(a[k]) == str(b[k]) for k in JAX_KEYS if k in a and k in b)


def provenance(seed: int | None = None) -> dict:
    """Versions of mmjax, jax, jaxlib, numpy, optax, h5py, scipy, SALib, matplotlib, python; git commit;
    devices; XLA flags; x64. scipy, SALib and matplotlib are read from their installed metadata (not
    imported: "not installed" if absent)."""
    from importlib import metadata

    import h5py
    import jax
    import numpy
    import optax

    def installed(dist: str) -> str:
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            return "not installed"

    return {
        "mmjax_version": VERSION,
        **jax_versions(),
        "numpy_version": numpy.__version__,
        "optax_version": optax.__version__,
        "h5py_version": h5py.__version__,
        "scipy_version": installed("scipy"),
        "salib_version": installed("SALib"),
        "matplotlib_version": installed("matplotlib"),
        "python_version": platform.python_version(),
        "platform": platform.platform(),
        "git_commit": _git_commit(),
        "devices": ", ".join(str(d) for d in jax.devices()),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "jax_enable_x64": bool(jax.config.jax_enable_x64),
        "seed": -1 if seed is None else int(seed),
        "start_time": now(),
    }
