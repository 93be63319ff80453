"""The online STL monitor: a requirement's robustness (`mmjax.domain.stl`) computed inside the rollout's scan.

No trajectory is stored. The formula becomes a tree of small state machines, each fed the step's signals
once per step (`update`), in one of two roles:

- **at a fixed time** (the formula's top, and the boolean connectives above the first temporal operator):
  ρ(φ, τ) for one known τ. G[a,b] / F[a,b] / U[a,b] there keep a running min / max over the steps of their
  window (O(1) state); a predicate keeps its value at step τ.
- **as a stream** (everything under a temporal operator): the value ρ(φ, i − h) at every step i, h the
  subformula's horizon in steps (`formula_horizon`), valid from i = h on. G / F over a window of W = b − a + 1
  samples keep the van Herk / Gil-Werman sliding min (max): the current block's values and the suffix minima
  of the block before (2W floats), O(1) work per step plus O(W) once every W steps (a `lax.cond` on the step
  index, which `vmap` does not batch: a real branch). U[a,b] keeps its operands' last b + 1 values and does
  O(b) work per step. Operands with unequal horizons are aligned by delay lines (ring buffers).

The per-sample memory is `memory` (floats; it depends on the formula and dt only). A requirement the monitor
cannot decide inside the rollout (a window past the horizon, a bound off the dt grid) is refused by
`make_monitor` in one line (unbounded operators are refused by the parser).

With ``temperature > 0`` the monitor also computes the smooth robustness (every min / max replaced by the
log-sum-exp soft-min / soft-max at that temperature, in the units of the robustness) and returns the exact
value with the smooth one's derivatives (``smooth + stop_gradient(exact − smooth)``): gradient programs climb
a differentiable surrogate while every reported value stays exact. temperature = 0 (values): exact only.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mmjax.core.svec import SVec
from mmjax.domain.stl import (
    Always,
    And,
    Eventually,
    Formula,
    Not,
    Or,
    Predicate,
    Requirement,
    formula_horizon,
    parse_requirement,
    predicates,
    step_count,
)


@dataclasses.dataclass(frozen=True)
class Monitor:
    """Static description of an online monitor (hashable: part of `mmjax.core.loop.System`).

    formula: the requirement's formula, channels as indices; dt (s): the sampling step; temperature: see the
    module docstring (0: exact values and sub-gradients); text: the requirement as written (for messages).
    """

    formula: Formula
    dt: float
    temperature: float = 0.0
    text: str = ""

    def steps(self, seconds: float) -> int:
        return step_count(seconds, self.dt, self.text, "bound")


def make_monitor(
    requirement: str | Requirement,
    dt: float,
    n_steps: int,
    channels=None,
    has_pose: bool | None = None,
    temperature: float = 0.0,
) -> Monitor:
    """The monitor of a requirement on a rollout of `n_steps` steps of `dt` s; ValueError (one line, with the
    reason) for what cannot be monitored online."""
    req = parse_requirement(requirement, channels, has_pose)
    if any(isinstance(p.channel, str) for p in predicates(req.formula)):
        raise ValueError(f"requirement {req.text!r}: channel names need the model's channels (pass channels=...)")
    req.check_horizon(dt, n_steps)
    if not temperature >= 0:
        raise ValueError(f"requirement {req.text!r}: the smoothing temperature must be ≥ 0, got {temperature}")
    return Monitor(req.formula, float(dt), float(temperature), req.text)


# ----------------------------------------------------------------------------- min / max, exact and smooth
class _Ops(NamedTuple):
    lo: Callable  # elementwise min of two
    hi: Callable
    lo_scan: Callable  # cumulative min along axis 0 (reverse=...)
    hi_scan: Callable
    big: float  # the identity of min (−big: of max), finite so that smooth derivatives stay finite


def _ops(dtype, temperature: float) -> _Ops:
    big = float(jnp.finfo(dtype).max) / 8
    if temperature == 0:
        return _Ops(
            jnp.minimum,
            jnp.maximum,
            lambda x, reverse=False: jax.lax.cummin(x, axis=0, reverse=reverse),
            lambda x, reverse=False: jax.lax.cummax(x, axis=0, reverse=reverse),
            big,
        )
    t = temperature

    def lo(a, b):  # −t log(e^{−a/t} + e^{−b/t}), written so that ±big stays finite
        return jnp.minimum(a, b) - t * jnp.log1p(jnp.exp(-jnp.abs(a - b) / t))

    def hi(a, b):
        return jnp.maximum(a, b) + t * jnp.log1p(jnp.exp(-jnp.abs(a - b) / t))

    return _Ops(
        lo,
        hi,
        lambda x, reverse=False: jax.lax.associative_scan(lo, x, reverse=reverse, axis=0),
        lambda x, reverse=False: jax.lax.associative_scan(hi, x, reverse=reverse, axis=0),
        big,
    )


def _fold(op, values):
    out = values[0]
    for v in values[1:]:
        out = op(out, v)
    return out


def _read(buf, k):
    return jax.lax.dynamic_index_in_dim(buf, k, 0, keepdims=False)


def _write(buf, k, v):
    return jax.lax.dynamic_update_index_in_dim(buf, v, k, 0)


# ----------------------------------------------------------------------------- the state machines
class _Stream(NamedTuple):
    """ρ(φ, i − h) at step i: init () -> state, update(state, i, signals) -> (state, value)."""

    h: int
    init: Callable
    update: Callable


class _Fixed(NamedTuple):
    """ρ(φ, τ) for one τ: init () -> state, update(state, i, signals) -> state, result(state) -> value."""

    init: Callable
    update: Callable
    result: Callable


def _predicate(p: Predicate, ops: _Ops, dtype) -> Callable:
    """signals -> the predicate's robustness, ()."""

    def value(sig):
        x = sig[p.signal]
        parts = [x[p.channel]] if p.channel is not None else (list(x) if isinstance(x, SVec) else [x])
        if p.absolute:
            parts = [jnp.abs(v) for v in parts]
        rob = [(p.threshold - v) if p.op in ("<", "<=") else (v - p.threshold) for v in parts]
        return _fold(ops.lo, rob).astype(dtype)

    return value


