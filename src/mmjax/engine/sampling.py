"""Uncertainty and disturbance samplers: config section ``[uncertainty]`` -> per-sample scenarios.

Sample i draws everything from ``fold_in(key(seed), i)`` (and one
``fold_in`` per family below it), so its draw never depends on the chunk
size, the device count, its neighbours, or which other families are enabled.
The controller always keeps the nominal model; only the true plant changes.

Families (all optional):

- ``params.<name> = {dist, rel | sigma, trunc}``: each physical parameter
  ``fixed``, ``uniform`` (nominal·(1 + rel·U(−1, 1))), ``normal``
  (nominal·(1 + rel·N(0, 1)) truncated at ±trunc σ) or ``lognormal``
  (nominal·exp(sigma·N(0, 1))).
- ``payload = [lo, hi]``: point mass (kg) at the end effector, uniform.
- ``viscous = [lo, hi]``, ``coulomb = [lo, hi]``: joint friction per joint, uniform;
  or one [lo, hi] per channel (e.g. friction on the wheels only).
- ``q0``, ``qd0``: initial-state offsets, uniform ± (per channel).
- ``pose0``: initial base-pose offsets, uniform ± (per pose entry; models with a pose).
- ``q_noise``, ``qd_noise``: sensor noise std (``sampled`` mode only).
- ``tau_max_rel``: actuator limits simulation.tau_max·(1 + rel·U(−1, 1)).
- ``[uncertainty.disturbance]``: ``bias = [lo, hi]`` (added constant),
  ``multisine = {modes, amplitude = [lo, hi], frequency = [lo, hi]}``,
  ``steps = {count, height = [lo, hi], time = [lo, hi]}``,
  ``noise = {modes, cutoff, std}`` (band-limited: random Fourier modes with
  frequencies U(0, cutoff) and total std), summed with the configured
  ``[disturbance]`` (the paper's 5 + 0.15 sin t) unless ``include_base = false``.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.core.disturbance import Disturbance
from mmjax.core.pytree import pytree_dataclass
from mmjax.core.rollout import Scenario
from mmjax.engine.spec import RunSpec

# fold_in ids of the families: stable, so enabling one family never changes another's draws
_FAMILY = dict(params=1, payload=2, viscous=3, coulomb=4, q0=5, qd0=6, tau_max=7,
               bias=8, multisine=9, steps=10, noise=11, sensor=12, pose0=13)  # fmt: skip


@pytree_dataclass
class UncertaintyScales:
    """Traced multipliers of the configured uncertainty (all 1 = as configured), scalars.

    params: multiplies every parameter's rel / sigma; payload: the payload mass;
    disturbance: the random disturbance families (bias, multi-sine and noise
    amplitudes, step heights); base_disturbance: the configured [disturbance].
    Sweeps vmap over these, so an uncertainty level is a traced input.
    """

    params: jnp.ndarray = 1.0
    payload: jnp.ndarray = 1.0
    disturbance: jnp.ndarray = 1.0
    base_disturbance: jnp.ndarray = 1.0


def _uniform(key, shape, lo, hi, dtype):
    return jax.random.uniform(key, shape, dtype=dtype, minval=lo, maxval=hi)


def sample_scenario(
    unc: dict, base: Scenario, model, tau_max, key, scales: UncertaintyScales | None = None
) -> tuple[Scenario, dict]:
    """Draw one sample's scenario around `base` (the nominal scenario).

    Args:
        unc: resolved ``[uncertainty]`` section; base: nominal `Scenario` (float64);
        model: the `Model`; tau_max: nominal actuator limits (n,); key: this sample's key;
        scales: traced multipliers of the uncertainty (default: all 1).
    Returns:
        (scenario, draws): draws maps a name to the drawn value (for the results file).
    """
    n = model.n
    dt = jnp.float64
    sc = scales if scales is not None else UncertaintyScales()
    fam = lambda name: jax.random.fold_in(key, _FAMILY[name])  # noqa: E731
    draws: dict = {}

    p = base.nominal
    changes = {}
    pkey = fam("params")
    for j, name in enumerate(model.param_names()):
        spec = unc["params"].get(name)
        if spec is None or spec["dist"] == "fixed":
            continue
        k = jax.random.fold_in(pkey, j)
        nominal = getattr(p, name)
        if spec["dist"] == "uniform":
            value = nominal * (1 + sc.params * spec["rel"] * jax.random.uniform(k, (), dt, -1.0, 1.0))
        elif spec["dist"] == "normal":
            z = jax.random.truncated_normal(k, -spec["trunc"], spec["trunc"], (), dt)
            value = nominal * (1 + sc.params * spec["rel"] * z)
        else:
            value = nominal * jnp.exp(sc.params * spec["sigma"] * jax.random.normal(k, (), dt))
        changes[name] = value
        draws[f"param_{name}"] = value
    true_params = dataclasses.replace(p, **changes)
    if "payload" in unc:
        mass = sc.payload * _uniform(fam("payload"), (), *unc["payload"], dt)
        true_params = model.with_payload(true_params, mass)
        draws["payload"] = mass

    plant = base.plant

    def friction(name, default):
        if name not in unc:
            return default
        lo_hi = jnp.asarray(unc[name], dt)  # (2,) or (n, 2) per channel
        return _uniform(fam(name), (n,), lo_hi[..., 0], lo_hi[..., 1], dt)

    viscous = friction("viscous", plant.viscous)
    coulomb = friction("coulomb", plant.coulomb)
    for name, v in (("viscous", viscous), ("coulomb", coulomb)):
        if name in unc:
            draws[f"friction_{name}"] = v

    def offset(name, spread):
        spread = jnp.asarray(spread, dt)
        return spread * jax.random.uniform(fam(name), (n,), dt, -1.0, 1.0)

    q0 = base.q0 + offset("q0", unc["q0"])
    qd0 = base.qd0 + offset("qd0", unc["qd0"])
    if any(unc["q0"]):
        draws["q0"] = q0
    if any(unc["qd0"]):
        draws["qd0"] = qd0
    pose0 = base.pose0
    if "pose0" in unc:
        spread = jnp.asarray(unc["pose0"], dt)
        pose0 = pose0 + spread * jax.random.uniform(fam("pose0"), spread.shape, dt, -1.0, 1.0)
        draws["pose0"] = pose0
    tau_lim = jnp.asarray(tau_max, dt)
    if unc["tau_max_rel"] > 0:
        tau_lim = tau_lim * (1 + unc["tau_max_rel"] * jax.random.uniform(fam("tau_max"), (n,), dt, -1.0, 1.0))
        draws["tau_max"] = tau_lim

    disturbance, dist_draws = sample_disturbance(unc["disturbance"], plant.disturbance, n, fam, sc)
    draws.update(dist_draws)
    plant = dataclasses.replace(
        plant,
        params=true_params,
        viscous=viscous,
        coulomb=coulomb,
        disturbance=disturbance,
        tau_max=tau_lim,
        q_noise=jnp.asarray(unc["q_noise"], dt),
        qd_noise=jnp.asarray(unc["qd_noise"], dt),
    )
    noise_key = jax.random.key_data(fam("sensor"))
    return dataclasses.replace(base, plant=plant, q0=q0, qd0=qd0, pose0=pose0, noise_key=noise_key), draws


def sample_disturbance(spec: dict, base: Disturbance, n: int, fam, sc: UncertaintyScales) -> tuple[Disturbance, dict]:
    """The configured base disturbance (scaled by sc.base_disturbance) plus the random families of `spec`
    (amplitudes scaled by sc.disturbance)."""
    dt = jnp.float64
    draws = {}
    if spec["include_base"]:
        b = sc.base_disturbance
        bias, amp, freq, phase = (
            b * base.bias,
            b * base.sine_amplitude,
            base.sine_frequency,
            base.sine_phase,
        )
        st, sh = base.step_time, b * base.step_height
    else:
        bias = jnp.zeros((n,), dt)
        amp = freq = phase = jnp.zeros((n, 0), dt)
        st = sh = jnp.zeros((n, 0), dt)
    if "bias" in spec:
        extra = sc.disturbance * _uniform(fam("bias"), (n,), *spec["bias"], dt)
        bias = bias + extra
        draws["dist_bias"] = extra
    amps, freqs, phases = [amp], [freq], [phase]
    if "multisine" in spec and spec["multisine"]["modes"]:
        m = spec["multisine"]
        ka, kf, kp = jax.random.split(fam("multisine"), 3)
        shape = (n, m["modes"])
        a = sc.disturbance * _uniform(ka, shape, *m["amplitude"], dt)
        w = _uniform(kf, shape, *m["frequency"], dt)
        ph = _uniform(kp, shape, 0.0, 2 * math.pi, dt)
        amps.append(a), freqs.append(w), phases.append(ph)
        draws.update(multisine_amplitude=a, multisine_frequency=w, multisine_phase=ph)
    if "noise" in spec and spec["noise"]["modes"]:
        m = spec["noise"]
        kf, kp = jax.random.split(fam("noise"), 2)
        shape = (n, m["modes"])
        w = _uniform(kf, shape, 0.0, m["cutoff"], dt)
        ph = _uniform(kp, shape, 0.0, 2 * math.pi, dt)
        a = sc.disturbance * jnp.full(shape, m["std"] * math.sqrt(2.0 / m["modes"]), dt)  # Σ a²/2 = std²
        amps.append(a), freqs.append(w), phases.append(ph)
        draws.update(noise_frequency=w, noise_phase=ph)
    if "steps" in spec and spec["steps"]["count"]:
        m = spec["steps"]
        kt, kh = jax.random.split(fam("steps"), 2)
        shape = (n, m["count"])
        t = _uniform(kt, shape, *m["time"], dt)
        h = sc.disturbance * _uniform(kh, shape, *m["height"], dt)
        st, sh = jnp.concatenate([st, t], 1), jnp.concatenate([sh, h], 1)
        draws.update(step_time=t, step_height=h)
    dist = Disturbance(
        bias=bias,
        sine_amplitude=jnp.concatenate(amps, 1),
        sine_frequency=jnp.concatenate(freqs, 1),
        sine_phase=jnp.concatenate(phases, 1),
        step_time=st,
        step_height=sh,
    )
    return dist, draws


def sampler(spec: RunSpec, scales: UncertaintyScales | None = None, seed=None):
    """``one(i) -> (scenario, draws)``: sample i drawn from ``fold_in(key(seed), i)`` around the nominal scenario.

    scales: traced uncertainty multipliers (default all 1); seed: traced or static seed
    (default ``run.seed``), e.g. fresh samples per sweep point.
    """
    base = spec.scenario()
    root = jax.random.key(spec.seed if seed is None else seed)
    tau_max = jnp.asarray(spec.config["simulation"]["tau_max"], jnp.float64)
    unc = spec.config["uncertainty"]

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
        batched = tuple(not np.array_equal(x, np.broadcast_to(x[:1], x.shape), equal_nan=x.dtype.kind in "fc")
                        for x in host)  # fmt: skip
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
