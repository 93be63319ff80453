"""Exact local sensitivities through the rollout: ∂target/∂p of each target with respect to every physical
parameter of the true plant (and the payload), at box points, in one batched forward-mode pass
(``jax.jacfwd`` under ``vmap``), with the search's smoothing of ``sign`` (as tuning,
`mmjax.core.law.gradient_law`) over the full horizon.

Points are physical box points (G, d) (`mmjax.engine.box.UncertaintyBox`); targets are
`mmjax.search.worst_case.Target` values; the jacobian is (G, targets, parameters).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mmjax.config.section_types import SensitivitySection
from mmjax.core.law import gradient_law
from mmjax.core.rollout import rollout
from mmjax.engine.box import UncertaintyBox, scenario_from_draws
from mmjax.engine.spec import RunSpec
from mmjax.search.worst_case import Target


def gradient_parameters(spec: RunSpec, box: UncertaintyBox) -> list[str]:
    """The quantities the local sensitivities are taken against: every physical parameter of the true plant
    (``param_<name>``) and the payload when the box has one."""
    return [f"param_{n}" for n in spec.model.param_names()] + (["payload"] if "payload" in box.fixed else [])


def gradient_function(spec: RunSpec, box: UncertaintyBox, targets: list[Target], section: SensitivitySection):
    """jitted ``(points (G, d)) -> (at (G, p), values (G, m), jacobian (G, m, p))``: each target and its exact
    gradient with respect to `gradient_parameters` at each box point (smoothed law, full horizon)."""
    system = spec.system(controller=gradient_law(spec.controller, section.switching), gradient=True)
    base = spec.scenario()
    names = gradient_parameters(spec, box)
    gains = spec.params

    def at(x):
        draws = box.draws(x)
        return jnp.stack(
            [
                jnp.asarray(draws.get(n, getattr(spec.nominal, n[6:]) if n.startswith("param_") else 0.0), jnp.float64)
                for n in names
            ]
        ), draws

    def f(p, draws):
        draws = {**draws, **{n: p[i] for i, n in enumerate(names)}}
        m = rollout(system, scenario_from_draws(spec, draws, base), gains).metrics  # forward mode: no checkpoints
        return jnp.stack([t.value(m) for t in targets])

    def one(x):
        p, draws = at(x)
        return p, f(p, draws), jax.jacfwd(f)(p, draws)

    return jax.jit(jax.vmap(one)), jax.jit(lambda x, p: f(p, at(x)[1]))
