"""Uncertainty and disturbance samplers: config section ``[uncertainty]`` -> per-sample scenarios.

Sample i draws everything from ``fold_in(key(seed), i)`` (and one
``fold_in`` per family below it), so its draw never depends on the chunk
size, the device count, its neighbours, or which other families are enabled.
The controller always keeps the nominal model; only the true plant changes.

Families (all optional):

- ``params.<name> = {dist, rel | sigma, trunc}``: each physical parameter
  ``fixed``, ``uniform`` (nominal·(1 + rel·U(−1, 1))), ``normal``
  (nominal·(1 + rel·N(0, 1)), untruncated; truncated at ±trunc σ where ``trunc`` is given) or ``lognormal``
  (nominal·exp(sigma·N(0, 1))); ``beta`` (``rel, a, b``: nominal·(1 + rel·(2B − 1)),
  B ~ Beta(a, b)), ``triangular`` (``rel, mode``: nominal·(1 + rel·T), T triangular on [−1, 1]
  peaking at nominal·(1 + mode)) or ``data`` (``values = [...]``: identified values in SI,
  resampled uniformly).
- ``payload = [lo, hi]``: point mass (kg) at the end effector, uniform.
- ``[uncertainty.correlation]``: ``kind = "rank" | "gaussian"``, ``pairs = [["m1", "J1", 0.8], ...]``
  or ``names`` + ``matrix``: those parameters (and the payload) drawn through a per-sample Gaussian
  copula (`mmjax.engine.dependence`, family ``copula``); every other input's draw is unchanged.
- ``viscous = [lo, hi]``, ``coulomb = [lo, hi]``: joint friction per joint, uniform;
  or one [lo, hi] per channel (e.g. friction on the wheels only).
- ``q0``, ``qd0``: initial-state offsets, uniform ± (per channel).
- ``pose0``: initial base-pose offsets, uniform ± (per pose entry; models with a pose).
- ``q_noise``, ``qd_noise``: sensor noise std (``sampled`` mode only).
- ``tau_max_rel``: actuator limits simulation.tau_max·(1 + rel·U(−1, 1)).
- Implementation families (``sampled`` mode, `mmjax.core.implementation`): ``input_delay``,
  ``measurement_delay = [lo, hi]`` (whole control periods, uniform among them);
  ``actuator_bandwidth = [lo, hi]`` (rad/s, per joint, or one range per channel);
  ``q_bias``, ``qd_bias``: sensor bias, uniform ± around ``simulation.q_bias`` / ``qd_bias``;
  ``q_markov``, ``qd_markov``: first-order Gauss–Markov sensor noise (stationary std) with
  correlation time ``markov_time`` (s).
- ``[uncertainty.disturbance]``: ``bias = [lo, hi]`` (added constant),
  ``multisine = {modes, amplitude = [lo, hi], frequency = [lo, hi]}``,
  ``steps = {count, height = [lo, hi], time = [lo, hi]}``,
  ``noise = {modes, cutoff, std}`` (band-limited: random Fourier modes with
  frequencies U(0, cutoff) and total std), summed with the configured
  ``[disturbance]`` (the paper's 5 + 0.15 sin t) unless ``include_base = false``. Each range
  may instead be one [lo, hi] per channel, and ``cutoff`` and ``std`` one value per channel.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.config.sections import Uncertainty
from mmjax.core.disturbance import Disturbance
from mmjax.core.implementation import ImplementationParams
from mmjax.core.loop import Scenario
from mmjax.core.pytree import pytree_dataclass
from mmjax.engine.dependence import copula_draws, dependent_names, draw_param
from mmjax.engine.spec import RunSpec

# fold_in ids of the families: stable, so enabling one family never changes another's draws
# (copula: the correlated inputs' normal scores, `mmjax.engine.dependence`)
_FAMILY = dict(
    params=1,
    payload=2,
    viscous=3,
    coulomb=4,
    q0=5,
    qd0=6,
    tau_max=7,
    bias=8,
    multisine=9,
    steps=10,
    noise=11,
    sensor=12,
    pose0=13,
    input_delay=14,
    measurement_delay=15,
    actuator_bandwidth=16,
    q_bias=17,
    qd_bias=18,
    copula=64,
)


@pytree_dataclass
class UncertaintyScales:
    """Traced multipliers of the configured uncertainty (all 1 = as configured), scalars.

    params: multiplies every parameter's rel / sigma; payload: the payload mass;
    disturbance: the random disturbance families (bias, multi-sine and noise
    amplitudes, step heights); base_disturbance: the configured [disturbance];
    sensor: the sensor errors (white and Gauss–Markov noise std, the drawn bias spread).
    Sweeps vmap over these, so an uncertainty level is a traced input.
    """

    params: jnp.ndarray = 1.0
    payload: jnp.ndarray = 1.0
    disturbance: jnp.ndarray = 1.0
    base_disturbance: jnp.ndarray = 1.0
    sensor: jnp.ndarray = 1.0


def _uniform(key, shape, lo, hi, dtype):
    return jax.random.uniform(key, shape, dtype=dtype, minval=lo, maxval=hi)


def sample_scenario(
    unc: Uncertainty, base: Scenario, model, tau_max, key, scales: UncertaintyScales | None = None
) -> tuple[Scenario, dict]:
    """Draw one sample's scenario around `base` (the nominal scenario).

    Args:
        unc: the resolved `Uncertainty` (``Config.uncertainty``); base: nominal `Scenario` (float64);
        model: the `Model`; tau_max: nominal actuator limits (n,); key: this sample's key;
        scales: traced multipliers of the uncertainty (default: all 1).
    Returns:
        (scenario, draws): draws maps a name to the drawn value (for the results file); the scenario is
        `scenario_of_draws` of them, with this sample's sensor-noise key.
    """
    sc = scales if scales is not None else UncertaintyScales()
    fam = lambda name: jax.random.fold_in(key, _FAMILY[name])  # noqa: E731
    draws = draw_values(unc, base, model, tau_max, fam, sc)
    scenario = scenario_of_draws(unc, model, base, draws, sc)
    return dataclasses.replace(scenario, noise_key=jax.random.key_data(fam("sensor"))), draws


def draw_values(unc: Uncertainty, base: Scenario, model, tau_max, fam, sc: UncertaintyScales) -> dict:
    """The drawn quantities of one sample, name -> value (`fam(name)`: the key of each family)."""
    n = model.n
    dt = jnp.float64
    draws: dict = {}
    p = base.nominal
    pkey = fam("params")
    dependent = copula_draws(unc, p, fam("copula"), sc) if dependent_names(unc) else {}
    for j, name in enumerate(model.param_names()):
        marginal = unc.params.get(name)  # `mmjax.config.marginals`: the drawn ones only
        if marginal is None:
            continue
        k = jax.random.fold_in(pkey, j)
        draw = f"param_{name}"
        draws[draw] = dependent[draw] if draw in dependent else draw_param(marginal, getattr(p, name), k, sc.params)
    if unc.payload is not None:
        draws["payload"] = dependent.get("payload", draw_param(unc.payload, 0.0, fam("payload"), sc.payload))
    for name in ("viscous", "coulomb"):
        if getattr(unc, name) is not None:
            lo_hi = jnp.asarray(getattr(unc, name), dt)  # (2,) or (n, 2) per channel
            draws[f"friction_{name}"] = _uniform(fam(name), (n,), lo_hi[..., 0], lo_hi[..., 1], dt)
    for name, start in (("q0", base.q0), ("qd0", base.qd0)):
        if any(getattr(unc, name)):
            spread = jnp.asarray(getattr(unc, name), dt)
            draws[name] = start + spread * jax.random.uniform(fam(name), (n,), dt, -1.0, 1.0)
    if unc.pose0 is not None:
        spread = jnp.asarray(unc.pose0, dt)
        draws["pose0"] = base.pose0 + spread * jax.random.uniform(fam("pose0"), spread.shape, dt, -1.0, 1.0)
    if unc.tau_max_rel > 0:
        lim = jnp.asarray(tau_max, dt)
        draws["tau_max"] = lim * (1 + unc.tau_max_rel * jax.random.uniform(fam("tau_max"), (n,), dt, -1.0, 1.0))
    draws.update(draw_disturbance(unc["disturbance"], n, fam, sc))
    draws.update(draw_implementation(unc, base, n, fam, sc))
    return draws


def draw_implementation(unc: Uncertainty, base: Scenario, n: int, fam, sc: UncertaintyScales) -> dict:
    """The drawn implementation values (delays int32 (), actuator bandwidths and sensor biases (n,), their
    spread × sc.sensor)."""
    draws = {}
    impl = base.plant.implementation
    for name in ("input_delay", "measurement_delay"):
        if getattr(unc, name) is not None:
            lo, hi = getattr(unc, name)
            draws[name] = jax.random.randint(fam(name), (), lo, hi + 1, jnp.int32)
    if unc.actuator_bandwidth is not None:
        lo_hi = jnp.asarray(unc.actuator_bandwidth, jnp.float64)  # (2,) or (n, 2)
        draws["actuator_bandwidth"] = _uniform(
            fam("actuator_bandwidth"), (n,), lo_hi[..., 0], lo_hi[..., 1], jnp.float64
        )
    for name in ("q_bias", "qd_bias"):
        if getattr(unc, name) is not None:
            spread = jnp.asarray(getattr(unc, name), jnp.float64)
            u = jax.random.uniform(fam(name), (n,), jnp.float64, -1.0, 1.0)
            draws[name] = getattr(impl, name) + sc.sensor * spread * u
    return draws


def channel_bounds(r, ndim: int = 1):
    """(lo, hi) of a range [lo, hi] shared by every channel (two floats), or of one range per channel
    ([[lo, hi], ...]: two (n,) arrays, shaped (n, 1, ...) to broadcast over `ndim` − 1 trailing axes)."""
    if isinstance(r[0], list | tuple):
        a = np.asarray(r, np.float64).reshape((len(r), 2) + (1,) * (ndim - 1))
        return jnp.asarray(a[:, 0]), jnp.asarray(a[:, 1])
    return r[0], r[1]


def channel_column(v):
    """A level shared by every channel (the float) or one per channel (an (n, 1) array)."""
    return jnp.asarray(np.asarray(v, np.float64)[:, None]) if isinstance(v, list | tuple) else v


def draw_disturbance(spec: dict, n: int, fam, sc: UncertaintyScales) -> dict:
    """The random disturbance families of `spec` (amplitudes scaled by sc.disturbance), name -> value.
    A range or level shared by every channel draws exactly as one given per channel with equal entries."""
    dt = jnp.float64
    draws = {}
    if "bias" in spec:
        draws["dist_bias"] = sc.disturbance * _uniform(fam("bias"), (n,), *channel_bounds(spec["bias"]), dt)
    if "multisine" in spec and spec["multisine"]["modes"]:
        m = spec["multisine"]
        ka, kf, kp = jax.random.split(fam("multisine"), 3)
        shape = (n, m["modes"])
        draws.update(
            multisine_amplitude=sc.disturbance * _uniform(ka, shape, *channel_bounds(m["amplitude"], 2), dt),
            multisine_frequency=_uniform(kf, shape, *channel_bounds(m["frequency"], 2), dt),
            multisine_phase=_uniform(kp, shape, 0.0, 2 * math.pi, dt),
        )
    if "noise" in spec and spec["noise"]["modes"]:
        m = spec["noise"]
        kf, kp = jax.random.split(fam("noise"), 2)
        shape = (n, m["modes"])
        draws.update(
            noise_frequency=_uniform(kf, shape, 0.0, channel_column(m["cutoff"]), dt),
            noise_phase=_uniform(kp, shape, 0.0, 2 * math.pi, dt),
        )
    if "steps" in spec and spec["steps"]["count"]:
        m = spec["steps"]
        kt, kh = jax.random.split(fam("steps"), 2)
        shape = (n, m["count"])
        draws.update(
            step_time=_uniform(kt, shape, *channel_bounds(m["time"], 2), dt),
            step_height=sc.disturbance * _uniform(kh, shape, *channel_bounds(m["height"], 2), dt),
        )
    return draws


def scenario_of_draws(
    unc: Uncertainty, model, base: Scenario, draws: dict, scales: UncertaintyScales | None = None
) -> Scenario:
    """The scenario a draws dict describes (the keys `draw_values` returns; missing ones keep `base`'s
    values), traceable: the one place draws become a scenario, for the sampler, the uncertainty box,
    the Saltelli design and replay. The configured base disturbance (× scales.base_disturbance) is
    included unless ``uncertainty.disturbance.include_base = false``; the noise modes' amplitude is
    the configured std (× scales.disturbance); the sensor-noise key is `base`'s."""
    sc = scales if scales is not None else UncertaintyScales()
    f64 = jnp.float64
    n = model.n
    params = dataclasses.replace(base.nominal, **{k[6:]: v for k, v in draws.items() if k.startswith("param_")})
    if "payload" in draws:
        params = model.with_payload(params, draws["payload"])
    plant = base.plant
    spec = unc["disturbance"]
    d = plant.disturbance
    if spec["include_base"]:
        b = sc.base_disturbance
        bias, amps, freqs, phases = b * d.bias, [b * d.sine_amplitude], [d.sine_frequency], [d.sine_phase]
        st, sh = d.step_time, b * d.step_height
    else:
        bias = jnp.zeros((n,), f64)
        amps = freqs = phases = [jnp.zeros((n, 0), f64)]
        st = sh = jnp.zeros((n, 0), f64)
    if "dist_bias" in draws:
        bias = bias + draws["dist_bias"]
    if "multisine_amplitude" in draws:
        amps, freqs, phases = (
            amps + [draws["multisine_amplitude"]],
            freqs + [draws["multisine_frequency"]],
            phases + [draws["multisine_phase"]],
        )
    if "noise_frequency" in draws:
        m = spec["noise"]
        w = draws["noise_frequency"]
        std = channel_column(m["std"])  # Σ a²/2 = std² per channel
        a = sc.disturbance * jnp.broadcast_to(jnp.asarray(std * math.sqrt(2.0 / m["modes"]), f64), w.shape)
        amps, freqs, phases = amps + [a], freqs + [w], phases + [draws["noise_phase"]]
    if "step_time" in draws:
        st, sh = jnp.concatenate([st, draws["step_time"]], 1), jnp.concatenate([sh, draws["step_height"]], 1)
    disturbance = Disturbance(
        bias=bias,
        sine_amplitude=jnp.concatenate(amps, 1),
        sine_frequency=jnp.concatenate(freqs, 1),
        sine_phase=jnp.concatenate(phases, 1),
        step_time=st,
        step_height=sh,
    )
    plant = dataclasses.replace(
        plant,
        params=params,
        viscous=draws.get("friction_viscous", plant.viscous),
        coulomb=draws.get("friction_coulomb", plant.coulomb),
        disturbance=disturbance,
        tau_max=draws.get("tau_max", plant.tau_max),
        q_noise=sc.sensor * jnp.asarray(unc.q_noise, f64),
        qd_noise=sc.sensor * jnp.asarray(unc.qd_noise, f64),
        implementation=implementation_of_draws(unc, plant.implementation, draws, sc.sensor),
    )
    return dataclasses.replace(
        base,
        plant=plant,
        q0=draws.get("q0", base.q0),
        qd0=draws.get("qd0", base.qd0),
        pose0=draws.get("pose0", base.pose0),
    )


