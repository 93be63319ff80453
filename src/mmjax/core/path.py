"""Base paths for mobile manipulators: the ``path`` reference kind.

A path reference drives the base channels of a model with a mobile base (the
wheel angles of ``diffdrive2link``) from a desired planar path of the base and
the other channels (the arm) with sines, all on one clock τ(t) that starts
from rest.

Paths (in a frame rotated by ``heading`` about the start point, the origin):

- ``line``:    p(τ) = v τ (1, 0);  s = v τ;  φ = 0.
- ``circle``:  p(τ) = R (sin ωτ, 1 − cos ωτ), ω = v/R (counter-clockwise);
  s = v τ;  φ = ωτ.
- ``figure8``: the lemniscate of Gerono p(τ) = a (sin u, ½ sin 2u), u = ωτ,
  started at the crossing heading 45° (right lobe clockwise, left lobe
  counter-clockwise, curvature 1/a at the tips). The heading of
  p'(u) = a (cos u, cos 2u) is unwrapped in closed form (the x-velocity
  changes sign only where the y-velocity is ±1). The arc length
  s = a σ(u), σ(u) = ∫₀ᵘ √(cos² v + cos² 2v) dv, is an elliptic integral; its
  integrand is analytic, positive and π-periodic, so σ is written as its
  cosine-Fourier series (`_SIGMA_COEF`, 48 terms: truncation below 1e-16).
  ω = v̄ / (a σ̄) with v̄ the mean speed and σ̄ = σ(2π)/2π ≈ 0.9704 (perimeter
  ≈ 6.0972 a).

v is ``speed`` (m/s; for ``figure8`` the mean speed over a loop), R and a are
``size`` (m). Base channels: the desired forward speed v_d = ṡ and yaw rate
ω_d = φ̇_d give the wheel rates θ̇R,d = (v_d + b ω_d)/r, θ̇L,d = (v_d − b ω_d)/r,
integrated in closed form: θR,d = (s + b (φ − φ0))/r, θL,d = (s − b (φ − φ0))/r,
i.e. q_base,d = B [s, φ − φ0] with B = ``Model.base_map(p̂)`` (n, 2), evaluated
on the controller's nominal parameters (so wheel radius and track errors of the
true plant show as base position error). Arm channels (zero rows of B):
q_d,i = offset_i + amplitude_i sin(frequency_i τ + phase_i).

Clock: τ(t) = t/2 − (T/2π) sin(πt/T) for t < T = ``ramp``, t − T/2 after, so
τ̇ rises from 0 to 1 with τ̈ continuous: the whole reference starts from rest
(q̇_d(0) = 0, q̈_d(0) = 0) and matches a robot standing still at t = 0.

The desired pose (x_d, y_d, φ_d) travels in `Reference.pose`. q̇_d, q̈_d are
exact derivatives by forward-mode autodiff (`jax.jvp`) of the closed form
t ↦ q_d(t).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.core.control import Reference
from mmjax.domain.choices import PathKind


@dataclasses.dataclass(frozen=True)
class PathReference:
    """Parameters of a path reference (a pytree: `path` static, the rest traced arrays).

    path: ``"line"``, ``"circle"`` or ``"figure8"`` (static: changing it recompiles).
    speed (m/s): path speed (figure8: mean speed); size (m): circle radius or
    figure-eight half-length a; heading (rad): rotation of the path about its
    start (the origin); ramp (s): start-from-rest time T of the clock τ(t).
    base_map: (n, 2), q_base,d = base_map [s, φ − φ0] (see `Model.base_map`).
    amplitude, frequency (rad/s), phase, offset: (n,), sines of the channels
    with a zero row in base_map (the arm); ignored on the base channels.
    """

    path: str
    speed: jnp.ndarray
    size: jnp.ndarray
    heading: jnp.ndarray
    ramp: jnp.ndarray
    base_map: jnp.ndarray
    amplitude: jnp.ndarray
    frequency: jnp.ndarray
    phase: jnp.ndarray
    offset: jnp.ndarray


jax.tree_util.register_dataclass(
    PathReference,
    data_fields=[f.name for f in dataclasses.fields(PathReference) if f.name != "path"],
    meta_fields=["path"],
)


def _sigma_coefficients(n_terms: int = 48, n_samples: int = 512) -> np.ndarray:
    """Cosine-Fourier coefficients c_k of √(cos² v + cos² 2v) = c0 + Σ c_k cos 2kv."""
    v = np.arange(n_samples) * np.pi / n_samples
    c = np.fft.rfft(np.sqrt(np.cos(v) ** 2 + np.cos(2 * v) ** 2)).real / n_samples
    c[1:] *= 2.0
    return c[: n_terms + 1]


_SIGMA_COEF = _sigma_coefficients()
FIGURE8_MEAN_SPEED_FACTOR = float(_SIGMA_COEF[0])  # σ̄: mean |p'(u)| / a
FIGURE8_PERIMETER = 2 * math.pi * FIGURE8_MEAN_SPEED_FACTOR  # per unit a


_SIGMA_SINE = tuple(float(c / (2 * k)) for k, c in enumerate(_SIGMA_COEF) if k)


def _speed_factor(u):
    """|p'(u)| / a = √(cos² u + cos² 2u) for the Gerono lemniscate (> 0.66 everywhere)."""
    return jnp.sqrt(jnp.cos(u) ** 2 + jnp.cos(2 * u) ** 2)


