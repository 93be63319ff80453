"""The uncertainty box: the ``[uncertainty]`` section as explicit coordinates, and scenarios from draws.

A Monte Carlo sample *draws* its quantities (`mmjax.engine.sampling`); the
worst-case search and the Sobol designs *choose* them. Both meet in the draws
dict (``param_m0``, ``payload``, ``multisine_amplitude`` (n, modes), ...):
`scenario_from_draws` builds the scenario a draws dict describes with the
sampler's own builder (`mmjax.engine.sampling.scenario_of_draws`).

`UncertaintyBox.of(spec)` lists the box's free coordinates, one per scalar of
every draw whose range is not a point, named like ``param_m0`` or
``multisine_amplitude[1,2]`` (the same columns `mmjax.analysis.sensitivity.draw_columns`
makes of a Monte Carlo file's draws). Ranges: each parameter's marginal gives its own
(`mmjax.config.marginals.Marginal.box`: uniform, beta and triangular nominal·(1 ± rel), normal
nominal·(1 ± rel·trunc) (untruncated: ± 3·rel), lognormal nominal·exp(±3σ), data [min, max] of its values); payload,
friction, bias, multi-sine amplitudes and frequencies, steps: their [lo, hi];
phases [0, 2π]; initial-state offsets ± spread around the configured state;
tau_max·(1 ± tau_max_rel); delays [lo − ½, hi + ½] (rounded to whole periods, each equally wide);
actuator bandwidths their [lo, hi]; sensor biases ± spread. ``box_draws(u)`` maps u ∈ [0, 1]^d to a
draws dict.

Phases (`PERIODIC_DRAWS`) are *periodic* coordinates: 0 and 2π are the same point, so a search wraps
them (`UncertaintyBox.project`: u mod 1) where it clips the others into [0, 1].
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.analysis.sensitivity import column_names
from mmjax.core.loop import Scenario
from mmjax.core.rollout import rollout
from mmjax.engine.rows import sharded_jit
from mmjax.engine.sampling import sampler, scenario_of_draws
from mmjax.engine.spec import RunSpec

PERIODIC_DRAWS = frozenset({"multisine_phase", "noise_phase"})  # range [0, 2π]: its two ends are one point


def _channels(r, ndim: int) -> tuple:
    """(lo, hi) of a range shared by every channel, or (n, 1, ...) arrays of one range per channel."""
    a = np.asarray(r, np.float64)
    return tuple(a) if a.ndim == 1 else tuple(a[:, i].reshape((len(a),) + (1,) * (ndim - 1)) for i in (0, 1))


def _disturbance_range(key: str, d: dict, ndim: int) -> tuple:
    """(lo, hi, nominal) of a drawn disturbance quantity from ``[uncertainty.disturbance]`` (`ndim`: its
    number of axes, the first the channel)."""
    nan, two_pi = np.nan, 2 * math.pi
    if key == "dist_bias":
        return (*_channels(d["bias"], ndim), 0.0)
    if key == "multisine_amplitude":
        return (*_channels(d["multisine"]["amplitude"], ndim), 0.0)
    if key == "multisine_frequency":
        return (*_channels(d["multisine"]["frequency"], ndim), nan)
    if key == "noise_frequency":
        cutoff = np.asarray(d["noise"]["cutoff"], np.float64)
        return (0.0, cutoff if cutoff.ndim == 0 else cutoff.reshape((-1,) + (1,) * (ndim - 1)), nan)
    if key in ("multisine_phase", "noise_phase"):
        return (0.0, two_pi, nan)
    if key == "step_time":
        return (*_channels(d["steps"]["time"], ndim), nan)
    if key == "step_height":
        return (*_channels(d["steps"]["height"], ndim), 0.0)
    raise KeyError(f"uncertainty: no box range for the draw {key!r}")


def draw_ranges(spec: RunSpec) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """{draw name: (lo, hi, nominal)}, each of the draw's shape; nominal NaN where the nominal plant has
    no such value (frequencies, phases, step times)."""
    shapes = {k: v.shape for k, v in jax.eval_shape(lambda i: sampler(spec)(i)[1], jnp.int32(0)).items()}
    unc = spec.config.uncertainty
    base = spec.scenario()
    n = spec.model.n
    out = {}

    def full(x, shape):
        return np.broadcast_to(np.asarray(x, np.float64), shape).copy()

    for key, shape in shapes.items():
        if key.startswith("param_"):  # the marginal's own range (`mmjax.config.marginals.Marginal.box`)
            nom = float(getattr(spec.nominal, key[6:]))
            r = (*unc.params[key[6:]].box(nom), nom)
        elif key == "payload":
            r = (*unc.payload.box(0.0), 0.0)
        elif key.startswith("friction_"):
            lo_hi = np.broadcast_to(np.asarray(getattr(unc, key[9:]), np.float64), (n, 2))
            r = (lo_hi[:, 0], lo_hi[:, 1], 0.0)
        elif key in ("q0", "qd0", "pose0"):
            center = np.asarray(getattr(base, key), np.float64)
            spread = np.asarray(getattr(unc, key), np.float64)
            r = (center - spread, center + spread, center)
        elif key == "tau_max":
            tau = np.asarray(spec.config.simulation.tau_max, np.float64)
            rel = unc.tau_max_rel
            r = (tau * (1 - rel), tau * (1 + rel), tau)
        elif key in ("input_delay", "measurement_delay"):  # whole periods: the scenario rounds them
            lo, hi = getattr(unc, key)
            r = (lo - 0.5 + 1e-9, hi + 0.5 - 1e-9, float(getattr(spec.config.simulation, key)))
        elif key == "actuator_bandwidth":
            lo_hi = np.broadcast_to(np.asarray(getattr(unc, key), np.float64), (n, 2))
            nominal = np.asarray(spec.config.simulation.actuator_bandwidth, np.float64)
            r = (lo_hi[:, 0], lo_hi[:, 1], np.where(np.isinf(nominal), np.nan, nominal))
        elif key in ("q_bias", "qd_bias"):
            center = np.asarray(getattr(spec.config.simulation, key), np.float64)
            spread = np.asarray(getattr(unc, key), np.float64)
            r = (center - spread, center + spread, center)
        else:
            r = _disturbance_range(key, unc["disturbance"], len(shape))
        out[key] = tuple(full(x, shape) for x in r)
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class UncertaintyBox:
    """The free coordinates of the uncertainty box.

    names: (d,) column names; lo, hi, nominal: (d,) physical bounds and nominal values (NaN: none);
    fixed: {draw: (shape) value} of every draw, with the free entries at lo (overwritten by `box_draws`);
    slots: per column (draw name, flat index into that draw); periodic: (d,) bool, the coordinates whose
    two ends are one point (phases, `PERIODIC_DRAWS`; none when not given).
    """

    names: tuple[str, ...]
    lo: np.ndarray
    hi: np.ndarray
    nominal: np.ndarray
    fixed: dict
    slots: tuple[tuple[str, int], ...]
    periodic: np.ndarray | None = None

    def __post_init__(self):
        if self.periodic is None:
            object.__setattr__(self, "periodic", np.zeros(len(self.names), bool))

    @classmethod
    def of(cls, spec: RunSpec) -> UncertaintyBox:
        names, lo, hi, nom, slots, fixed = [], [], [], [], [], {}
        for key, (l, h, m) in draw_ranges(spec).items():
            fixed[key] = l.copy()
            for j, (col, a, b, c) in enumerate(
                zip(column_names(key, l.shape), l.ravel(), h.ravel(), m.ravel(), strict=True)
            ):
                if b > a:
                    names.append(col), lo.append(a), hi.append(b), nom.append(c), slots.append((key, j))
        periodic = np.array([key in PERIODIC_DRAWS for key, _ in slots], bool)
        return cls(tuple(names), np.array(lo), np.array(hi), np.array(nom), fixed, tuple(slots), periodic)

    @property
    def d(self) -> int:
        return len(self.names)

    def to_physical(self, u):
        """Box coordinates u ∈ [0, 1]^d (..., d) -> physical values (..., d)."""
        return self.lo + (self.hi - self.lo) * u

    def to_unit(self, x):
        """Physical values (..., d) -> box coordinates in [0, 1]."""
        return (np.asarray(x) - self.lo) / (self.hi - self.lo)

    def project(self, u):
        """Box coordinates u (..., d), anywhere, back into the box (traceable): periodic coordinates wrap
        (u mod 1, in [0, 1)), the others are clipped into [0, 1]."""
        return jnp.where(jnp.asarray(self.periodic), jnp.mod(u, 1.0), jnp.clip(u, 0.0, 1.0))

    def distance(self, a, b):
        """Euclidean distance (...) between box coordinates a, b (..., d) (NumPy), periodic coordinates
        measured the short way round."""
        gap = np.abs(np.asarray(a) - np.asarray(b))
        gap = np.where(self.periodic, np.minimum(gap, 1.0 - gap), gap)
        return np.sqrt(np.sum(gap**2, -1))

    def draws(self, x) -> dict:
        """The draws dict of physical box values x (d,) (traceable): the free entries set, the rest fixed."""
        out = {k: jnp.asarray(v, jnp.float64).ravel() for k, v in self.fixed.items()}
        for col, (key, j) in enumerate(self.slots):
            out[key] = out[key].at[j].set(x[col])
        return {k: v.reshape(self.fixed[k].shape) for k, v in out.items()}

    def points_of(self, draws: dict) -> np.ndarray:
        """Batched draws {name: (N, ...)} (e.g. Monte Carlo samples) as physical box points (N, d), the
        inverse of `draws` on the free entries (values outside [lo, hi] kept as they are)."""
        cols = [np.asarray(draws[key], np.float64).reshape(len(draws[key]), -1)[:, j] for key, j in self.slots]
        return np.stack(cols, 1)


def scenario_from_draws(spec: RunSpec, draws: dict, base: Scenario | None = None) -> Scenario:
    """The scenario described by a draws dict (`mmjax.engine.sampling.scenario_of_draws` of the spec's
    ``[uncertainty]``), traceable; missing keys keep the nominal scenario's values, the sensor-noise key
    is the run seed's."""
    base = spec.scenario() if base is None else base
    return scenario_of_draws(spec.config.uncertainty, spec.model, base, draws)


# vmap axes of a point function's arguments (points, gains): per-row points, shared gains
POINT_AXES = (0, None)


def point_function(spec: RunSpec, box: UncertaintyBox, variant: str, on_trace=None):
    """Sharded, jitted ``f(points (B, d), gains) -> (metrics, draws)``: the configured closed loop (observer
    `variant`) at explicit physical box points, one per row (the batch runner's row-function form)."""
    return sharded_jit(*point_program(spec, box, variant, on_trace))


def point_program(spec: RunSpec, box: UncertaintyBox, variant: str, on_trace=None):
    """``(f, POINT_AXES)``: `point_function` not jitted (the form `mmjax.engine.compiled.compile_chunk` takes)."""
    system = spec.system(variant=variant)
    base = spec.scenario()

    def one(x, gains):
        draws = box.draws(x)
        return rollout(system, scenario_from_draws(spec, draws, base), gains).metrics, draws

    def run(points, gains):
        if on_trace is not None:
            on_trace()
        return jax.vmap(one, in_axes=POINT_AXES)(points, gains)

    return run, POINT_AXES
