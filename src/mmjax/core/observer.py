"""Nonlinear disturbance observer (Chen et al., 2000 form) as a pure (init, rate, estimate) triple.

    d̂ = ξ + p(q̇),   p(q̇) = L0 q̇,   L(q) = L0 M̂(q)⁻¹,
    ξ̇ = −L(q) ξ − L(q) [p(q̇) + τ − Ĉ(q, q̇) q̇ − Ĝ(q)].

For an exact model and constant d the error d̃ = d − d̂ obeys d̃̇ = −L0 M̂⁻¹ d̃.
``observer = "none"`` gives d̂ = 0 with an empty state, so SMC alone runs
through the same engine.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp

from mmjax.core.control import NominalTerms
from mmjax.core.gains import Gains
from mmjax.core.linalg import spd_solve
from mmjax.core.svec import SVec, zeros_like
from mmjax.domain.choices import ObserverKind


class Observer(NamedTuple):
    """init(gains, q, qd) -> ξ0;  rate(gains, terms, ξ, qd, τ) -> ξ̇;  estimate(gains, ξ, qd) -> d̂ (n,)."""

    init: Callable
    rate: Callable
    estimate: Callable


def ndo(n: int) -> Observer:
    """The NDO on n channels; ξ has shape (n,) and starts at −L0 q̇0 so that d̂(0) = 0."""

    def init(gains: Gains, q, qd):
        return -gains.L0 * qd

    def estimate(gains: Gains, xi, qd):
        return xi + gains.L0 * qd

    def rate(gains: Gains, terms: NominalTerms, xi, qd, tau):
        inner = xi + gains.L0 * qd + tau - terms.coriolis - terms.gravity
        return -gains.L0 * spd_solve(terms.mass, inner)

    return Observer(init, rate, estimate)


def no_observer(n: int) -> Observer:
    """d̂ = 0: SMC alone."""

    def init(gains, q, qd):
        return SVec(()) if isinstance(qd, SVec) else jnp.zeros((0,), dtype=q.dtype)

    def estimate(gains, xi, qd):
        return zeros_like(qd)

    def rate(gains, terms, xi, qd, tau):
        return xi

    return Observer(init, rate, estimate)


OBSERVERS: dict[ObserverKind, Callable[[int], Observer]] = {ObserverKind.NDO: ndo, ObserverKind.NONE: no_observer}


def make_observer(kind: str, n: int) -> Observer:
    if kind not in OBSERVERS:
        raise ValueError(f"observer.kind: {kind!r}; allowed: {[k.value for k in ObserverKind]}")
    return OBSERVERS[kind](n)