@jax.custom_jvp
def _sigma(u):
    """σ(u) = ∫₀ᵘ √(cos² v + cos² 2v) dv = c0 u + Σ_k c_k/(2k) sin 2ku (Gerono arc length per a).

    Its derivative is the exact integrand (custom JVP), so the wheel rates from ṡ
    match |ṗ| to rounding and only s itself carries the (< 1e-15) truncation
    error; it also keeps the higher derivatives cheap (no series in them).
    """
    b = jnp.asarray(_SIGMA_SINE, u.dtype)
    k2 = jnp.arange(2, 2 * len(_SIGMA_SINE) + 1, 2, dtype=u.dtype)
    return _SIGMA_COEF[0] * u + jnp.dot(b, jnp.sin(k2 * u))


@_sigma.defjvp
def _sigma_jvp(primals, tangents):
    (u,), (du,) = primals, tangents
    return _sigma(u), _speed_factor(u) * du


# geometry in the path frame: (speed, size, τ) -> (x, y, s, φ); φ0 = φ at τ = 0


def _line(v, size, tau):
    z = jnp.zeros_like(tau)
    return v * tau, z, v * tau, z


def _circle(v, R, tau):
    w = v / R
    return R * jnp.sin(w * tau), R * (1 - jnp.cos(w * tau)), v * tau, w * tau


def _figure8(v, a, tau):
    u = v / (a * FIGURE8_MEAN_SPEED_FACTOR) * tau
    dx, dy = jnp.cos(u), jnp.cos(2 * u)  # direction of p'(u)
    phi = jnp.where(dx >= 0, jnp.arctan2(dy, dx), jnp.arctan2(-dy, -dx) - math.pi)
    return a * jnp.sin(u), 0.5 * a * jnp.sin(2 * u), a * _sigma(u), phi


GEOMETRY: dict[PathKind, tuple[Callable, float]] = {
    PathKind.LINE: (_line, 0.0),
    PathKind.CIRCLE: (_circle, 0.0),
    PathKind.FIGURE8: (_figure8, math.pi / 4),
}


def clock(ramp, t):
    """τ(t): t/2 − (T/2π) sin(πt/T) for t < T = ramp, t − T/2 after (T = 0: τ = t)."""
    T = jnp.where(ramp > 0, ramp, 1.0)
    ramping = t < ramp
    return jnp.where(ramping, 0.5 * t - T / (2 * math.pi) * jnp.sin(math.pi * t / T), t - 0.5 * ramp)


def desired(rp: PathReference, t):
    """(q_d (n,), pose_d (3,) = [x_d, y_d, φ_d]) at time t (s)."""
    geometry, phi0 = GEOMETRY[rp.path]
    tau = clock(rp.ramp, t)
    x, y, s, phi = geometry(rp.speed, rp.size, tau)
    ch, sh = jnp.cos(rp.heading), jnp.sin(rp.heading)
    pose = jnp.stack([ch * x - sh * y, sh * x + ch * y, phi + rp.heading])
    base = rp.base_map @ jnp.stack([s, phi - phi0])
    driven = jnp.any(rp.base_map != 0, axis=1)
    arm = rp.offset + rp.amplitude * jnp.sin(rp.frequency * tau + rp.phase)
    return base + jnp.where(driven, 0.0, arm), pose


def path_reference(rp: PathReference, t) -> Reference:
    """`Reference` (q_d, q̇_d, q̈_d, pose_d) of a path reference at time t (s)."""
    t = jnp.asarray(t, jnp.result_type(t, rp.speed, float))
    one = jnp.ones_like(t)

    def first(tt):
        return jax.jvp(lambda u: desired(rp, u), (tt,), (one,))

    ((q, pose), (qd, _)), ((_, _), (qdd, _)) = jax.jvp(first, (t,), (one,))
    return Reference(q, qd, qdd, pose)


def start_pose(rp: PathReference):
    """The desired pose at t = 0, (3,): where a robot following the path starts."""
    return desired(rp, jnp.zeros((), jnp.result_type(rp.speed, float)))[1]
