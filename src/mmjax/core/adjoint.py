"""Reverse mode through many time steps at a bounded memory: a checkpointed adjoint of the step loop.

`adjoint_steps(f, carry, idx, segment)` runs ``carry = f(carry, i)`` for each i
in `idx`, like a `lax.scan`, under a custom VJP:

- forward: only the carry at the start of every segment of `segment` steps is
  kept, raveled into one flat array (memory: count/segment + 2 segment carries, `carries_kept`);
  ``segment = 1`` keeps every carry (memory: count carries);
- backward, segment by segment from the last: the segment's carries after its
  start are recomputed (segment − 1 steps: none for ``segment = 1``), then the
  steps are walked back, each by the VJP of one step (its forward recomputed there).

Why not `jax.checkpoint` around scanned segments: that stores every residual
of every step in the segment, one stacked buffer per residual, and with the
CPU flags of `mmjax.runtime` (multi-output fusion, every loop compiled as one
function) XLA copies those buffers whole at each step, so a gradient cost
grew with the square of the segment length (60× a forward rollout at 100-step
segments). Here a loop stacks at most one flat array per step, and the
per-step VJP keeps its residuals inside one iteration.

Only inexact (float) leaves of the carry and of `f`'s closure carry
cotangents; integer and boolean leaves (counters, flags) are passed through.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree


def _inexact(x) -> bool:
    return jnp.issubdtype(jnp.result_type(x), jnp.inexact)


class _Parts:
    """Splits trees shaped like `template` into their float leaves and the others, and back."""

    def __init__(self, template):
        leaves, self.treedef = jax.tree.flatten(template)
        self.mask = [_inexact(x) for x in leaves]
        self.others_zero = [_zero_cotangent(x) for x, m in zip(leaves, self.mask, strict=True) if not m]

    def split(self, tree):
        pairs = list(zip(self.treedef.flatten_up_to(tree), self.mask, strict=True))
        return [x for x, m in pairs if m], [x for x, m in pairs if not m]

    def floats(self, tree):
        return self.split(tree)[0]

    def rebuild(self, floats, others=None):
        """The tree from its float leaves and its other leaves (None: float0 zeros, a cotangent)."""
        fi, oi = iter(floats), iter(self.others_zero if others is None else others)
        return self.treedef.unflatten([next(fi) if m else next(oi) for m in self.mask])


def _zero_cotangent(x):
    """A cotangent of zero for a leaf: zeros for floats, float0 for integers and booleans."""
    if _inexact(x):
        return jnp.zeros_like(x)
    return np.zeros(np.shape(x), dtype=jax.dtypes.float0)


AUTO = "auto"
AUTO_BYTES_PER_SAMPLE = 4 * 2**20  # what "auto" lets one sample's gradient keep of carries


def auto_segment(count: int, carry_bytes: int, budget: int = AUTO_BYTES_PER_SAMPLE) -> int:
    """The segment length "auto" takes for `count` steps of a carry of `carry_bytes` bytes (one sample):
    1 (every carry kept, nothing recomputed: the fastest) when the count carries fit in `budget`, else
    the shortest segment k whose `carries_kept` fit (the least recomputation within it), else the one
    that keeps the fewest. The memory stays bounded by `budget` whatever the horizon."""
    slots = budget // max(carry_bytes, 1)
    if count <= slots:
        return 1
    least = max(math.isqrt(count // 2), 2)  # ⌈count/k⌉ + 2k is least near k = √(count/2)
    return next((k for k in range(2, least) if carries_kept(count, k) <= slots), least)


def carries_kept(count: int, k: int) -> int:
    """Carries a gradient over `count` steps in segments of `k` holds at once (one sample): every carry
    for k = 1; else the segment starts, and a segment's recomputed carries twice (they are stacked
    after its start)."""
    return count if k == 1 else -(-count // k) + 2 * k


def adjoint_steps(f, carry, idx, segment: int | str):
    """``carry`` after ``f(carry, i)`` for every i in `idx` (1-D int array), with the checkpointed
    adjoint above in reverse mode. segment: steps per checkpoint (0 or ≥ len(idx): one segment, whose
    carries the backward pass keeps all at once; ``"auto"``: `auto_segment` of this carry; never plain
    reverse mode through the scan, whose cost on the CPU grows with the square of the horizon, see above)."""
    count = int(idx.shape[0])
    if count == 0:
        return carry
    if segment == AUTO:
        leaves = jax.tree.leaves(carry)
        segment = auto_segment(count, sum(np.size(x) * jnp.result_type(x).itemsize for x in leaves))
    k = count if segment <= 0 or segment >= count else segment
    n_seg, rest = divmod(count, k)
    f_closed, consts = _closure_convert(f, carry, idx[0])
    carry = _segments(f_closed, k, consts, carry, idx[: n_seg * k].reshape(n_seg, k))
    if rest:
        carry = _segments(f_closed, rest, consts, carry, idx[n_seg * k :].reshape(1, rest))
    return carry


def _closure_convert(f, carry, i):
    """``(f_closed, consts)`` with ``f_closed(carry, i, *consts) == f(carry, i)``: every array `f` closes
    over is hoisted into `consts`. (`jax.closure_convert` keeps closed over the values it judges
    unperturbed, among them a vmapped concrete array, a tracer of vmap: the backward pass, traced after
    vmap has ended, would meet it leaked.)"""
    closed, out_shape = jax.make_jaxpr(f, return_shape=True)(carry, i)
    out_tree = jax.tree.structure(out_shape)

    def f_closed(c, i, *consts):
        return jax.tree.unflatten(out_tree, jax.core.eval_jaxpr(closed.jaxpr, consts, *jax.tree.leaves((c, i))))

    return f_closed, list(closed.consts)


def _segments(f_closed, k: int, consts, carry, idx):
    """f over idx (n_seg, k) under the custom VJP; consts are f_closed's hoisted closure values."""
    unravel = ravel_pytree(carry)[1]
    parts = _Parts(carry)

    def step(c, i, cs):
        return f_closed(c, i, *cs)

    def run_segment(c, row, cs):
        return jax.lax.scan(lambda c, i: (step(c, i, cs), None), c, row)[0]

    @jax.custom_vjp
    def run(cs, c):
        return jax.lax.scan(lambda c, row: (run_segment(c, row, cs), None), c, idx)[0]

    def run_fwd(cs, c):
        def body(c, row):
            return run_segment(c, row, cs), ravel_pytree(c)[0]

        out, starts = jax.lax.scan(body, c, idx)
        return out, (cs, starts)

    def run_bwd(res, ct_out):
        cs, starts = res
        cs_parts = _Parts(list(cs))
        cs_float, cs_other = cs_parts.split(list(cs))

        def step_back(ct, c, i):
            """The cotangents (carry floats, closure floats) before step i from those after it."""
            c_float, c_other = parts.split(c)
            g = lambda cf, kf: parts.floats(step(parts.rebuild(cf, c_other), i, cs_parts.rebuild(kf, cs_other)))  # noqa: E731
            return jax.vjp(g, c_float, cs_float)[1](ct)

        def back(acc, y):
            ct_c, ct_k = acc
            c_flat, i = y
            dc, dk = step_back(ct_c, unravel(c_flat), i)
            return (dc, [a + b for a, b in zip(ct_k, dk, strict=True)]), None

        def segment_back(acc, x):
            start_flat, row = x

            def forward(c, i):
                c = step(c, i, cs)
                return c, ravel_pytree(c)[0]

            # the carry before each step: the start, then those after the segment's first k - 1 steps
            after = jax.lax.scan(forward, unravel(start_flat), row[:-1])[1]
            carries = jnp.concatenate([start_flat[None], after])
            return jax.lax.scan(back, acc, (carries, row), reverse=True)[0], None

        acc = (parts.floats(ct_out), [jnp.zeros_like(x) for x in cs_float])
        ct_c, ct_k = jax.lax.scan(segment_back, acc, (starts, idx), reverse=True)[0]
        return tuple(cs_parts.rebuild(ct_k)), parts.rebuild(ct_c)

    run.defvjp(run_fwd, run_bwd)
    return run(tuple(consts), carry)
