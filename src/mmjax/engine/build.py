"""From a validated config to the engine's objects: `System`, nominal `Scenario`, `Gains`."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from mmjax.core.disturbance import Disturbance
from mmjax.core.gains import Gains
from mmjax.core.models import get_model
from mmjax.core.path import PathReference, start_pose
from mmjax.core.reference import SineReference
from mmjax.core.rollout import Plant, Scenario, System


def build_system(cfg: dict, observer: str | None = None, switching: str | None = None) -> System:
    """Static structure from the config; `observer`/`switching` override the configured ones.

    Joint friction is part of the structure only when the uncertainty section
    samples it (the nominal plant has none).
    """
    sim = cfg["simulation"]
    unc = cfg.get("uncertainty") or {}
    n_steps = round(sim["horizon"] / sim["dt"])
    return System(
        model=get_model(cfg["model"]["name"]),
        switching=switching or cfg["controller"]["switching"],
        observer=observer or cfg["observer"]["kind"],
        reference=cfg["reference"]["kind"],
        mode=sim["mode"],
        dt=sim["dt"],
        n_steps=n_steps,
        control_every=sim["control_period"],
        transient_steps=round(sim["transient"] / sim["dt"]),
        settle_tol=sim["settle_tol"],
        q_bound=sim["q_bound"],
        qd_bound=sim["qd_bound"],
        friction="viscous" in unc or "coulomb" in unc,
        dtype=sim["dtype"],
    )


def nominal_params(cfg: dict):
    """The controller's model parameters: the model's nominal ones with config overrides."""
    model = get_model(cfg["model"]["name"])
    return dataclasses.replace(model.nominal, **cfg["model"]["params"])


def build_gains(cfg: dict) -> Gains:
    """Gains (each (n,), float64); L0 = bandwidth · diag(M̂(q0)) unless given."""
    c, o = cfg["controller"], cfg["observer"]
    if o["L0"] is not None:
        L0 = jnp.asarray(o["L0"], jnp.float64)
    else:
        model = get_model(cfg["model"]["name"])
        q0 = jnp.asarray(cfg["initial"]["q"], jnp.float64)
        L0 = o["bandwidth"] * jnp.diag(model.mass_matrix(nominal_params(cfg), q0))
    vec = lambda v: jnp.asarray(v, jnp.float64)  # noqa: E731
    return Gains(vec(c["c1"]), vec(c["k"]), vec(c["h"]), vec(c["eta"]), vec(c["phi"]), L0)


def build_reference(cfg: dict):
    """The reference's parameter pytree (`SineReference` or, for kind = "path", `PathReference`)."""
    r = cfg["reference"]
    sines = [jnp.asarray(r[k], jnp.float64) for k in ("amplitude", "frequency", "phase", "offset")]
    if r["kind"] == "path":
        model = get_model(cfg["model"]["name"])
        scalar = lambda k: jnp.asarray(r[k], jnp.float64)  # noqa: E731
        return PathReference(
            r["path"], scalar("speed"), scalar("size"), scalar("heading"), scalar("ramp"),
            jnp.asarray(model.base_map(nominal_params(cfg)), jnp.float64), *sines,
        )  # fmt: skip
    return SineReference(*sines)


def initial_pose(cfg: dict, reference) -> jnp.ndarray:
    """(n_pose,): ``initial.pose`` if given, else where the reference starts (a path), else
    the model's initial pose."""
    model = get_model(cfg["model"]["name"])
    if cfg["initial"]["pose"] is not None:
        return jnp.asarray(cfg["initial"]["pose"], jnp.float64)
    if isinstance(reference, PathReference):
        return start_pose(reference)
    return jnp.asarray(model.initial_pose, jnp.float64).reshape(model.n_pose)


def build_disturbance(cfg: dict) -> Disturbance:
    d = cfg["disturbance"]
    n = len(d["bias"])
    col = lambda k: jnp.asarray(d[k], jnp.float64).reshape(n, 1)  # noqa: E731
    return Disturbance(
        bias=jnp.asarray(d["bias"], jnp.float64),
        sine_amplitude=col("sine_amplitude"),
        sine_frequency=col("sine_frequency"),
        sine_phase=col("sine_phase"),
        step_time=jnp.zeros((n, 0)),
        step_height=jnp.zeros((n, 0)),
    )


def build_scenario(cfg: dict) -> Scenario:
    """The nominal scenario: true plant = nominal model, no friction, the configured disturbance."""
    model = get_model(cfg["model"]["name"])
    n = model.n
    p = nominal_params(cfg)
    zeros = jnp.zeros((n,), jnp.float64)
    plant = Plant(
        params=p,
        viscous=zeros,
        coulomb=zeros,
        disturbance=build_disturbance(cfg),
        tau_max=jnp.asarray(cfg["simulation"]["tau_max"], jnp.float64),
        q_noise=zeros,
        qd_noise=zeros,
    )
    reference = build_reference(cfg)
    return Scenario(
        plant=plant,
        nominal=p,
        reference=reference,
        q0=jnp.asarray(cfg["initial"]["q"], jnp.float64),
        qd0=jnp.asarray(cfg["initial"]["qd"], jnp.float64),
        pose0=initial_pose(cfg, reference),
        noise_key=jax.random.key_data(jax.random.key(cfg["run"]["seed"])),
    )
