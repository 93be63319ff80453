"""The paper's backstepping sliding-mode law as a `mmjax.core.law.Controller` (per channel, vectors
of size n: arrays or `SVec`), and the nominal-model terms every law reads.

    z1 = q − q_d,  ż1 = q̇ − q̇_d,  z2 = ż1 + c1 z1,  s = k z1 + z2,
    τ = M̂ [q̈_d − (k + c1) ż1 − h s − η sw(s)] + Ĉ q̇ + Ĝ − d̂.

The switching function sw is a structural (static) option: ``sat`` (sat(s/φ), the default),
``sign`` (the paper's) or ``tanh`` (tanh(s/φ)). Its stability condition (`mmjax.domain.stability`)
is the law's own `Controller.margin`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp

from mmjax.core.fastmath import clip, reciprocal
from mmjax.core.law import Controller, register_controller
from mmjax.core.linalg import entries, matvec
from mmjax.core.svec import SVec, cmap
from mmjax.domain import stability
from mmjax.domain.choices import Switching, values
from mmjax.domain.params import NONNEGATIVE, POSITIVE, Option, Param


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


def sliding_surface(p, q, qd, ref: Reference):
    """(z1, ż1, s), each (n,), of the gains p["c1"], p["k"]."""
    z1 = q - ref.q
    z1d = qd - ref.qd
    s = p["k"] * z1 + z1d + p["c1"] * z1
    return z1, z1d, s


SMC_PARAMS = (
    Param("c1", 5.0, "1/s", POSITIVE, doc="backstepping gain, α1 = c1 z1"),
    Param("k", 5.0, "1/s", NONNEGATIVE, doc="sliding-surface gain, s = k z1 + z2"),
    Param("h", 20.0, "1/s", POSITIVE, doc="reaching-law gain, ṡ = −h s − η sw(s)"),
    Param("eta", 0.5, "qdd", NONNEGATIVE, doc="switching gain (units of q̈)"),
    Param("phi", 0.05, "qd", POSITIVE, doc="boundary-layer width of sat and tanh (units of s)"),
)
SWITCHING_OPTION = Option(
    "switching",
    (Switching.SAT.value, Switching.SIGN.value, Switching.TANH.value),
    "switching function sw(s): sat(s/φ), sign(s) (the paper's) or tanh(s/φ)",
)


INERTIA = Param(
    "inertia",
    lambda v, ctx: [ctx.mass_q0[i][i] for i in range(ctx.n)],
    "M",
    POSITIVE,
    tunable=False,
    doc="constant inertia per channel (default: diag M̂(q0))",
)


def smc_margin(v):
    """h (c1 + k) − 1/4 per channel (`mmjax.domain.stability`)."""
    return stability.stability_margin(v["c1"], v["k"], v["h"])


def smc_boundary(name: str, v):
    """The value of c1, k or h at which h (c1 + k) = 1/4, the others fixed (`mmjax.domain.stability`)."""
    return stability.boundary(name, v["c1"], v["k"], v["h"])


def smooth_switching(options: dict) -> dict:
    """For gradients: sign -> tanh (its derivative is zero almost everywhere); sat, tanh kept."""
    return {"switching": Switching.TANH.value} if options["switching"] == Switching.SIGN else options


def sliding_mode(switching: str = "sat", feedforward: bool = True) -> Controller:
    """The backstepping SMC with switching function `switching` (``"sign"``, ``"sat"``, ``"tanh"``).

    feedforward: with the nominal model's M̂(q) and Ĉ q̇ + Ĝ (the paper's law); False: without them
    (`SMC_NO_FEEDFORWARD`, a decentralized baseline): τ = B v − d̂ with a constant inertia B per
    channel (parameter ``inertia``, default diag M̂(q0)), so the gains keep their units.
    Returns a stateless `Controller`: control(...) -> (τ, s, ()), τ and s of shape (n,).
    """
    if switching not in SWITCHING:
        raise ValueError(f"controller.switching: {switching!r}; allowed: {list(values(Switching))}")
    sw = SWITCHING[Switching(switching)]

    def control(p, x, terms: NominalTerms, q, qd, ref: Reference, d_hat):
        _, z1d, s = sliding_surface(p, q, qd, ref)
        v = ref.qdd - (p["k"] + p["c1"]) * z1d - p["h"] * s - p["eta"] * sw(s, p["phi"])
        if feedforward:
            tau = matvec(terms.mass, v) + terms.coriolis + terms.gravity - d_hat
        else:
            tau = p["inertia"] * v - d_hat
        return tau, s, x

    def surface(p, q, qd, ref):
        return sliding_surface(p, q, qd, ref)[2]

    return Controller(
        name="smc" if feedforward else "smc_no_ff",
        params=SMC_PARAMS if feedforward else (*SMC_PARAMS, INERTIA),
        control=control,
        surface=surface,
        options=(SWITCHING_OPTION,),
        option_values=(("switching", str(switching)),),
        build=sliding_mode if feedforward else _no_feedforward,
        margin=smc_margin,
        condition=stability.EXPLANATION,
        boundary=smc_boundary,
        boundary_params=("h", "c1", "k"),
        smooth=smooth_switching,
        tune_default=("c1", "k"),
        doc="backstepping sliding-mode control" + ("" if feedforward else " without the model feedforward"),
    )


def _no_feedforward(switching: str = "sat") -> Controller:
    return sliding_mode(switching, feedforward=False)


SMC = register_controller(sliding_mode())
SMC_NO_FEEDFORWARD = register_controller(sliding_mode(feedforward=False))
