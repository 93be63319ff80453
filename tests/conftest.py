"""Shared fixtures. JAX compile time dominates small tests: compiled functions are
built once per session here and reused.

The suite runs on one XLA CPU device (MMJAX_CPU_DEVICES=1, set before JAX
starts) so results do not depend on the machine's core count; the tests of
sharding start their own processes with several devices.

One persistent compilation cache per test session (MMJAX_CACHE_DIR, a temporary
folder unless already set, exported before mmjax is imported): the CLI processes
the tests start load what the in-process tests compiled instead of compiling it again.
"""

import atexit
import os
import shutil
import tempfile

os.environ.setdefault("MMJAX_CPU_DEVICES", "1")
if "MMJAX_CACHE_DIR" not in os.environ:
    os.environ["MMJAX_CACHE_DIR"] = tempfile.mkdtemp(prefix="mmjax-test-cache-")
    atexit.register(shutil.rmtree, os.environ["MMJAX_CACHE_DIR"], ignore_errors=True)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402

import mmjax  # noqa: E402

mmjax.configure()  # the runtime the CLI uses: float64, XLA flags, the compilation cache (before JAX starts)
from mmjax import RunSpec, validate  # noqa: E402
from mmjax.core.rollout import rollout  # noqa: E402

SHORT = {"simulation": {"horizon": 2.0, "transient": 1.0}, "output": {"record_every": 10}}


def spec_of(raw) -> RunSpec:
    """The run spec of a raw config."""
    return RunSpec.from_config(validate(raw))


@pytest.fixture(scope="session")
def short_cfg():
    """The paper's scenario over 2 s."""
    return validate(SHORT)


@pytest.fixture(scope="session")
def short_spec(short_cfg):
    return RunSpec.from_config(short_cfg)


@pytest.fixture(scope="session")
def short_run(short_spec):
    """jitted rollout(scenario, gains) of the short paper scenario (NDO), recording every 10 steps."""
    system = short_spec.system()
    f = jax.jit(lambda s, g: rollout(system, s, g, record_every=10))
    return f, short_spec.scenario(), short_spec.params


def random_states(key, n, count, scale=1.5):
    kq, kv = jax.random.split(key)
    return (
        jax.random.uniform(kq, (count, n), minval=-scale, maxval=scale, dtype=jnp.float64),
        jax.random.uniform(kv, (count, n), minval=-scale, maxval=scale, dtype=jnp.float64),
    )
