"""The run spec: everything a run needs, resolved once from a validated config.

`RunSpec.from_config(cfg)` looks the model up once and resolves the step
counts, the structural choices (as enums) and every gain, with the observer
gain L0 from the bandwidth (`observer_gain`). The engine's objects come from
it: `system()` (static structure), `scenario()` (the nominal traced
scenario) and `gains` (traced). `stability_margin` is the one margin of
h (c1 + k) > 1/4 (`mmjax.domain.stability`) that sweeps and reports use.

`validate(raw)` is config validation against the registered models, and
`resolve_config(config)` accepts what the Python API accepts: a dict (raw or
already validated), a TOML path, or None for the paper's scenario.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mmjax import config as config_lib
from mmjax.core.disturbance import Disturbance
from mmjax.core.gains import Gains
from mmjax.core.models import MODELS, Model, get_model
from mmjax.core.path import PathReference, start_pose
from mmjax.core.reference import SineReference
from mmjax.core.rollout import Plant, Scenario, System
from mmjax.domain.choices import ObserverKind, ReferenceKind, Switching, TimingMode
from mmjax.domain.stability import stability_margin


def validate(raw: Mapping | None = None) -> dict:
    """Validate a raw config against the registered models (`mmjax.config.validate`)."""
    return config_lib.validate(raw, MODELS)


def resolve_config(cfg: Mapping | str | os.PathLike | None = None,
                   overrides: config_lib.Overrides | None = None) -> dict:  # fmt: skip
    """A validated config from a dict (raw or validated), a TOML path (or a ready config's name, see
    `mmjax.config.ready`) or None (the paper's scenario).

    overrides: ``section.key=value`` strings (as ``--set``) or a dict {"section.key": value}, applied
    before validation.
    """
    if cfg is None:
        raw: Mapping = {}
    elif isinstance(cfg, (str, os.PathLike)):
        raw = config_lib.load_config(config_lib.config_path(cfg))  # a file, or a ready config's name
    elif isinstance(cfg, Mapping):
        raw = cfg
    else:
        raise config_lib.ConfigError(f"config: expected a dict, a TOML path or None, got {type(cfg).__name__}")
    return validate(config_lib.apply_overrides(raw, overrides))


def _vec(x) -> jnp.ndarray:
    return jnp.asarray(x, jnp.float64)


@dataclasses.dataclass(frozen=True, eq=False)
class RunSpec:
    """A validated config resolved for the engine.

    model: the `Model` named by ``model.name``; nominal: the controller's
    parameters (the model's nominal ones with ``model.params`` overrides).
    dt (s), n_steps, transient_steps: step size and counts (horizon = n_steps·dt).
    gains: traced `Gains` (each (n,), float64), L0 resolved.
    variants: the observer variants of a Monte Carlo run (``mc.observers``).
    """

    config: dict
    model: Model
    nominal: Any
    dt: float
    n_steps: int
    transient_steps: int
    record_every: int
    control_every: int
    switching: Switching
    observer: ObserverKind
    mode: TimingMode
    reference: ReferenceKind
    variants: tuple[ObserverKind, ...]
    friction: bool
    dtype: str
    gains: Gains

    @classmethod
    def from_config(cls, cfg: Mapping) -> RunSpec:
        """From a validated config (see `validate`)."""
        model = get_model(cfg["model"]["name"])
        sim = cfg["simulation"]
        unc = cfg.get("uncertainty") or {}
        nominal = dataclasses.replace(model.nominal, **cfg["model"]["params"])
        dt = sim["dt"]
        spec = cls(
            config=dict(cfg),
            model=model,
            nominal=nominal,
            dt=dt,
            n_steps=config_lib.step_count(sim["horizon"], dt, "simulation.horizon"),
            transient_steps=config_lib.window_steps(sim["transient"], dt),
            record_every=cfg["output"]["record_every"],
            control_every=sim["control_period"],
            switching=Switching(cfg["controller"]["switching"]),
            observer=ObserverKind(cfg["observer"]["kind"]),
            mode=TimingMode(sim["mode"]),
            reference=ReferenceKind(cfg["reference"]["kind"]),
            variants=tuple(ObserverKind(v) for v in cfg["mc"]["observers"]),
            friction="viscous" in unc or "coulomb" in unc,
            dtype=sim["dtype"],
            gains=None,
        )
        c, o = cfg["controller"], cfg["observer"]
        L0 = _vec(o["L0"]) if o["L0"] is not None else spec.observer_gain(o["bandwidth"])
        gains = Gains(_vec(c["c1"]), _vec(c["k"]), _vec(c["h"]), _vec(c["eta"]), _vec(c["phi"]), L0)
        object.__setattr__(spec, "gains", gains)
        return spec

    @property
    def horizon(self) -> float:
        return self.n_steps * self.dt

    @property
    def name(self) -> str:
        return self.config["run"]["name"]

    @property
    def seed(self) -> int:
        return self.config["run"]["seed"]

    def observer_gain(self, bandwidth) -> jnp.ndarray:
        """L0 = bandwidth · diag(M̂(q0)) (n,): observer bandwidth (rad/s) on every channel."""
        q0 = _vec(self.config["initial"]["q"])
        return bandwidth * jnp.diag(self.model.mass_matrix(self.nominal, q0))

    @property
    def stability_margin(self) -> np.ndarray:
        """h (c1 + k) − 1/4 per channel (n,) of the configured gains."""
        g = self.gains
        return np.asarray(stability_margin(g.c1, g.k, g.h))

    def system(
        self,
        observer: str | None = None,
        switching: str | None = None,
        horizon: float | None = None,
        transient: float | None = None,
    ) -> System:
        """Static structure; observer, switching law, horizon and transient (s) override the configured ones."""
        sim = self.config["simulation"]
        n_steps = self.n_steps if horizon is None else config_lib.step_count(horizon, self.dt, "horizon")
        transient_steps = self.transient_steps if transient is None else config_lib.window_steps(transient, self.dt)
        return System(
            model=self.model,
            switching=Switching(switching or self.switching),
            observer=ObserverKind(observer or self.observer),
            reference=self.reference,
            mode=self.mode,
            dt=self.dt,
            n_steps=n_steps,
            control_every=self.control_every,
            transient_steps=transient_steps,
            settle_tol=sim["settle_tol"],
            q_bound=sim["q_bound"],
            qd_bound=sim["qd_bound"],
            friction=self.friction,
            dtype=self.dtype,
        )

    def reference_params(self):
        """The reference's parameter pytree (`SineReference`, or `PathReference` for kind = "path")."""
        r = self.config["reference"]
        sines = [_vec(r[k]) for k in ("amplitude", "frequency", "phase", "offset")]
        if self.reference == ReferenceKind.PATH:
            return PathReference(
                r["path"], _vec(r["speed"]), _vec(r["size"]), _vec(r["heading"]), _vec(r["ramp"]),
                _vec(self.model.base_map(self.nominal)), *sines,
            )  # fmt: skip
        return SineReference(*sines)

    def initial_pose(self, reference) -> jnp.ndarray:
        """(n_pose,): ``initial.pose`` if given, else where a path starts, else the model's initial pose."""
        if self.config["initial"]["pose"] is not None:
            return _vec(self.config["initial"]["pose"])
        if isinstance(reference, PathReference):
            return start_pose(reference)
        return _vec(self.model.initial_pose).reshape(self.model.n_pose)

    def disturbance(self) -> Disturbance:
        """The configured ``[disturbance]``: bias + one sine per channel."""
        d = self.config["disturbance"]
        n = self.model.n
        col = lambda k: _vec(d[k]).reshape(n, 1)  # noqa: E731
        return Disturbance(
            bias=_vec(d["bias"]),
            sine_amplitude=col("sine_amplitude"),
            sine_frequency=col("sine_frequency"),
            sine_phase=col("sine_phase"),
            step_time=jnp.zeros((n, 0)),
            step_height=jnp.zeros((n, 0)),
        )

    def scenario(self) -> Scenario:
        """The nominal scenario: true plant = nominal model, no friction, the configured disturbance."""
        zeros = jnp.zeros((self.model.n,), jnp.float64)
        plant = Plant(
            params=self.nominal,
            viscous=zeros,
            coulomb=zeros,
            disturbance=self.disturbance(),
            tau_max=_vec(self.config["simulation"]["tau_max"]),
            q_noise=zeros,
            qd_noise=zeros,
        )
        reference = self.reference_params()
        return Scenario(
            plant=plant,
            nominal=self.nominal,
            reference=reference,
            q0=_vec(self.config["initial"]["q"]),
            qd0=_vec(self.config["initial"]["qd"]),
            pose0=self.initial_pose(reference),
            noise_key=jax.random.key_data(jax.random.key(self.seed)),
        )
