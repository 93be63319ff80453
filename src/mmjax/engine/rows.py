"""The Monte Carlo row functions: one row (a sample) drawn, rolled out, its metrics and draws kept; rows
vmapped into one call and split over the local devices. And one row again with its trajectories
recorded (`recorded_rollout`): the nominal run of ``simulate``, a replayed sample, the worst case.

A row function is ``f(samples (B,), seeds, gains, scales) -> (metrics, draws)``, each output a
dict of (B, ...) arrays; `MC_AXES` says which arguments are per row. Every device runs the same
program of its share of the rows whatever the device count (`sharded_jit`), so a sample's result
is bitwise the same on 1, 2 or 16 devices.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np

from mmjax.core.rollout import rollout
from mmjax.engine.sampling import UncertaintyScales, sampler
from mmjax.engine.spec import RunSpec


def recorded_rollout(spec: RunSpec, variant: str, scenario_of: Callable = lambda s: s):
    """jitted ``(x, params) -> RolloutResult`` with the trajectories recorded every ``output.record_every``
    steps: `variant`'s closed loop on the scenario ``scenario_of(x)`` (x: a `Scenario` by default, or
    e.g. a sample index or a box point that `scenario_of` turns into one, inside the program)."""
    system = spec.system(variant=variant)
    return jax.jit(lambda x, params: rollout(system, scenario_of(x), params, record_every=spec.record_every))


# vmap axes of a row function's arguments (samples, seeds, gains, scales): a Monte Carlo
# run has per-row samples and shares the seed, gains and scales
MC_AXES = (0, None, None, None)


def row_function(spec: RunSpec, variant: str, in_axes=MC_AXES, on_trace: Callable[[], None] | None = None):
    """Sharded, jitted ``f(samples, seeds, gains, scales) -> (metrics, draws)``, vmapped over rows
    (`row_program`, jitted by `sharded_jit`)."""
    return sharded_jit(*row_program(spec, variant, in_axes, on_trace))


def row_program(spec: RunSpec, variant: str, in_axes=MC_AXES, on_trace: Callable[[], None] | None = None):
    """``(f, in_axes)``: the row function ``f(samples, seeds, gains, scales) -> (metrics, draws)``, not jitted.

    Row r draws sample ``samples[r]`` from ``fold_in(key(seeds[r]), samples[r])`` with the
    uncertainty scaled by ``scales[r]`` and runs it with ``gains[r]`` under observer `variant`.
    `in_axes` says which arguments are per row (0) and which are shared (None), leaf by leaf:
    what all rows share stays unbatched, so XLA computes it once per step for the whole chunk.
    `on_trace` runs each time JAX traces the function (a Python side effect: trace time only).
    """
    system = spec.system(variant=variant)

    def one(sample, seed, gains, scales):
        scenario, draws = sampler(spec, scales, seed)(sample)
        return rollout(system, scenario, gains).metrics, draws

    def run(samples, seeds, gains, scales):
        if on_trace is not None:
            on_trace()
        return jax.vmap(one, in_axes=in_axes)(samples, seeds, gains, scales)

    return run, in_axes


def mc_arguments(spec: RunSpec, samples: np.ndarray, gains=None, variant: str | None = None) -> tuple:
    """Arguments of a Monte Carlo row function for sample indices `samples` (B,): law parameters `gains`,
    else those of `variant`, else the configured ones."""
    if gains is None:
        gains = spec.params if variant is None else spec.variant(variant).params
    return (jax.numpy.asarray(samples, jax.numpy.int32), np.int64(spec.seed), gains, UncertaintyScales())


def sharded_jit(fn: Callable, in_axes) -> Callable:
    """`jax.jit` with the row axis (in_axes 0) split over the local devices, shared (None) leaves replicated."""
    return jax.jit(fn, **row_shardings(in_axes))


def row_shardings(in_axes) -> dict:
    """``{in_shardings, out_shardings}`` of a row function on the local devices (`in_axes` a tree prefix of
    its arguments: rows split over the devices where 0, replicated where None); {} on one device."""
    devices = jax.local_devices()
    if len(devices) == 1:
        return {}
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.array(devices), ("row",))
    by_row, shared = NamedSharding(mesh, PartitionSpec("row")), NamedSharding(mesh, PartitionSpec())
    shardings = jax.tree.map(lambda a: shared if a is None else by_row, in_axes, is_leaf=lambda a: a is None)
    return {"in_shardings": shardings, "out_shardings": by_row}
