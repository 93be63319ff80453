"""Shared fixtures. JAX compile time dominates small tests: compiled functions are
built once per session here and reused."""

import jax
import jax.numpy as jnp
import pytest

import mmjax  # noqa: F401  (enables float64)
from mmjax.engine.build import build_gains, build_scenario, build_system
from mmjax.config.validation import validate
from mmjax.core.rollout import rollout

SHORT = {"simulation": {"horizon": 2.0, "transient": 1.0}, "output": {"record_every": 10}}


@pytest.fixture(scope="session")
def short_cfg():
    """The paper's scenario over 2 s."""
    return validate(SHORT)


@pytest.fixture(scope="session")
def short_run(short_cfg):
    """jitted rollout(scenario, gains) of the short paper scenario (NDO), recording every 10 steps."""
    system = build_system(short_cfg)
    f = jax.jit(lambda s, g: rollout(system, s, g, record_every=10))
    return f, build_scenario(short_cfg), build_gains(short_cfg)


def random_states(key, n, count, scale=1.5):
    kq, kv = jax.random.split(key)
    return (
        jax.random.uniform(kq, (count, n), minval=-scale, maxval=scale, dtype=jnp.float64),
        jax.random.uniform(kv, (count, n), minval=-scale, maxval=scale, dtype=jnp.float64),
    )
