"""Pieces of one run made by two JAX versions are not joined: resume, assemble and merge refuse them in one
line naming both (a stored ``jax_version`` edited stands for the other JAX); the private JAX uses are
guarded: the backend query agrees with its public-API fallback, and a traced value has no program key."""

from __future__ import annotations

import json
import subprocess
import sys

import h5py
import jax
import jax.numpy as jnp
import jaxlib
import pytest

import mmjax
from mmjax.engine.programs import NoKey, fingerprint
from mmjax.jobs.montecarlo import assemble_monte_carlo
from mmjax.runtime import jax_text, jax_versions, same_jax
from mmjax.store.files import ConfigMismatch
from mmjax.store.montecarlo import merge_mc

RAW = {
    "run": {"name": "jaxv", "seed": 5},
    "simulation": {"horizon": 0.02, "transient": 0.01},
    "output": {"compare_without_observer": False},
    "mc": {"samples": 4, "chunk_size": 2, "observers": ["ndo"]},
    "uncertainty": {"params": {"m1": {"dist": "uniform", "rel": 0.2}}},
}
OTHER = {"jax_version": "0.0.1", "jaxlib_version": "0.0.2"}  # no JAX that exists


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    """The two shards of one run, each in its own folder (mc.h5 and its journal)."""
    out = tmp_path_factory.mktemp("jaxv")
    quiet = dict(progress=False, report=False)
    return [mmjax.monte_carlo(RAW, out=out / f"shard{r}", shard=(r, 2), **quiet).path for r in (0, 1)]


def test_versions_are_recorded_in_journals_and_files(shards):
    want = {"jax_version": jax.__version__, "jaxlib_version": jaxlib.__version__}
    assert jax_versions() == want
    meta = json.loads((shards[0].parent / "mc.chunks" / "meta.json").read_text())
    assert {k: meta[k] for k in want} == want
    with h5py.File(shards[0], "r") as f:
        assert {k: f.attrs[k] for k in want} == want
    assert same_jax(meta, want) and not same_jax(OTHER, want)
    assert same_jax({"jax_version": "0.0.1"}, {"mmjax_version": "0.1.1"})  # a journal of 0.1.1: no versions
    assert jax_text(OTHER) == "JAX 0.0.1 (jaxlib 0.0.2)"


def test_merge_refuses_shards_of_another_jax(shards, tmp_path):
    merge_mc(shards, tmp_path / "same.h5")  # the same JAX: merged
    other = tmp_path / "other.h5"
    other.write_bytes(shards[1].read_bytes())
    with h5py.File(other, "r+") as f:
        f.attrs.update(OTHER)
    with pytest.raises(ValueError) as e:
        merge_mc([shards[0], other], tmp_path / "mixed.h5")
    msg = str(e.value)
    assert "\n" not in msg and "JAX 0.0.1 (jaxlib 0.0.2)" in msg and f"JAX {jax.__version__}" in msg, msg
    assert not (tmp_path / "mixed.h5").exists()


def test_resume_and_assemble_refuse_a_journal_of_another_jax(shards, tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "mc.chunks").mkdir()
    for p in (shards[0].parent / "mc.chunks").iterdir():
        (folder / "mc.chunks" / p.name).write_bytes(p.read_bytes())
    meta = folder / "mc.chunks" / "meta.json"
    meta.write_text(json.dumps({**json.loads(meta.read_text()), **OTHER}))
    before = sorted(p.name for p in (folder / "mc.chunks").iterdir())
    for attempt in (
        lambda: mmjax.monte_carlo(RAW, out=folder, progress=False, report=False),
        lambda: assemble_monte_carlo(folder, allow_partial=True),
    ):
        with pytest.raises(ConfigMismatch) as e:
            attempt()
        msg = str(e.value)
        assert "\n" not in msg and "made by JAX 0.0.1 (jaxlib 0.0.2)" in msg, msg
        assert f"runs JAX {jax.__version__} (jaxlib {jaxlib.__version__})" in msg, msg
    assert sorted(p.name for p in (folder / "mc.chunks").iterdir()) == before and not (folder / "mc.h5").exists()


def test_a_traced_value_has_no_program_key():
    assert fingerprint(jnp.arange(2.0)) == fingerprint(jnp.arange(2.0))  # a concrete array: by value

    def f(x):
        with pytest.raises(NoKey, match="traced"):
            fingerprint(x)
        return x

    jax.jit(f)(jnp.ones(2))
    jax.grad(lambda x: f(x).sum())(jnp.ones(2))


BACKEND = """
import jax, mmjax.runtime as r
before = (r._backend_started(), r._backend_started_by_config(), jax.config.jax_num_cpu_devices)
jax.numpy.ones(1).block_until_ready()
print(before, (r._backend_started(), r._backend_started_by_config(), jax.config.jax_num_cpu_devices))
"""


def test_backend_query_agrees_with_its_public_fallback():
    """JAX's own query (private, guarded) and the public-API fallback agree before and after the backend
    starts, and the fallback leaves jax_num_cpu_devices as it found it."""
    out = subprocess.run([sys.executable, "-c", BACKEND], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == "(False, False, -1) (True, True, -1)".split(), out.stdout + out.stderr
