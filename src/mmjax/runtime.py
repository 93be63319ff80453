"""XLA CPU set-up for speed, applied before JAX starts its backend.

Two settings make the batched closed loop fast on a CPU:

- **Multi-output fusion.** XLA's CPU compiler by default fuses a producer
  into every consumer and so *recomputes* it in each: the RK4 step (9 state
  outputs, each depending on the whole chain of trigonometry, mass matrices,
  solves and control law) was evaluated ~7 times over. With
  ``xla_cpu_use_multi_output_fusion`` it stops duplicating and fuses
  siblings into loops with several outputs instead (measured on the Monte
  Carlo chunk, 2-core CPU: 2.2× faster in float64, 3.4× in float32, results
  equal to a few ulp). `configure()` adds it to ``XLA_FLAGS`` unless the user
  set ``xla_backend_extra_options`` or ``MMJAX_XLA_MOF=0``.
- **One host device per core** (`use_all_cores`, called by the CLI): XLA
  runs one CPU device's program on one core, so Monte Carlo chunks are
  sharded over as many devices as cores.

Both only take effect before the backend starts (the first JAX computation):
``import mmjax`` first.
"""

from __future__ import annotations

import os

MOF_OPTION = "xla_cpu_use_multi_output_fusion"


def _backend_started() -> bool:
    from jax._src import xla_bridge

    return xla_bridge.backends_are_initialized()


def configure() -> bool:
    """Turn on XLA CPU multi-output fusion if the backend has not started; True if it is (or will be) on."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_backend_extra_options" in flags:  # the user's own choice
        return MOF_OPTION in flags
    if os.environ.get("MMJAX_XLA_MOF", "1") == "0" or _backend_started():
        return False
    os.environ["XLA_FLAGS"] = f"{flags} --xla_backend_extra_options={MOF_OPTION}".strip()
    return True


def use_all_cores() -> int:
    """One XLA CPU device per core (before JAX starts), so Monte Carlo chunks are sharded over all cores.

    ``MMJAX_CPU_DEVICES`` overrides the count; an explicit XLA_FLAGS device
    count is left alone. Returns the number of devices asked for (1 when JAX
    had already started, 0 when XLA_FLAGS decides).
    """
    import jax

    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return 0
    n = int(os.environ.get("MMJAX_CPU_DEVICES", os.cpu_count() or 1))
    try:
        jax.config.update("jax_num_cpu_devices", max(n, 1))
    except RuntimeError:  # the backend is already initialized (e.g. called from a test)
        return 1
    return n