def implementation_of_draws(
    unc: Uncertainty, impl: ImplementationParams, draws: dict, sensor=1.0
) -> ImplementationParams:
    """`impl` with the drawn implementation values (delays rounded to whole periods: a box or design may
    give them as floats) and the configured Gauss–Markov noise (std × `sensor`, the sensor scale)."""
    if impl is None:  # a scenario made by hand, without implementation values
        return None
    changes = {k: draws[k] for k in ("actuator_bandwidth", "q_bias", "qd_bias") if k in draws}
    for k in ("input_delay", "measurement_delay"):
        if k in draws:
            changes[k] = jnp.round(draws[k]).astype(jnp.int32)
    for k in ("q_markov", "qd_markov"):
        if getattr(unc, k) is not None:
            changes[k] = sensor * jnp.asarray(getattr(unc, k), jnp.float64)
    if unc.markov_time is not None:
        changes["markov_time"] = jnp.asarray(unc.markov_time, jnp.float64)
    return dataclasses.replace(impl, **changes)


def sampler(spec: RunSpec, scales: UncertaintyScales | None = None, seed=None):
    """``one(i) -> (scenario, draws)``: sample i drawn from ``fold_in(key(seed), i)`` around the nominal scenario.

    scales: traced uncertainty multipliers (default all 1); seed: traced or static seed
    (default ``run.seed``), e.g. fresh samples per sweep point.
    """
    base = spec.scenario()
    root = jax.random.key(spec.seed if seed is None else seed)
    tau_max = jnp.asarray(spec.config.simulation.tau_max, jnp.float64)
    unc = spec.config.uncertainty

    def one(i):
        return sample_scenario(unc, base, spec.model, tau_max, jax.random.fold_in(root, i), scales)

    return one