def _delay(d: int, dtype, big: float):
    """A delay line of d steps: (init, update(state, i, v) -> (state, v of step i − d))."""
    if d == 0:
        return (lambda: ()), (lambda s, i, v: (s, v))

    def update(buf, i, v):
        k = i % d
        return _write(buf, k, v), _read(buf, k)

    return (lambda: jnp.full((d,), big, dtype)), update


def _aligned(kids: list[_Stream], dtype, big):
    """Child streams delayed to their common horizon: (h, init, update(state, i, sig) -> (state, [values]))."""
    h = max(k.h for k in kids)
    lines = [_delay(h - k.h, dtype, big) for k in kids]

    def init():
        return tuple((k.init(), ln[0]()) for k, ln in zip(kids, lines, strict=True))

    def update(state, i, sig):
        new, vals = [], []
        for k, ln, (ks, ds) in zip(kids, lines, state, strict=True):
            ks, v = k.update(ks, i, sig)
            ds, v = ln[1](ds, i, v)
            new.append((ks, ds))
            vals.append(v)
        return tuple(new), vals

    return h, init, update


def _window(w: int, op, scan, ident: float, dtype):
    """Sliding op over the last w values (van Herk / Gil-Werman): (init, update(state, i, v) -> (state, out))."""
    if w == 1:
        return (lambda: ()), (lambda s, i, v: (s, v))

    def init():
        return jnp.full((w,), ident, dtype), jnp.full((w,), ident, dtype), jnp.asarray(ident, dtype)

    def update(state, i, v):
        buf, suffix, prefix = state
        r = i % w
        prefix = jnp.where(r == 0, v, op(prefix, v))
        buf = _write(buf, r, v)
        before = jnp.where(r < w - 1, _read(suffix, jnp.minimum(r + 1, w - 1)), ident)  # the older block's part
        out = op(before, prefix)
        suffix = jax.lax.cond(r == w - 1, lambda b, s: scan(b, reverse=True), lambda b, s: s, buf, suffix)
        return (buf, suffix, prefix), out

    return init, update


def _stream(f: Formula, m: Monitor, ops: _Ops, dtype) -> _Stream:
    big = ops.big
    if isinstance(f, Predicate):
        value = _predicate(f, ops, dtype)
        return _Stream(0, lambda: (), lambda s, i, sig: (s, value(sig)))
    if isinstance(f, Not):
        c = _stream(f.child, m, ops, dtype)
        return _Stream(c.h, c.init, lambda s, i, sig: (lambda r: (r[0], -r[1]))(c.update(s, i, sig)))
    if isinstance(f, (And, Or)):
        op = ops.lo if isinstance(f, And) else ops.hi
        h, init, update = _aligned([_stream(c, m, ops, dtype) for c in f.children], dtype, big)
        return _Stream(h, init, lambda s, i, sig: (lambda r: (r[0], _fold(op, r[1])))(update(s, i, sig)))
    a, b = m.steps(f.a), m.steps(f.b)
    if isinstance(f, (Always, Eventually)):
        c = _stream(f.child, m, ops, dtype)
        lo = isinstance(f, Always)
        winit, wupdate = _window(
            b - a + 1, ops.lo if lo else ops.hi, ops.lo_scan if lo else ops.hi_scan, big if lo else -big, dtype
        )

        def update(state, i, sig):
            cs, ws = state
            cs, v = c.update(cs, i, sig)
            ws, out = wupdate(ws, i, v)
            return (cs, ws), out

        return _Stream(c.h + b, lambda: (c.init(), winit()), update)
    # until: the operands' last b + 1 aligned values, oldest (time T) first
    hc, init, aligned = _aligned([_stream(f.left, m, ops, dtype), _stream(f.right, m, ops, dtype)], dtype, big)

    def until_init():
        return init(), jnp.full((b + 1,), big, dtype), jnp.full((b + 1,), -big, dtype)

    def until_update(state, i, sig):
        cs, lbuf, rbuf = state
        cs, (vl, vr) = aligned(cs, i, sig)
        lbuf = jnp.concatenate([lbuf[1:], vl[None]])
        rbuf = jnp.concatenate([rbuf[1:], vr[None]])
        before = jnp.concatenate([jnp.full((1,), big, dtype), ops.lo_scan(lbuf)[:-1]])  # left on [T, T + k)
        cand = ops.lo(rbuf, before)[a:]
        return (cs, lbuf, rbuf), _fold(ops.hi, [cand[k] for k in range(cand.shape[0])])

    return _Stream(hc + b, until_init, until_update)


