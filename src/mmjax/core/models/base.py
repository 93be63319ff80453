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
import keyword
import numbers
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.core.fastmath import sincos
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
        angles: coordinates of q that the dynamics use only through their sin and cos,
            with ``trig_terms_fn(p, trig, q, qd) -> (M, C q̇, G)`` taking those as
            ``trig = ((sin q_i, cos q_i) for i in angles)``. The engine then computes them
            once per RK4 step and gets the stages' by angle addition
            (`mmjax.core.fastmath.sincos_shift`); must equal `terms` at ``trig(q)``.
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
    angles: tuple[int, ...] = ()
    trig_terms_fn: Callable | None = None
    config_defaults: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        """Make `nominal` a parameter pytree (see `parameters`); fill the default channel names ("q1".."qn"),
        units ("SI"), pose names ("pose1"..) and initial pose (zeros); refuse metadata that does not fit n
        with a ValueError naming the field."""
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Model.name: expected a non-empty string, got {self.name!r}")

        def field(attr: str) -> str:
            return f"model {self.name}: Model.{attr}"

        n = _count(field("n"), self.n, minimum=1)
        n_pose = _count(field("n_pose"), self.n_pose, minimum=0)
        object.__setattr__(self, "n", n)
        object.__setattr__(self, "n_pose", n_pose)
        object.__setattr__(self, "nominal", parameters(self.name, self.nominal))
        for name in ("mass_matrix", "coriolis_force", "gravity", "pose_rate"):
            if not callable(getattr(self, name)):
                raise ValueError(f"{field(name)} must be a function, got {getattr(self, name)!r}")
        for name in ("kinetic_energy", "potential_energy", "with_payload", "base_map", "terms_fn", "trig_terms_fn"):
            if getattr(self, name) is not None and not callable(getattr(self, name)):
                raise ValueError(f"{field(name)} must be a function or None, got {getattr(self, name)!r}")
        names = {
            "channels": tuple(f"q{i + 1}" for i in range(n)),
            "units": ("SI",) * n,
            "torque_units": ("SI",) * n,
            "pose_names": tuple(f"pose{i + 1}" for i in range(n_pose)),
        }
        for name, default in names.items():
            value = _tuple(field(name), getattr(self, name)) or default
            if len(value) != len(default) or not all(isinstance(x, str) and x for x in value):
                raise ValueError(f"{field(name)} must be {len(default)} non-empty strings, got {getattr(self, name)!r}")
            if name in ("channels", "pose_names") and len(set(value)) != len(value):
                raise ValueError(f"{field(name)} must be distinct, got {value!r}")
            object.__setattr__(self, name, value)
        pose = _tuple(field("initial_pose"), self.initial_pose) or (0.0,) * n_pose
        if len(pose) != n_pose or not all(_is_number(x) and np.ndim(x) == 0 for x in pose):
            raise ValueError(f"{field('initial_pose')} must be n_pose = {n_pose} numbers, got {self.initial_pose!r}")
        object.__setattr__(self, "initial_pose", tuple(float(x) for x in pose))
        angles = _tuple(field("angles"), self.angles)
        if any(isinstance(i, bool) or not isinstance(i, numbers.Integral) or not 0 <= i < n for i in angles) or (
            angles and self.trig_terms_fn is None
        ):
            raise ValueError(f"{field('angles')} must be indices in [0, {n}) with a trig_terms_fn, got {self.angles!r}")
        object.__setattr__(self, "angles", tuple(int(i) for i in angles))

    def trig(self, q) -> tuple:
        """((sin q_i, cos q_i) for i in `angles`) for q (n,) (or an `SVec`)."""
        return tuple(sincos(q[i]) for i in self.angles)

    def terms(self, p, q, qd, trig=None):
        """(M, C q̇, G) together; ``terms_fn`` lets a closed form share work (trigonometry) among them.

        trig: the sin/cos of the `angles` of q (see `trig`), when the caller has them.
        """
        if self.trig_terms_fn is not None:
            return self.trig_terms_fn(p, self.trig(q) if trig is None else trig, q, qd)
        if self.terms_fn is not None:
            return self.terms_fn(p, q, qd)
        return self.mass_matrix(p, q), self.coriolis_force(p, q, qd), self.gravity(p, q)

    def forward_dynamics(self, p, q, qd, force, trig=None):
        """q̈ = M(q)⁻¹ (force − C q̇ − G), force = τ + d (all generalized); an `SVec` force gives an SVec."""
        M, h, G = self.terms(p, q, qd, trig)
        return spd_solve(M, force - h - G)

    def energy(self, p, q, qd):
        """Total mechanical energy T + V (J)."""
        return self.kinetic_energy(p, q, qd) + self.potential_energy(p, q)

    def param_names(self) -> tuple[str, ...]:
        """The names of the parameters (the fields of `nominal` a config may set: ``model.params.<name>``)."""
        return tuple(f.name for f in dataclasses.fields(self.nominal) if f.init)

    # Equality and hash are identity (eq=False): a Model is static structure in jitted functions and compile
    # caches, so two different models must never compare equal, even under the same name and size (e.g. one
    # registered with replace=True over another).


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
    """The nominal parameters of model `name` as a parameter pytree (every field a traced leaf).

    - a dict of numbers: a new frozen dataclass ``<name>_params`` with one float field per key;
    - a dataclass instance: itself; a plain dataclass (not yet a pytree) has its class registered as a
      pytree (its ``init`` fields become leaves), so `jax.grad` and `jax.vmap` see through it.

    Raises:
        ValueError: anything else, parameter names that are not identifiers, values that are not numbers.
    """
    if dataclasses.is_dataclass(values) and not isinstance(values, type):
        leaves = jax.tree_util.tree_leaves(values)
        if len(leaves) == 1 and leaves[0] is values:  # not a pytree yet: a plain dataclass
            cls = type(values)
            fields = [f.name for f in dataclasses.fields(cls) if f.init]
            jax.tree_util.register_dataclass(cls, data_fields=fields, meta_fields=[])
            leaves = jax.tree_util.tree_leaves(values)
        bad = [x for x in leaves if not _is_number(x)]
        if bad:
            raise ValueError(
                f"model {name}: Model.nominal: every parameter must be a number or a numeric array, "
                f"got {bad[0]!r} in {values!r}"
            )
        return values
    if not isinstance(values, Mapping) or not values:
        what = f"the class {values.__name__} (pass an instance)" if isinstance(values, type) else repr(values)
        raise ValueError(
            f"model {name}: Model.nominal must be a non-empty dict of numbers or a dataclass instance, got {what}"
        )
    for k, v in values.items():
        if not (isinstance(k, str) and k.isidentifier() and not keyword.iskeyword(k)):
            raise ValueError(f"model {name}: Model.nominal: parameter names must be identifiers, got {k!r}")
        if not (_is_number(v) and np.ndim(v) == 0):
            raise ValueError(f"model {name}: Model.nominal: parameter {k!r} must be a number, got {v!r}")
    cls = dataclasses.make_dataclass(
        f"{name}_params", [(k, float, dataclasses.field(default=float(v))) for k, v in values.items()], frozen=True
    )
    jax.tree_util.register_dataclass(cls, data_fields=list(values), meta_fields=[])
    return cls()


def _is_number(x) -> bool:
    """A real number or a real numeric array (a bool or a string is not)."""
    if not isinstance(x, numbers.Real | np.ndarray | jax.Array):
        return False
    dtype = np.dtype(getattr(x, "dtype", type(x)))
    return np.issubdtype(dtype, np.integer) or np.issubdtype(dtype, np.floating)


def _count(field: str, value, minimum: int) -> int:
    """An integer >= minimum (numpy integers accepted, bools refused)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{field} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _tuple(field: str, value) -> tuple:
    """`value` as a tuple; a string or a non-sequence is refused (``"xy"`` is not two names)."""
    if isinstance(value, str | bytes) or not isinstance(value, Iterable):
        raise ValueError(f"{field} must be a tuple, got {value!r}")
    return tuple(value)