def draw_samples(spec: RunSpec, indices, scales: UncertaintyScales | None = None, seed=None):
    """Scenarios and draws of samples `indices` (int32 (B,)), every leaf batched (see `sampler`)."""
    return jax.vmap(sampler(spec, scales, seed))(indices)


@jax.tree_util.register_pytree_node_class
class SharedBatch:
    """A batch of B scenarios whose leaves equal in every sample are kept once, unbatched.

    What the samples share (the reference, the configured disturbance, the nominal model, unsampled
    parameters) is then computed once per step for the whole batch, as in a Monte Carlo chunk, not
    B times over interleaved (B, n) arrays. scenarios: the leaves, batched (B, ...) or shared;
    batched: per leaf, in flatten order (static: part of the tree structure); size: B.
    """

    def __init__(self, scenarios, batched: tuple, size: int):
        self.scenarios, self.batched, self.size = scenarios, tuple(batched), int(size)

    @classmethod
    def of(cls, scenarios) -> SharedBatch:
        """From scenarios with every leaf batched (leading axis B; concrete arrays)."""
        leaves, tree = jax.tree.flatten(scenarios)
        size = leaves[0].shape[0]
        host = [np.asarray(x) for x in leaves]
        batched = tuple(
            not np.array_equal(x, np.broadcast_to(x[:1], x.shape), equal_nan=x.dtype.kind in "fc") for x in host
        )
        kept = [x if b else x[0] for x, b in zip(leaves, batched, strict=True)]
        return cls(tree.unflatten(kept), batched, size)

    @property
    def in_axes(self):
        """The `jax.vmap` in_axes of `scenarios`: 0 for batched leaves, None for shared ones."""
        return jax.tree.structure(self.scenarios).unflatten([0 if b else None for b in self.batched])

    def tree_flatten(self):
        return jax.tree.leaves(self.scenarios), (jax.tree.structure(self.scenarios), self.batched, self.size)

    @classmethod
    def tree_unflatten(cls, aux, leaves):
        tree, batched, size = aux
        return cls(tree.unflatten(leaves), batched, size)
