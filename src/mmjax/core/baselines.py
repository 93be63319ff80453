"""Baseline control laws and two extended-state observers shipped beside SMC + NDO, as `mmjax.core.law` values
(registered on import). Per channel i, z1 = q − q_d, ż1 = q̇ − q̇_d; M̂, Ĉq̇, Ĝ are the nominal
model at the measured state (`mmjax.core.control.NominalTerms`), d̂ the observer's estimate.

``pd_gravity``: PD with gravity compensation (classic: no model inertia, no acceleration feedforward)

    τ = Ĝ(q) − Kp z1 − Kd ż1 − d̂,                          Kp (M/s²), Kd (M/s) per channel.

``computed_torque``: inverse dynamics with a PD outer loop

    τ = M̂(q) (q̈_d − Kd ż1 − Kp z1) + Ĉq̇ + Ĝ − d̂,          Kp (1/s²), Kd (1/s) per channel.

``super_twisting``: second-order sliding mode (Levant 1993) on σ = ż1 + λ z1, with the model
feedforward of the paper's SMC

    τ = M̂(q) (q̈_d − λ ż1 + v) + Ĉq̇ + Ĝ − d̂,   v = −k1 ⌊σ⌉^½ + w,   ẇ = −k2 sign(σ),  w(0) = 0,

with ⌊σ⌉^½ = |σ|^½ sign(σ), computed as σ / √(|σ| + ε) with ε = `ST_EPS` (1e-12, units of σ):
within a relative ε/(2|σ|) of |σ|^½ sign σ (5e-8 at |σ| = 1e-5, the late |σ| of the paper's rollout
at dt = 1e-3, set by the discrete-time chattering), linear below ~ε, and with a finite derivative
everywhere (at most 1/√ε = 1e6, at σ = 0) where the exact one is infinite at 0. sign is exact (its
derivative is 0 almost everywhere; the gains k1, k2, λ still get gradients). The state is w (n,).

``eso``: the linear extended-state observer of the literature (ADRC, Gao 2003 bandwidth
parameterization), third order and fed with the measured q only; per channel, with
u0 = M̂⁻¹ (τ − Ĉq̇ − Ĝ) and e = q − ẑ1,

    ẑ1' = ẑ2 + β1 e,   ẑ2' = ẑ3 + u0 + β2 e,   ẑ3' = β3 e,   d̂ = M̂(q) ẑ3,
    β1 = 3 ω_o, β2 = 3 ω_o², β3 = ω_o³;   (ẑ1, ẑ2, ẑ3)(0) = (q0, q̇0, 0), so d̂(0) = 0 as the NDO's.

ẑ1 ≈ q, ẑ2 ≈ q̇, ẑ3 ≈ M̂⁻¹ d (the lumped disturbance in acceleration units). With an exact model and
constant M̂⁻¹ d the errors e = ẑ − (q, q̇, M̂⁻¹ d) obey ė = [[−β1, 1, 0], [−β2, 0, 1], [−β3, 0, 0]] e:
a triple pole at −ω_o.

``eso_velocity``: the second-order observer on the measured q̇ (ẑ2 ≈ q̇, ẑ3 ≈ M̂⁻¹ d per channel)

    ẑ2' = M̂⁻¹ (τ − Ĉq̇ − Ĝ) + ẑ3 + β1 (q̇ − ẑ2),   ẑ3' = β2 (q̇ − ẑ2),   d̂ = M̂(q) ẑ3,
    β1 = 2 ω_o, β2 = ω_o²;   ẑ2(0) = q̇0, ẑ3(0) = 0; its errors have a double pole at −ω_o.

Fair defaults (the comparison with the paper's SMC + NDO changes the law, not the speed asked of it).
With an exact model and d̂ = d, the SMC gives ṡ = −h s − η sw(s) and, with s = (k + c1) z1 + ż1,
ż1 = −(k + c1) z1 + s: on the surface the tracking error decays at c1 + k = 10 rad/s (its defaults
c1 = k = 5 1/s), reached at the faster rate h = 20 1/s. The baselines get that sliding-phase rate:

- PD + G and computed torque: the error dynamics B z̈1 + Kd ż1 + Kp z1 = 0 (PD + G, B the decoupled
  nominal inertia diag M̂(q0)), z̈1 + Kd ż1 + Kp z1 = 0 (computed torque) critically damped with
  ω = ``omega_c`` = 10 rad/s, ζ = ``zeta`` = 1: a double pole at −10, the SMC's slow pole.
  PD + G: Kp = B ω² (= [1350, 92.2, 8.0] on cart2link at q0 = 0), Kd = 2 ζ B ω ([270, 18.4, 1.6]);
  computed torque: Kp = ω² = 100 1/s², Kd = 2 ζ ω = 20 1/s. The SMC's linear part (η = 0) is
  computed torque with Kp = h (c1 + k) = 200, Kd = c1 + k + h = 30 (poles −10, −20, ω ≈ 14.1, ζ ≈ 1.06);
  set omega_c = √200, zeta = 1.06 (or kp, kd) for that stiffer match. PD + G has no model inertia
  and no q̈_d feedforward: its tracking error on a moving reference is its own, by design.
- Super-twisting: λ = 10 1/s makes σ the SMC's s exactly (λ = c1 + k). On σ = 0 the error decays at
  λ. With the exact model, σ̇ = v + ρ, ρ = M⁻¹(d − d̂), and the algorithm keeps σ = 0 after a finite
  time if |ρ̇| ≤ L; the gains follow Levant's rule k1 = 1.5 √L, k2 = 1.1 L (Levant 1998, the usual
  choice since), L = ``lipschitz``.
  Default L = 100 qdd/s on every channel: the paper's d = 5 + 0.15 sin t through M̂⁻¹, along its
  reference q_d = sin t on cart2link, has |ρ̇| ≤ [2.5, 31, 98] per channel without an observer (the
  bias 5 through the configuration-dependent M̂(q)⁻¹, not the sine: M̂⁻¹ḋ alone is ≤ [0.03, 1.1, 5]),
  so L = 100 covers the law alone, the paper's no-observer comparison; with the NDO ρ is the observer's
  small error after its transient. Hence k1 = 15 qdd/√qd, k2 = 110 qdd/s.
- ESO: ω_o = 80 rad/s, the NDO's default bandwidth: the same nominal rate, every error mode of
  either ESO at exactly −80 (triple for `eso`, double for `eso_velocity`). The NDO's error matrix
  L0 M̂⁻¹ with L0 = 80 diag M̂(q0) has the rate 80 only on decoupled channels (on cart2link at q0 = 0:
  80 for the base, 43 and 523 rad/s for the coupled arm). To a slowly varying input `eso` lags by
  3/ω_o, `eso_velocity` by 2/ω_o, the NDO by 1/ω_o; in exchange the ESOs do not pass q̇ noise
  straight through (the NDO's d̂ = ξ + L0 q̇ has gain L0 at high frequency), and `eso` needs no q̇
  but in Ĉq̇. Their lumped state is M̂⁻¹ d, which moves with the configuration even for a constant d
  (|d/dt M̂⁻¹ d| up to ~100 on the paper's scenario, above), which an ESO must follow with its lag:
  late in that scenario (t > 5 s) the elbow's RMS error is 9.1e-3 rad with `eso`, 5.5e-3 with
  `eso_velocity` and 5.8e-5 with the NDO. An ESO whose third state is d itself
  (ẑ2' = M̂⁻¹ (τ − Ĉq̇ − Ĝ + ẑ3) + β1 (q̇ − ẑ2), ẑ3' = β2 M̂ (q̇ − ẑ2), d̂ = ẑ3; the same poles) got
  2.6e-4 there; it is not shipped.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from mmjax.core.control import NominalTerms, Reference
from mmjax.core.law import Controller, Observer, register_controller, register_observer
from mmjax.core.linalg import matvec, spd_solve
from mmjax.core.svec import cmap, zeros_like
from mmjax.domain.params import POSITIVE, Param

OMEGA_C = 10.0  # rad/s: the SMC's sliding-phase rate c1 + k at its defaults
ZETA = 1.0  # critically damped
ST_LIPSCHITZ = 100.0  # qdd/s: bound on |ρ̇| of the paper's scenario without an observer (see above)
ST_EPS = 1e-12  # units of σ (qd): regularization of |σ|^½ sign σ, see the module docstring
ESO_BANDWIDTH = 80.0  # rad/s: the NDO's default bandwidth


def _inertia(ctx) -> list[float]:
    """B = diag M̂(q0), (n,) host floats."""
    return [float(ctx.mass_q0[i][i]) for i in range(ctx.n)]


def _channels(value, ctx) -> list[float]:
    """A per-channel config value (a number or n of them) as n host floats."""
    return [float(x) for x in np.broadcast_to(np.asarray(value, np.float64), (ctx.n,))]


def _tracking_error(q, qd, ref: Reference):
    """(z1, ż1) = (q − q_d, q̇ − q̇_d), each (n,)."""
    return q - ref.q, qd - ref.qd


_OMEGA = Param(
    "omega_c",
    OMEGA_C,
    "rad/s",
    POSITIVE,
    per_channel=False,
    tunable=False,
    doc="closed-loop natural frequency ω of the error dynamics; sets kp and kd unless given",
)
_ZETA = Param(
    "zeta",
    ZETA,
    "1",
    POSITIVE,
    per_channel=False,
    tunable=False,
    doc="closed-loop damping ratio ζ; sets kd unless given",
)

PD_GRAVITY_PARAMS = (
    _OMEGA,
    _ZETA,
    Param(
        "kp",
        lambda v, ctx: [b * float(v["omega_c"]) ** 2 for b in _inertia(ctx)],
        "M/s²",
        POSITIVE,
        doc="proportional gain (force per unit of q); default B ω², B = diag M̂(q0)",
        derived_from=("omega_c",),
    ),
    Param(
        "kd",
        lambda v, ctx: [2.0 * float(v["zeta"]) * float(v["omega_c"]) * b for b in _inertia(ctx)],
        "M/s",
        POSITIVE,
        doc="derivative gain (force per unit of q̇); default 2 ζ B ω, B = diag M̂(q0)",
        derived_from=("omega_c", "zeta"),
    ),
)

COMPUTED_TORQUE_PARAMS = (
    _OMEGA,
    _ZETA,
    Param(
        "kp",
        lambda v, ctx: [float(v["omega_c"]) ** 2] * ctx.n,
        "1/s²",
        POSITIVE,
        doc="proportional gain of the outer loop; default ω²",
        derived_from=("omega_c",),
    ),
    Param(
        "kd",
        lambda v, ctx: [2.0 * float(v["zeta"]) * float(v["omega_c"])] * ctx.n,
        "1/s",
        POSITIVE,
        doc="derivative gain of the outer loop; default 2 ζ ω",
        derived_from=("omega_c", "zeta"),
    ),
)


def _no_surface(z1):
    return zeros_like(z1)


def _pd_gravity_control(p, x, terms: NominalTerms, q, qd, ref: Reference, d_hat):
    """τ = Ĝ − kp z1 − kd ż1 − d̂, (n,); s = 0 (no sliding variable); no state."""
    z1, z1d = _tracking_error(q, qd, ref)
    tau = terms.gravity - p["kp"] * z1 - p["kd"] * z1d - d_hat
    return tau, _no_surface(z1), x


def _computed_torque_control(p, x, terms: NominalTerms, q, qd, ref: Reference, d_hat):
    """τ = M̂ (q̈_d − kd ż1 − kp z1) + Ĉq̇ + Ĝ − d̂, (n,); s = 0 (no sliding variable); no state."""
    z1, z1d = _tracking_error(q, qd, ref)
    v = ref.qdd - p["kd"] * z1d - p["kp"] * z1
    tau = matvec(terms.mass, v) + terms.coriolis + terms.gravity - d_hat
    return tau, _no_surface(z1), x


PD_GRAVITY = register_controller(
    Controller(
        name="pd_gravity",
        params=PD_GRAVITY_PARAMS,
        control=_pd_gravity_control,
        tune_default=("kp", "kd"),
        doc="PD with gravity compensation",
    )
)

COMPUTED_TORQUE = register_controller(
    Controller(
        name="computed_torque",
        params=COMPUTED_TORQUE_PARAMS,
        control=_computed_torque_control,
        tune_default=("kp", "kd"),
        doc="computed torque (inverse dynamics + PD)",
    )
)


# --- super-twisting ---------------------------------------------------------------------------------

SUPER_TWISTING_PARAMS = (
    Param("lam", OMEGA_C, "1/s", POSITIVE, doc="sliding-variable gain, σ = ż1 + λ z1"),
    Param(
        "lipschitz",
        ST_LIPSCHITZ,
        "qdd/s",
        POSITIVE,
        tunable=False,
        doc="bound L on |dρ/dt|, ρ the perturbation of σ̇; sets k1 and k2 unless given",
    ),
    Param(
        "k1",
        lambda v, ctx: [1.5 * x**0.5 for x in _channels(v["lipschitz"], ctx)],
        "qdd/√qd",
        POSITIVE,
        doc="gain of |σ|^½ sign σ; default 1.5 √L",
        derived_from=("lipschitz",),
    ),
    Param(
        "k2",
        lambda v, ctx: [1.1 * x for x in _channels(v["lipschitz"], ctx)],
        "qdd/s",
        POSITIVE,
        doc="gain of the integral of sign σ; default 1.1 L",
        derived_from=("lipschitz",),
    ),
)


def signed_sqrt(s):
    """|σ|^½ sign σ, as σ / √(|σ| + `ST_EPS`) (finite derivative at 0, see the module docstring); like σ."""
    return cmap(lambda s: s / jnp.sqrt(jnp.abs(s) + ST_EPS), s)


def st_surface(p, q, qd, ref: Reference):
    """σ = ż1 + λ z1, (n,) (units of q̇)."""
    z1, z1d = _tracking_error(q, qd, ref)
    return z1d + p["lam"] * z1


def _st_init(p, q, qd):
    return zeros_like(qd)  # w(0) = 0, (n,)


def _st_control(p, w, terms: NominalTerms, q, qd, ref: Reference, d_hat):
    """τ = M̂ (q̈_d − λ ż1 + v) + Ĉq̇ + Ĝ − d̂, v = −k1 ⌊σ⌉^½ + w; returns (τ, σ, ẇ = −k2 sign σ)."""
    _, z1d = _tracking_error(q, qd, ref)
    sigma = st_surface(p, q, qd, ref)
    v = w - p["k1"] * signed_sqrt(sigma)
    tau = matvec(terms.mass, ref.qdd - p["lam"] * z1d + v) + terms.coriolis + terms.gravity - d_hat
    return tau, sigma, -p["k2"] * cmap(jnp.sign, sigma)


SUPER_TWISTING = register_controller(
    Controller(
        name="super_twisting",
        params=SUPER_TWISTING_PARAMS,
        control=_st_control,
        init=_st_init,
        surface=st_surface,
        tune_default=("k1", "k2"),
        doc="super-twisting second-order sliding mode (Levant)",
    )
)


# --- extended-state observers -----------------------------------------------------------------------

ESO_PARAMS = (
    Param(
        "omega_o",
        ESO_BANDWIDTH,
        "rad/s",
        POSITIVE,
        per_channel=False,
        doc="observer bandwidth: β1 = 3 ω_o, β2 = 3 ω_o², β3 = ω_o³ (triple pole at −ω_o)",
    ),
)


def _eso_init(p, q, qd):
    """(ẑ1, ẑ2, ẑ3) = (q0, q̇0, 0), each (n,)."""
    return q, qd, zeros_like(q)


def _eso_rate(p, terms: NominalTerms, xi, q, qd, tau):
    """(ẑ1', ẑ2', ẑ3'), each (n,): the innovation is q − ẑ1 (q̇ enters only through Ĉq̇ in u0)."""
    z1, z2, z3 = xi
    w = p["omega_o"]
    e = q - z1
    u0 = spd_solve(terms.mass, tau - terms.coriolis - terms.gravity)
    return z2 + (3.0 * w) * e, z3 + u0 + (3.0 * w * w) * e, (w * w * w) * e


def _eso_estimate(p, terms: NominalTerms, xi, q, qd):
    """d̂ = M̂(q) ẑ3, (n,) (units of the generalized forces)."""
    return matvec(terms.mass, xi[2])


def _eso_error_rate(p, mass) -> float:
    """Every error mode at −ω_o (1/s), whatever the inertia (both ESOs)."""
    return float(np.asarray(p["omega_o"]))


ESO = register_observer(
    Observer(
        "eso",
        ESO_PARAMS,
        _eso_init,
        _eso_rate,
        _eso_estimate,
        doc="linear extended-state observer on q (third order, Gao 2003)",
        error_rate=_eso_error_rate,
    )
)

ESO_VELOCITY_PARAMS = (
    Param(
        "omega_o",
        ESO_BANDWIDTH,
        "rad/s",
        POSITIVE,
        per_channel=False,
        doc="observer bandwidth: β1 = 2 ω_o, β2 = ω_o² (double pole at −ω_o)",
    ),
)


def _eso_velocity_init(p, q, qd):
    """(ẑ2, ẑ3) = (q̇0, 0), each (n,)."""
    return qd, zeros_like(qd)


def _eso_velocity_rate(p, terms: NominalTerms, xi, q, qd, tau):
    """(ẑ2', ẑ3'), each (n,)."""
    z2, z3 = xi
    w = p["omega_o"]
    innovation = qd - z2
    z2_rate = spd_solve(terms.mass, tau - terms.coriolis - terms.gravity) + z3 + (2.0 * w) * innovation
    return z2_rate, (w * w) * innovation


def _eso_velocity_estimate(p, terms: NominalTerms, xi, q, qd):
    """d̂ = M̂(q) ẑ3, (n,)."""
    return matvec(terms.mass, xi[1])


ESO_VELOCITY = register_observer(
    Observer(
        "eso_velocity",
        ESO_VELOCITY_PARAMS,
        _eso_velocity_init,
        _eso_velocity_rate,
        _eso_velocity_estimate,
        doc="second-order extended-state observer on the measured q̇",
        error_rate=_eso_error_rate,
    )
)
