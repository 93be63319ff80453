"""SVec (per-channel components) against plain arrays, and the layout and XLA settings they exist for."""

import os
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import spec_of

from mmjax import runtime as backend
from mmjax.core.control import Reference, nominal_terms, sliding_mode
from mmjax.core.linalg import matvec, spd_solve
from mmjax.core.models import CART2LINK
from mmjax.core.observer import NDO
from mmjax.core.svec import SVec, any_true, cmap, max_abs, to_arrays, total


def test_arithmetic_equals_arrays():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=3), rng.normal(size=3) + 3.0
    A, B = SVec.of(jnp.asarray(a)), SVec.of(jnp.asarray(b))
    cases = {
        "a + b": (A + B, a + b),
        "a - b": (A - B, a - b),
        "a * b": (A * B, a * b),
        "a / b": (A / B, a / b),
        "-a": (-A, -a),
        "|a|": (abs(A), np.abs(a)),
        "a ** 2": (A**2, a**2),
        "array * a": (jnp.asarray(b) * A, b * a),
        "numpy - a": (b - A, b - a),
        "2 / b": (2.0 / B, 2.0 / b),
        "a + 1": (A + 1.0, a + 1.0),
        "clip": (cmap(lambda x, m: jnp.clip(x, -m, m), A, jnp.asarray(b) / 4), np.clip(a, -b / 4, b / 4)),
    }
    for name, (got, want) in cases.items():
        assert isinstance(got, SVec), name
        np.testing.assert_allclose(np.asarray(got.array()), want, rtol=1e-15, err_msg=name)
    assert float(total(A)) == pytest.approx(a.sum(), rel=1e-15)
    assert float(max_abs(A)) == np.abs(a).max()
    assert bool(any_true(cmap(lambda x: x > 10.0, A))) is False
    assert bool(any_true(cmap(lambda x: x >= a.max(), A))) is True


def test_pytree_vmap_and_to_arrays():
    x = jnp.arange(12.0).reshape(4, 3)
    out = jax.vmap(lambda v: SVec.of(v) * 2.0)(x)
    assert isinstance(out, SVec) and out[0].shape == (4,)  # each component a contiguous (B,) array
    np.testing.assert_array_equal(np.asarray(to_arrays({"v": out})["v"]), 2.0 * np.asarray(x).T)


def test_solve_matvec_control_observer_equal_for_both_layouts():
    """The control law, observer and small linear algebra give the same numbers on SVecs and arrays."""
    key = jax.random.key(3)
    q, qd, xi, dh = jax.random.normal(key, (4, 3))
    p = CART2LINK.nominal
    terms = nominal_terms(CART2LINK, p, q, qd)
    names = ("c1", "k", "h", "eta", "phi", "L0")
    values = ([5.0] * 3, [5.0] * 3, [20.0] * 3, [0.5] * 3, [0.05] * 3, [80.0, 8.0, 1.0])
    gains = {g: jnp.asarray(v) for g, v in zip(names, values, strict=True)}
    ref = Reference(jnp.sin(q), jnp.cos(q), -jnp.sin(q))
    for law in ("sign", "sat", "tanh"):
        tau_a, s_a, _ = sliding_mode(law).control(gains, (), terms, q, qd, ref, dh)
        tau_s, s_s, _ = sliding_mode(law).control(gains, (), terms, SVec.of(q), SVec.of(qd), ref, SVec.of(dh))
        np.testing.assert_allclose(np.asarray(tau_s.array()), np.asarray(tau_a), rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(np.asarray(s_s.array()), np.asarray(s_a), rtol=1e-14, atol=1e-14)
    obs = NDO
    r_a = obs.rate(gains, terms, xi, q, qd, dh)
    r_s = obs.rate(gains, terms, SVec.of(xi), SVec.of(q), SVec.of(qd), SVec.of(dh))
    np.testing.assert_allclose(np.asarray(r_s.array()), np.asarray(r_a), rtol=1e-13)
    np.testing.assert_allclose(
        np.asarray(spd_solve(terms.mass, SVec.of(q)).array()),
        np.linalg.solve(np.asarray(terms.mass), np.asarray(q)),
        rtol=1e-12,
    )
    np.testing.assert_allclose(
        np.asarray(matvec(terms.mass, SVec.of(q)).array()), np.asarray(terms.mass) @ np.asarray(q), rtol=1e-14
    )


def test_batched_step_works_on_contiguous_sample_arrays(mc_chunk_hlo):
    """Structure, not speed: the compiled step loop of a Monte Carlo chunk holds no (B, n) fusion.

    With (n,) arrays per sample, `vmap` made (B, n) arrays whose channels are
    interleaved, and XLA's loops over them did not vectorize (float32 ran at
    half speed); with SVecs every fusion of the step is over (B,) arrays.
    """
    hlo, chunk = mc_chunk_hlo
    bodies = [b for b in hlo.split("\n\n") if b.lstrip().startswith("%wide.region") and " fusion(" in b]
    assert bodies, "no while-loop body found"
    step = max(bodies, key=len)  # the time-step loop
    shapes = re.findall(r"= (\w+\[[\d,]*\])\S* fusion\(", step)
    assert shapes
    interleaved = [s for s in shapes if re.fullmatch(rf"\w+\[{chunk},\d+\]", s)]
    assert not interleaved, f"(B, n) fusions in the step: {interleaved[:5]}"


@pytest.fixture(scope="module")
def mc_chunk_hlo():
    from mmjax.engine.rows import mc_arguments, row_function

    spec = spec_of(
        {
            "simulation": {"horizon": 0.01, "transient": 0.005},
            "mc": {"samples": 16, "chunk_size": 16, "observers": ["ndo"]},
            "uncertainty": {"params": {"m1": {"dist": "uniform", "rel": 0.2}}},
        }
    )
    args = mc_arguments(spec, np.arange(16))
    local = 16 // jax.local_device_count()
    return row_function(spec, "ndo").lower(*args).compile().as_text(), local


def test_multi_output_fusion_is_on():
    """`mmjax.configure()` in a process without XLA_FLAGS turns on XLA CPU multi-output fusion."""
    code = """
import re, mmjax, jax, jax.numpy as jnp
mmjax.configure()
f = jax.jit(lambda x: (jnp.sin(x) * 2.0 + 1.0, jnp.sin(x) * 3.0))
hlo = f.lower(jnp.ones(64)).compile().as_text()
print(any(re.search(r"= \\(.*\\) fusion\\(", line) for line in hlo.splitlines()))
"""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "MMJAX_XLA_MOF")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"
    env["MMJAX_XLA_MOF"] = "0"  # and the opt-out really is off: the same function fuses without tuples
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_configure_respects_user_flags():
    code = "import os, mmjax; mmjax.configure(); print(os.environ['XLA_FLAGS'])"
    env = dict(os.environ, XLA_FLAGS="--xla_backend_extra_options=xla_cpu_flatten_after_fusion")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "--xla_backend_extra_options=xla_cpu_flatten_after_fusion"
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert backend.MOF_OPTION in out.stdout and "device_count=2" in out.stdout
