"""Backstepping sliding-mode control law (per channel, vectors of size n: arrays or `SVec`).

    z1 = q − q_d,  ż1 = q̇ − q̇_d,  z2 = ż1 + c1 z1,  s = k z1 + z2,
    τ = M̂ [q̈_d − (k + c1) ż1 − h s − η sw(s)] + Ĉ q̇ + Ĝ − d̂.

The switching function sw is a structural (static) choice: ``sign`` (the
paper's), ``sat`` (sat(s/φ)) or ``tanh`` (tanh(s/φ)).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp

from mmjax.core.fastmath import clip, reciprocal
from mmjax.core.gains import Gains
from mmjax.core.linalg import entries, matvec
from mmjax.core.svec import SVec, cmap
from mmjax.domain.choices import Switching


class NominalTerms(NamedTuple):
    """The controller's model evaluated at the measured state: M̂ (n, n), Ĉq̇ (n,), Ĝ (n,)."""

    mass: jnp.ndarray
    coriolis: jnp.ndarray
    gravity: jnp.ndarray


class Reference(NamedTuple):
    """Desired trajectory at one instant: q_d, q̇_d, q̈_d, each (n,).

    pose: desired base pose (n_pose,) for models with a pose (e.g. [x_d, y_d, φ_d]
    of a path reference), or None when the reference does not prescribe one.
    """

    q: jnp.ndarray
    qd: jnp.ndarray
    qdd: jnp.ndarray
    pose: jnp.ndarray | None = None


def _sign(s, phi):
    return cmap(lambda s, phi: jnp.sign(s), s, phi)


def _sat(s, phi):
    return cmap(lambda s, phi: clip(s * reciprocal(phi), -1.0, 1.0), s, phi)


def _tanh(s, phi):
    return cmap(lambda s, phi: jnp.tanh(s * reciprocal(phi)), s, phi)


SWITCHING: dict[Switching, Callable] = {Switching.SIGN: _sign, Switching.SAT: _sat, Switching.TANH: _tanh}


def nominal_terms(model, p_hat, q, qd, trig=None) -> NominalTerms:
    """Evaluate the nominal model once; shared by controller and observer (trig: see `Model.terms`)."""
    return NominalTerms(*model.terms(p_hat, q, qd, trig))


def componentwise(terms: NominalTerms) -> NominalTerms:
    """The terms with M as rows of scalars and C q̇, G as `SVec`s, each split once (see
    `mmjax.core.svec.unstack`): the controller, the observer and the metrics all read them, and in
    reverse mode their cotangents then add per entry instead of as (n, n) and (n,) arrays."""
    return NominalTerms(entries(terms.mass), SVec.of(terms.coriolis), SVec.of(terms.gravity))


def sliding_surface(gains: Gains, q, qd, ref: Reference):
    """(z1, ż1, s), each (n,)."""
    z1 = q - ref.q
    z1d = qd - ref.qd
    s = gains.k * z1 + z1d + gains.c1 * z1
    return z1, z1d, s


def sliding_mode(switching: str = "sat") -> Callable:
    """Make the control law ``control(gains, terms, q, qd, ref, d_hat) -> (τ, s)``.

    Args:
        switching: ``"sign"``, ``"sat"`` or ``"tanh"``.
    Returns:
        A pure function; τ and s have shape (n,).
    """
    if switching not in SWITCHING:
        raise ValueError(f"controller.switching: {switching!r}; allowed: {[s.value for s in Switching]}")
    sw = SWITCHING[switching]

    def control(gains: Gains, terms: NominalTerms, q, qd, ref: Reference, d_hat):
        _, z1d, s = sliding_surface(gains, q, qd, ref)
        v = ref.qdd - (gains.k + gains.c1) * z1d - gains.h * s - gains.eta * sw(s, gains.phi)
        tau = matvec(terms.mass, v) + terms.coriolis + terms.gravity - d_hat
        return tau, s

    return control