def _fixed(f: Formula, tau: int, m: Monitor, ops: _Ops, dtype) -> _Fixed:
    big = ops.big
    if isinstance(f, Predicate):
        value = _predicate(f, ops, dtype)
        return _Fixed(lambda: jnp.zeros((), dtype), lambda s, i, sig: jnp.where(i == tau, value(sig), s), lambda s: s)
    if isinstance(f, Not):
        c = _fixed(f.child, tau, m, ops, dtype)
        return _Fixed(c.init, c.update, lambda s: -c.result(s))
    if isinstance(f, (And, Or)):
        op = ops.lo if isinstance(f, And) else ops.hi
        kids = [_fixed(c, tau, m, ops, dtype) for c in f.children]
        return _Fixed(
            lambda: tuple(k.init() for k in kids),
            lambda s, i, sig: tuple(k.update(ks, i, sig) for k, ks in zip(kids, s, strict=True)),
            lambda s: _fold(op, [k.result(ks) for k, ks in zip(kids, s, strict=True)]),
        )
    a, b = m.steps(f.a), m.steps(f.b)
    if isinstance(f, (Always, Eventually)):
        c = _stream(f.child, m, ops, dtype)
        lo = isinstance(f, Always)
        op, ident = (ops.lo, big) if lo else (ops.hi, -big)
        first, last = tau + a + c.h, tau + b + c.h

        def update(state, i, sig):
            cs, acc = state
            cs, v = c.update(cs, i, sig)
            return cs, jnp.where((i >= first) & (i <= last), op(acc, v), acc)

        return _Fixed(lambda: (c.init(), jnp.asarray(ident, dtype)), update, lambda s: s[1])
    hc, init, aligned = _aligned([_stream(f.left, m, ops, dtype), _stream(f.right, m, ops, dtype)], dtype, big)

    def until_update(state, i, sig):
        cs, before, best = state  # before: min of left over [τ, t); best: the max so far
        cs, (vl, vr) = aligned(cs, i, sig)
        t = i - hc
        best = jnp.where((t >= tau + a) & (t <= tau + b), ops.hi(best, ops.lo(vr, before)), best)
        before = jnp.where(t >= tau, ops.lo(before, vl), before)
        return cs, before, best

    return _Fixed(lambda: (init(), jnp.asarray(big, dtype), jnp.asarray(-big, dtype)), until_update, lambda s: s[2])


# ----------------------------------------------------------------------------- the monitor's face
class Online(NamedTuple):
    """init() -> state; update(state, i, signals) -> state; result(state) -> robustness ()."""

    init: Callable
    update: Callable
    result: Callable


def online(m: Monitor, dtype) -> Online:
    """The monitor's state machine for one sample (vmap it with the rollout).

    signals: name -> value at t_i = i·dt for every name of `mmjax.domain.stl.SIGNALS` the formula reads
    (per-channel signals as `SVec`s or (n,) arrays, base_error ()); i: the step index (int32 ()).
    """
    exact = _fixed(m.formula, 0, m, _ops(dtype, 0.0), dtype)
    if m.temperature == 0:
        return Online(exact.init, exact.update, exact.result)
    smooth = _fixed(m.formula, 0, m, _ops(dtype, m.temperature), dtype)

    def result(s):
        e, sm = exact.result(s[0]), smooth.result(s[1])
        return sm + jax.lax.stop_gradient(e - sm)  # the exact value, the smooth derivative

    return Online(
        lambda: (exact.init(), smooth.init()),
        lambda s, i, sig: (exact.update(s[0], i, sig), smooth.update(s[1], i, sig)),
        result,
    )


def memory(m: Monitor, dtype="float64") -> int:
    """Floats of monitor state per sample (× itemsize for bytes); set by the formula and dt alone."""
    state = jax.eval_shape(online(m, jnp.dtype(dtype)).init)
    return sum(int(x.size) for x in jax.tree_util.tree_leaves(state))


def horizon_steps(m: Monitor) -> int:
    """The last step the monitor reads (its value is final after it)."""
    return m.steps(formula_horizon(m.formula))
