"""The model interface: a fully actuated n-DOF mechanical system.

    M(q) q̈ + C(q, q̇) q̇ + G(q) = τ + d(t)

A `Model` is static structure (hashable, never traced) holding pure functions
of a parameter pytree `p` and arrays:

- ``mass_matrix(p, q) -> (n, n)``          M(q), symmetric positive definite
- ``coriolis_force(p, q, qd) -> (n,)``     C(q, q̇) q̇
- ``gravity(p, q) -> (n,)``                G(q)

A model may carry extra kinematic states (`n_pose`, e.g. the pose (x, y, φ)
of a nonholonomic base) that do not enter M, C, G but are integrated beside
q and q̇ with ``pose_rate(p, q, qd, pose) -> (n_pose,)``. The engine treats
every model alike; ``n_pose = 0`` means there is none. A pose starts with the
base's planar position (x, y) (m); the base position error metrics use those
entries.

A model with a mobile base may say how its coordinates follow a base path
with ``base_map(p) -> (n, 2)``: q̇ = base_map(p) [v, ω] for a base moving at
forward speed v (m/s) and yaw rate ω (rad/s), zero rows for the channels the
base does not drive (e.g. the arm). The ``path`` reference uses it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp

from mmjax.core.linalg import spd_solve

Params = Any


def _no_pose_rate(p, q, qd, pose):
    return jnp.zeros((0,), dtype=q.dtype)


@dataclasses.dataclass(frozen=True, eq=False)
class Model:
    """A mechanical model: its name, size, nominal parameters and dynamics.

    Attributes:
        name: registry name (``"cart2link"``).
        n: degrees of freedom = number of inputs.
        nominal: nominal parameter pytree (SI units).
        mass_matrix, coriolis_force, gravity: see module docstring.
        kinetic_energy(p, q, qd), potential_energy(p, q): J, for checks.
        with_payload(p, mass): parameters with a point mass (kg) at the
            end effector, or None when the model has no end effector.
        channels: names of the n channels; units: their units.
        n_pose, pose_rate, pose_names: extra kinematic states (see above).
        base_map: base path -> coordinates (see above), or None.
        terms_fn: optional ``(p, q, qd) -> (M, C q̇, G)`` computing all three at
            once (the fast path shares trigonometry); must equal the three functions.
        config_defaults: section -> key -> default that differs from the
            global config defaults for this model (e.g. its default reference).
    """

    name: str
    n: int
    nominal: Params
    mass_matrix: Callable
    coriolis_force: Callable
    gravity: Callable
    kinetic_energy: Callable | None = None
    potential_energy: Callable | None = None
    with_payload: Callable | None = None
    channels: tuple[str, ...] = ()
    units: tuple[str, ...] = ()
    torque_units: tuple[str, ...] = ()
    n_pose: int = 0
    pose_rate: Callable = _no_pose_rate
    pose_names: tuple[str, ...] = ()
    initial_pose: tuple[float, ...] = ()
    base_map: Callable | None = None
    terms_fn: Callable | None = None
    config_defaults: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        """Fill default channel names ("q1".."qn") and units ("SI"); refuse metadata that does not fit n."""
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Model.name: expected a non-empty string, got {self.name!r}")
        if not isinstance(self.n, int) or self.n < 1:
            raise ValueError(f"model {self.name}: Model.n must be a positive integer, got {self.n!r}")
        if not dataclasses.is_dataclass(self.nominal):
            raise ValueError(f"model {self.name}: Model.nominal must be a parameter dataclass (see `parameters`), "
                             f"got {type(self.nominal).__name__}")  # fmt: skip
        defaults = {"channels": tuple(f"q{i + 1}" for i in range(self.n)), "units": ("SI",) * self.n,
                    "torque_units": ("SI",) * self.n}  # fmt: skip
        for name, default in defaults.items():
            value = tuple(getattr(self, name)) or default
            if len(value) != self.n or not all(isinstance(x, str) and x for x in value):
                raise ValueError(f"model {self.name}: Model.{name} must be {self.n} non-empty strings (one per "
                                 f"channel), got {getattr(self, name)!r}")  # fmt: skip
            object.__setattr__(self, name, value)
        if len(set(self.channels)) != self.n:
            raise ValueError(f"model {self.name}: Model.channels must be distinct, got {self.channels!r}")
        if self.n_pose and len(self.pose_names) not in (0, self.n_pose):
            raise ValueError(
                f"model {self.name}: Model.pose_names must be {self.n_pose} names, got {self.pose_names!r}"
            )

    def terms(self, p, q, qd):
        """(M, C q̇, G) together; ``terms_fn`` lets a closed form share work (trigonometry) among them."""
        if self.terms_fn is not None:
            return self.terms_fn(p, q, qd)
        return self.mass_matrix(p, q), self.coriolis_force(p, q, qd), self.gravity(p, q)

    def forward_dynamics(self, p, q, qd, force):
        """q̈ = M(q)⁻¹ (force − C q̇ − G), force = τ + d (all generalized); an `SVec` force gives an SVec."""
        M, h, G = self.terms(p, q, qd)
        return spd_solve(M, force - h - G)

    def energy(self, p, q, qd):
        """Total mechanical energy T + V (J)."""
        return self.kinetic_energy(p, q, qd) + self.potential_energy(p, q)

    def param_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(self.nominal))

    def __hash__(self):
        return hash(self.name)

    def __eq__(self, other):
        return isinstance(other, Model) and other.name == self.name and other.n == self.n


def coriolis_matrix(mass_matrix: Callable, p, q, qd):
    """C(q, q̇) from the Christoffel symbols of the first kind of M (autodiff).

    C_ij = Σ_k ½ (∂M_ij/∂q_k + ∂M_ik/∂q_j − ∂M_jk/∂q_i) q̇_k.
    With this C, Ṁ − 2C is skew-symmetric.
    """
    dM = jax.jacfwd(mass_matrix, argnums=1)(p, q)  # [i, j, k] = ∂M_ij/∂q_k
    gamma = 0.5 * (dM + jnp.swapaxes(dM, 1, 2) - jnp.transpose(dM, (2, 1, 0)))
    # gamma[i, j, k] = ½(∂_k M_ij + ∂_j M_ik − ∂_i M_jk)
    return jnp.einsum("ijk,k->ij", gamma, qd)


def parameters(name: str, values) -> Any:
    """A parameter pytree from a dict of floats (a frozen dataclass ``<name>_params``, every field a leaf),
    or `values` itself when it is already a dataclass (registered as a pytree if it is not one yet)."""
    if dataclasses.is_dataclass(values) and not isinstance(values, type):
        if jax.tree_util.tree_leaves(values) == [values]:  # a plain dataclass: make its fields traced leaves
            cls = type(values)
            jax.tree_util.register_dataclass(cls, data_fields=[f.name for f in dataclasses.fields(cls)], meta_fields=[])
        return values
    if not isinstance(values, Mapping) or not values:
        raise ValueError(f"model {name}: parameters must be a non-empty dict of numbers or a dataclass, got {values!r}")
    bad = [k for k in values if not (isinstance(k, str) and k.isidentifier())]
    if bad:
        raise ValueError(f"model {name}: parameter names must be identifiers, got {bad}")
    fields = [(k, float, dataclasses.field(default=float(v))) for k, v in values.items()]
    cls = dataclasses.make_dataclass(f"{name}_params", fields, frozen=True)
    return jax.tree_util.register_dataclass(cls, data_fields=list(values), meta_fields=[])()
