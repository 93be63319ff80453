"""The nonlinear disturbance observer (Chen et al., 2000 form) and "none", as `mmjax.core.law.Observer`s.

    d̂ = ξ + p(q̇),   p(q̇) = L0 q̇,   L(q) = L0 M̂(q)⁻¹,
    ξ̇ = −L(q) ξ − L(q) [p(q̇) + τ − Ĉ(q, q̇) q̇ − Ĝ(q)].

For an exact model and constant d the error d̃ = d − d̂ obeys d̃̇ = −L0 M̂⁻¹ d̃, so with the default
L0 = bandwidth · diag M̂(q0) every channel's error decays at about `bandwidth` rad/s.
``observer = "none"`` gives d̂ = 0 with an empty state, so a law alone runs through the same engine.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from mmjax.core.law import Observer, register_observer
from mmjax.core.linalg import spd_solve
from mmjax.core.svec import SVec, zeros_like
from mmjax.domain.params import POSITIVE, Param

NDO_PARAMS = (
    Param(
        "bandwidth",
        80.0,
        "rad/s",
        POSITIVE,
        per_channel=False,
        tunable=False,
        doc="error-decay rate of every channel; sets L0 = bandwidth · diag M̂(q0) unless L0 is given",
    ),
    Param(
        "L0",
        lambda v, ctx: [float(v["bandwidth"]) * ctx.mass_q0[i][i] for i in range(ctx.n)],
        "M/s",
        POSITIVE,
        doc="observer gain, L(q) = L0 M̂(q)⁻¹ (default from the bandwidth)",
        derived_from=("bandwidth",),
    ),
)


def _ndo_init(p, q, qd):
    return -p["L0"] * qd  # ξ0 = −L0 q̇0, so that d̂(0) = 0


def _ndo_estimate(p, terms, xi, q, qd):
    return xi + p["L0"] * qd


def _ndo_rate(p, terms, xi, q, qd, tau):
    inner = xi + p["L0"] * qd + tau - terms.coriolis - terms.gravity
    return -p["L0"] * spd_solve(terms.mass, inner)


def _ndo_error_rate(p, mass) -> float:
    """The fastest mode of d̃̇ = −L0 M̂⁻¹ d̃ (1/s): the largest eigenvalue of L0 M̂⁻¹ (real: L0 > 0, M̂ SPD)."""
    L0 = np.broadcast_to(np.asarray(p["L0"], np.float64), (len(mass),))
    return float(np.max(np.linalg.eigvals(L0[:, None] * np.linalg.inv(mass)).real))


NDO = register_observer(
    Observer(
        "ndo",
        NDO_PARAMS,
        _ndo_init,
        _ndo_rate,
        _ndo_estimate,
        doc="nonlinear disturbance observer (Chen et al., 2000)",
        tune_default=("L0",),
        error_rate=_ndo_error_rate,
    )
)


def _none_init(p, q, qd):
    return SVec(()) if isinstance(qd, SVec) else jnp.zeros((0,), dtype=q.dtype)


def _none_estimate(p, terms, xi, q, qd):
    return zeros_like(qd)


def _none_rate(p, terms, xi, q, qd, tau):
    return xi


NO_OBSERVER = register_observer(
    Observer("none", (), _none_init, _none_rate, _none_estimate, doc="no observer: d̂ = 0 (the law alone)")
)
