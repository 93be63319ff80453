"""The checkpointed adjoint of the step loop (mmjax.core.adjoint) against plain reverse mode through a
`lax.scan`: the same values and gradients for carries with integer and boolean leaves, closed-over
parameters, segments that do and do not divide the step count, under vmap and jit."""

from __future__ import annotations

import os
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mmjax  # noqa: F401  (float64, the runtime)
from mmjax.core.adjoint import adjoint_steps, auto_segment, carries_kept
from mmjax.runtime import MOF_OPTION


def make_step(p, w):
    """A damped pendulum with a step counter, an alive flag and a running peak: float, int and bool leaves."""

    def step(c, i):
        th, om = c["x"]
        dt = 0.01 * w
        om = om + dt * (-p[0] * jnp.sin(th) - p[1] * om + 0.1 * jnp.cos(0.3 * i))
        th = th + dt * om
        alive = c["alive"] & (jnp.abs(th) < 10.0)
        return {
            "x": (th, om),
            "n": c["n"] + alive.astype(jnp.int32),
            "alive": alive,
            "peak": jnp.maximum(c["peak"], jnp.abs(om)),
        }

    return step


def loss(p, w, x0, steps, segment):
    carry = {"x": (x0, 0.0 * x0), "n": jnp.int32(0), "alive": jnp.array(True), "peak": 0.0 * x0}
    idx = jnp.arange(steps, dtype=jnp.int32)
    step = make_step(p, w)
    if segment is None:
        out = jax.lax.scan(lambda c, i: (step(c, i), None), carry, idx)[0]
    else:
        out = adjoint_steps(step, carry, idx, segment)
    th, om = out["x"]
    return th**2 + 0.5 * om**2 + out["peak"] + 1e-3 * out["n"]


@pytest.mark.parametrize("segment", [0, 1, 7, 25, 100, 1000, "auto"])
def test_adjoint_gradient_equals_plain_reverse_mode(segment):
    p, w = jnp.asarray([2.0, 0.3]), jnp.asarray(1.5)
    x0 = jnp.asarray([0.4, -1.0, 2.5])
    plain = jax.jit(
        jax.vmap(
            jax.value_and_grad(lambda p, w, x: loss(p, w, x, 100, None), argnums=(0, 1, 2)), in_axes=(None, None, 0)
        )
    )
    adj = jax.jit(
        jax.vmap(
            jax.value_and_grad(lambda p, w, x: loss(p, w, x, 100, segment), argnums=(0, 1, 2)), in_axes=(None, None, 0)
        )
    )
    (v0, g0), (v1, g1) = plain(p, w, x0), adj(p, w, x0)
    np.testing.assert_allclose(v1, v0, rtol=1e-14)
    for a, b in zip(jax.tree.leaves(g1), jax.tree.leaves(g0), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-14)
    assert np.all(np.abs(g0[0]) > 1e-6)  # the closed-over parameters matter


@pytest.mark.parametrize("segment", [1, 7])
@pytest.mark.parametrize("staged", [False, True], ids=["eager", "jit-constants"])
def test_adjoint_under_vmap_of_concrete_arrays_closed_over(segment, staged):
    """A step closing over a vmapped array that is not a tracer of jit (eager, or a constant inside
    jit) gets the gradient of plain reverse mode; JAX's closure_convert leaves such values closed
    over, and the backward pass, traced after vmap has ended, met a leaked tracer."""
    p, w = jnp.asarray([2.0, 0.3]), np.asarray([1.0, 1.5, 2.0])
    x0 = np.asarray([0.4, -1.0, 2.5])

    def total(p, seg):  # each sample's step closes over its own w
        return jnp.sum(jax.vmap(lambda x, w: loss(p, w, x, 40, seg))(x0, w))

    grad = (lambda f: jax.jit(jax.grad(f))) if staged else jax.grad
    plain = grad(lambda p: total(p, None))(p)
    np.testing.assert_allclose(grad(lambda p: total(p, segment))(p), plain, rtol=1e-11)
    assert np.all(np.abs(plain) > 1e-6)  # a gradient that the comparison can get wrong


def test_auto_segment_keeps_every_carry_within_the_budget_and_the_least_recomputation_beyond():
    """1 while count carries fit the budget; beyond, the shortest segment whose carries fit; when none
    does, the one that keeps the fewest."""
    assert auto_segment(4_000, 400, budget=4_000 * 400) == 1
    assert auto_segment(4_001, 400, budget=4_000 * 400) == 2  # 2001 + 4 carries
    for count in (10_000, 123_457, 10**7):
        k = auto_segment(count, 400, budget=2**22)
        slots = 2**22 // 400
        assert carries_kept(count, k) <= slots  # within the budget
        assert k <= 2 or carries_kept(count, k - 1) > slots  # and the shortest such segment
    k = auto_segment(10**6, 400, budget=400)  # no segment fits: the fewest carries
    assert carries_kept(10**6, k) == min(carries_kept(10**6, j) for j in range(2, 10**4))


def test_adjoint_forward_value_and_passthrough_of_integer_leaves():
    """Without differentiation the adjoint is the plain loop, integer and boolean leaves included."""
    p, w = jnp.asarray([2.0, 0.3]), jnp.asarray(1.0)
    carry = {
        "x": (jnp.asarray(0.4), jnp.asarray(0.0)),
        "n": jnp.int32(0),
        "alive": jnp.array(True),
        "peak": jnp.asarray(0.0),
    }
    idx = jnp.arange(37, dtype=jnp.int32)
    step = make_step(p, w)
    a = adjoint_steps(step, carry, idx, 10)
    b = jax.lax.scan(lambda c, i: (step(c, i), None), carry, idx)[0]
    assert int(a["n"]) == 37 and a["n"].dtype == jnp.int32 and a["alive"].dtype == jnp.bool_
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)


def stacked_update_fusions(hlo: str) -> int:
    """Fusions of optimized HLO text whose ROOT tuple holds two or more dynamic-update-slices: the
    pattern XLA's whole-loop CPU code copies whole at every iteration (a cost ∝ steps²)."""
    count = 0
    for comp in re.split(r"\n(?=%?\S+ \(|ENTRY)", hlo):
        for root in re.findall(r"ROOT \S+ = \([^)]*\) tuple\(([^)]*)\)", comp):
            names = [x.strip().lstrip("%") for x in root.split(",")]
            updates = [n for n in names if re.search(rf"%?{re.escape(n)} = \S+ dynamic-update-slice\(", comp)]
            count += len(updates) >= 2
    return count


def test_the_adjoint_stacks_no_residual_buffers_that_xla_would_copy_at_every_step():
    """Plain reverse mode stacks every residual in its own buffer, and XLA fuses their updates into one
    multi-output fusion (the gradient then cost 60× a forward rollout on the CPU); the adjoint's loops
    stack one flat carry per step."""
    p, w, x0 = jnp.asarray([2.0, 0.3]), jnp.asarray(1.5), jnp.asarray([0.4, -1.0])

    def hlo(segment):
        g = jax.vmap(jax.grad(lambda p, x: loss(p, w, x, 50, segment)), in_axes=(None, 0))
        return jax.jit(g).lower(p, x0).compile().as_text()

    if MOF_OPTION in os.environ.get("XLA_FLAGS", ""):  # multi-output fusion on (mmjax.runtime, CPU)
        assert stacked_update_fusions(hlo(None)) > 0  # the detector sees plain reverse mode's stacks
    assert stacked_update_fusions(hlo(10)) == 0
