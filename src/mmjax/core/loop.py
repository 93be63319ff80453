"""The closed loop's data: its static structure, one sample's traced arrays, and what the scan carries.

`System` holds the static structure (model, the control law and the observer as `mmjax.core.law`
values, timing mode, step size, horizon: hashable, changing it recompiles); `Scenario` and `Plant` hold
the traced arrays of one sample (true plant, nominal model, reference, initial state); `State` is the
plant's and the law's state, `Carry` the whole state of the time loop (`mmjax.core.stages` advances it,
`mmjax.core.rollout` scans it).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax.numpy as jnp

from mmjax.core.disturbance import Disturbance
from mmjax.core.implementation import IDEAL, Implementation, ImplementationParams, ImplementationState
from mmjax.core.law import Controller, Observer
from mmjax.core.metrics import Accumulator
from mmjax.core.models.base import Model
from mmjax.core.monitor import Monitor
from mmjax.core.pytree import pytree_dataclass
from mmjax.core.svec import SVec
from mmjax.domain.choices import ReferenceKind, TimingMode


@dataclasses.dataclass(frozen=True)
class System:
    """Static structure of a closed loop (hashable; changing it recompiles).

    model, controller, observer: the plant's model and the law (`mmjax.core.law` values; no default:
        the paper's are `mmjax.core.control.SMC` and `mmjax.core.observer.NDO`).
    dt (s), n_steps: integration step and number of steps (horizon = n_steps·dt).
    control_every: controller period in plant steps (``sampled`` mode).
    transient_steps: steps excluded from the "late" metrics.
    settle_tol: tolerance on |z1| for the settling time (units of q).
    q_bound, qd_bound: a sample leaving |q| ≤ q_bound or |q̇| ≤ qd_bound is `diverged`.
    friction: whether the plant has joint friction (`Plant.viscous`, `Plant.coulomb`);
        False skips its terms (they are then ignored, not evaluated as zeros).
    friction_speed: velocity scale (units of q̇) of the smooth Coulomb friction tanh(q̇/v).
    implementation: the sensors, delays and actuators of a ``sampled`` loop (`IDEAL`: none; values
        in `Plant.implementation`).
    monitor: the online STL monitor of a requirement (`mmjax.core.monitor`): the rollout then also yields the
        metric ``robustness``; None: none (the program of a rollout without one).
    angle_addition: the RK4 stages get the sin/cos of the model's angles (`Model.angles`) from
        the step's start by angle addition (`mmjax.core.fastmath.sincos_shift`); False evaluates
        them at every stage (the reference the tests compare with).
    """

    model: Model
    controller: Controller
    observer: Observer
    reference: ReferenceKind = ReferenceKind.SINE
    mode: TimingMode = TimingMode.CONTINUOUS
    dt: float = 1e-3
    n_steps: int = 10_000
    control_every: int = 1
    transient_steps: int = 5_000
    settle_tol: float = 1e-3
    q_bound: float = 1e3
    qd_bound: float = 1e4
    friction: bool = True
    friction_speed: float = 1e-2
    implementation: Implementation = IDEAL
    angle_addition: bool = True
    dtype: str = "float64"
    monitor: Monitor | None = None

    @property
    def horizon(self) -> float:
        return self.n_steps * self.dt


@pytree_dataclass
class Plant:
    """The true plant of one sample, unknown to the controller.

    params: model parameters (payload included); viscous, coulomb: joint
    friction (n,); disturbance: external d(t); tau_max: actuator limits (n,),
    +inf for none; q_noise, qd_noise: white sensor-noise std (n,); implementation: the values of
    the implementation effects (`ImplementationParams`; read only where `System.implementation` has them).
    """

    params: Any
    viscous: jnp.ndarray
    coulomb: jnp.ndarray
    disturbance: Disturbance
    tau_max: jnp.ndarray
    q_noise: jnp.ndarray
    qd_noise: jnp.ndarray
    implementation: ImplementationParams = None


@pytree_dataclass
class Scenario:
    """One sample: true plant, controller's nominal parameters, reference, initial state.

    q0, qd0: (n,); pose0: (n_pose,); noise_key: raw PRNG key data (uint32, (2,)).
    """

    plant: Plant
    nominal: Any
    reference: Any
    q0: jnp.ndarray
    qd0: jnp.ndarray
    pose0: jnp.ndarray
    noise_key: jnp.ndarray


class State(NamedTuple):
    """q, q̇ (n,), pose (n_pose,), observer state ξ, controller state x; `SVec`s inside the scan,
    arrays outside."""

    q: Any
    qd: Any
    pose: Any
    xi: Any
    xc: Any = ()


class Carry(NamedTuple):
    state: State
    tau_hold: SVec  # zero-order-hold τ (sampled mode)
    d_hat_hold: SVec
    acc: Accumulator
    alive: jnp.ndarray  # bool (): not yet diverged
    impl: ImplementationState = ImplementationState()  # sampled mode: the command and the implementation
    monitor: Any = ()  # the STL monitor's state (`System.monitor`; none: no leaves)
