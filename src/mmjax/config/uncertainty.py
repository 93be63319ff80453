"""Validation of the ``[uncertainty]`` section (what each Monte Carlo sample draws).

The families and their keys are described in `mmjax.engine.sampling`, which
draws them; each parameter's table is checked by its marginal (`mmjax.config.marginals`), and the
resolved section is typed once as `mmjax.config.sections.Uncertainty`. Errors name the key and what
is allowed.

A ``normal`` parameter is nominal·(1 + rel·Z), Z ~ N(0, 1), untruncated unless the config gives
``trunc = k`` (then Z is truncated to [−k, k], and rel·k < 1 keeps the parameter positive). Every model
parameter is a positive physical quantity (mass, inertia, length, ...), so an untruncated normal is
refused when P(parameter ≤ 0) = Φ(−1/rel) exceeds `mmjax.config.marginals.NEGATIVE_PROBABILITY` = 1e-9
(rel > 0.1666): three decades below the smallest failure probability the rare-event job estimates (1e-6),
so a non-physical draw never weighs on an estimate, and ~0.1 expected in a 10⁸-sample Monte Carlo run.
The message suggests ``lognormal`` or an explicit ``trunc``.
"""

from __future__ import annotations

from collections.abc import Mapping

from mmjax.config.dependence import check_correlation
from mmjax.config.marginals import (
    Normal,
    Range,
    check_param,
    drawn_marginals,
    param_keys,
)
from mmjax.config.schema import (
    BOOL,
    INT_NONNEG,
    NONE,
    NONNEG,
    POS,
    QD,
    TAU,
    VEC_NONNEG,
    VEC_POS,
    ConfigError,
    Key,
    Q,
    check_value,
)
from mmjax.domain.choices import TimingMode

# the implementation families (simulation.mode = "sampled"; see mmjax.core.implementation)
IMPLEMENTATION_KEYS = (
    "input_delay",
    "measurement_delay",
    "actuator_bandwidth",
    "q_bias",
    "qd_bias",
    "q_markov",
    "qd_markov",
    "markov_time",
)
RANGE, CHANNEL_RANGE = "[lo, hi]", "[lo, hi], or one [lo, hi] per channel"
TABLE = "table"

# key -> Key(kind, default (None: not drawn), choices, unit, meaning) of every key of [uncertainty] and its
# tables: what `check_uncertainty` accepts and the defaults it fills in (the families: `mmjax.engine.sampling`)
UNCERTAINTY_KEYS: dict[str, Key] = {
    "params": Key(TABLE, {}, None, NONE, "one table per drawn physical parameter (uncertainty.params.<name>)"),
    "payload": Key(RANGE, None, None, "kg", "point mass at the end effector, uniform"),
    "viscous": Key(CHANNEL_RANGE, None, None, "(unit of τ)/(unit of q̇)", "viscous joint friction coefficient, uniform"),
    "coulomb": Key(CHANNEL_RANGE, None, None, TAU, "(smooth) Coulomb joint friction level, uniform"),
    "q0": Key(VEC_NONNEG, 0.0, None, Q, "initial offset of q, uniform ±"),
    "qd0": Key(VEC_NONNEG, 0.0, None, QD, "initial offset of q̇, uniform ±"),
    "q_noise": Key(VEC_NONNEG, 0.0, None, Q, "white noise std of the measured q (sampled mode)"),
    "qd_noise": Key(VEC_NONNEG, 0.0, None, QD, "white noise std of the measured q̇ (sampled mode)"),
    "tau_max_rel": Key(NONNEG, 0.0, None, NONE, "actuator limits simulation.tau_max·(1 + rel·U(−1, 1)), rel < 1"),
    "disturbance": Key(TABLE, {}, None, NONE, "random disturbances on top of [disturbance] (uncertainty.disturbance)"),
    "pose0": Key(VEC_NONNEG, None, None, "m, m, rad", "initial base-pose offsets, uniform ± (models with a pose)"),
    "correlation": Key(TABLE, None, None, NONE, "parameters and payload drawn jointly (uncertainty.correlation)"),
    "input_delay": Key("[lo, hi] integers", None, None, "control periods", "input delay, uniform among whole periods"),
    "measurement_delay": Key("[lo, hi] integers", None, None, "control periods", "measurement delay, likewise"),
    "actuator_bandwidth": Key(CHANNEL_RANGE, None, None, "rad/s", "actuator bandwidth, uniform"),
    "q_bias": Key(VEC_NONNEG, None, None, Q, "bias of the measured q, uniform ± around simulation.q_bias"),
    "qd_bias": Key(VEC_NONNEG, None, None, QD, "bias of the measured q̇, uniform ± around simulation.qd_bias"),
    "q_markov": Key(VEC_NONNEG, None, None, Q, "stationary std of first-order Gauss–Markov noise on q"),
    "qd_markov": Key(VEC_NONNEG, None, None, QD, "stationary std of first-order Gauss–Markov noise on q̇"),
    "markov_time": Key(POS, 0.1, None, "s", "correlation time of the Gauss–Markov noise"),
}
# uncertainty.disturbance and its families, summed with the configured [disturbance]; each range or level
# one for every channel, or one per channel (a base force and a wrist torque differ by orders of magnitude)
CHANNEL_LEVEL = "non-negative float, or one per channel"
CHANNEL_POS = "positive float, or one per channel"
DISTURBANCE_KEYS: dict[str, Key] = {
    "include_base": Key(BOOL, True, None, NONE, "keep the configured [disturbance] under the drawn ones"),
    "bias": Key(CHANNEL_RANGE, None, None, TAU, "an added constant, uniform"),
    "multisine": Key(TABLE, None, None, NONE, "random multi-sine (uncertainty.disturbance.multisine)"),
    "steps": Key(TABLE, None, None, NONE, "steps at random times (uncertainty.disturbance.steps)"),
    "noise": Key(TABLE, None, None, NONE, "band-limited noise (uncertainty.disturbance.noise)"),
}
MULTISINE_KEYS: dict[str, Key] = {
    "modes": Key(INT_NONNEG, 3, None, "modes", "sine modes per channel"),
    "amplitude": Key(CHANNEL_RANGE, [0.0, 1.0], None, TAU, "each mode's amplitude, uniform"),
    "frequency": Key(CHANNEL_RANGE, [0.5, 5.0], None, "rad/s", "each mode's angular frequency, uniform (phase too)"),
}
STEP_KEYS: dict[str, Key] = {
    "count": Key(INT_NONNEG, 1, None, "steps", "steps per channel"),
    "height": Key(CHANNEL_RANGE, [-1.0, 1.0], None, TAU, "each step's height, uniform"),
    "time": Key(CHANNEL_RANGE, None, None, "s", "each step's time, uniform (default: the whole horizon)"),
}
NOISE_KEYS: dict[str, Key] = {
    "modes": Key(INT_NONNEG, 16, None, "modes", "random Fourier modes per channel"),
    "cutoff": Key(CHANNEL_POS, 10.0, None, "rad/s", "frequencies uniform below this"),
    "std": Key(CHANNEL_LEVEL, 0.1, None, TAU, "total standard deviation"),
}


def normal_positive_limit(spec: Mapping) -> float:
    """The largest uncertainty scale s at which the normal parameter `spec` ({rel, trunc}) stays positive:
    rel·trunc·s < 1 truncated, Φ(−1/(s·rel)) ≤ `NEGATIVE_PROBABILITY` untruncated (inf at rel = 0)."""
    return Normal(rel=spec["rel"], trunc=spec.get("trunc")).positive_limit()


def truncations(unc: Mapping) -> dict[str, float]:
    """{parameter: k} of the normal parameters the config truncates to ±k σ (the others are untruncated)."""
    marginals = drawn_marginals(unc.get("params"))
    return {k: m.truncation for k, m in marginals.items() if m.truncation is not None}


def _range(key, v, nonneg=True):
    if not (isinstance(v, list) and len(v) == 2):
        raise ConfigError(f"{key}: expected a range [lo, hi], got {v!r}")
    lo, hi = (
        check_value(f"{key}[{i}]", x, "non-negative float" if nonneg else "float", None, None) for i, x in enumerate(v)
    )
    if hi < lo:
        raise ConfigError(f"{key}: expected lo <= hi, got {v!r}")
    return [lo, hi]


def channel_ranges(key, v, n, nonneg=True):
    """One range [lo, hi] for every channel, or one per channel ([[lo, hi], ...], n of them)."""
    if isinstance(v, list) and v and all(isinstance(x, list) for x in v):  # per channel
        if len(v) != n:
            raise ConfigError(f"{key}: expected [lo, hi] or {n} of them (one per channel of the model), got {len(v)}")
        return [_range(f"{key}[{i}]", x, nonneg) for i, x in enumerate(v)]
    return _range(key, v, nonneg)


def channel_level(key, v, kind, n):
    """A level for every channel (a number, kept a number) or one per channel (a list of n)."""
    if isinstance(v, list) and len(v) != n:
        raise ConfigError(f"{key}: expected a number or {n} of them (one per channel of the model), got {len(v)}")
    return check_value(key, v, kind, None, n if isinstance(v, list) else None)


def _table(key, v, allowed):
    if not isinstance(v, dict):
        raise ConfigError(f"{key}: expected a table, got {v!r}")
    for k in v:
        if k not in allowed:
            raise ConfigError(f"{key}.{k}: unknown key; allowed: {sorted(allowed)}")
    return v


def _count(key, v):
    if not isinstance(v, int) or isinstance(v, bool) or v < 0:
        raise ConfigError(f"{key}: expected a non-negative integer, got {v!r}")
    return v


def check_uncertainty(raw, cfg, model, laws=None) -> dict:
    """Validate ``[uncertainty]``; returns the resolved section (absent families omitted)."""
    raw = _table("uncertainty", dict(raw or {}), UNCERTAINTY_KEYS)
    n = model.n
    out: dict = {}
    names = model.param_names()
    params = {}
    for name, spec in _table("uncertainty.params", raw.get("params", {}), names).items():
        key = f"uncertainty.params.{name}"
        spec = _table(key, spec, param_keys())
        params[name] = check_param(key, name, spec)  # `mmjax.config.marginals`
    out["params"] = params
    if "payload" in raw:
        if model.with_payload is None:
            raise ConfigError(f"uncertainty.payload: model {model.name} has no end effector")
        out["payload"] = _range("uncertainty.payload", raw["payload"])
    if "correlation" in raw:
        payload = Range(*out["payload"]) if "payload" in out else None
        out["correlation"] = check_correlation(raw["correlation"], drawn_marginals(params), payload)
    for k in ("viscous", "coulomb"):
        if k in raw:
            out[k] = channel_ranges(f"uncertainty.{k}", raw[k], n)
    if "pose0" in raw:
        if not model.n_pose:
            raise ConfigError(f"uncertainty.pose0: model {model.name} has no pose")
        out["pose0"] = check_value(
            "uncertainty.pose0",
            raw["pose0"],
            "non-negative float or list of n non-negative floats",
            None,
            model.n_pose,
        )
    for k in ("q0", "qd0", "q_noise", "qd_noise"):
        out[k] = check_value(
            f"uncertainty.{k}",
            raw.get(k, UNCERTAINTY_KEYS[k].default),
            "non-negative float or list of n non-negative floats",
            None,
            n,
        )
    if (any(out["q_noise"]) or any(out["qd_noise"])) and cfg["simulation"]["mode"] != TimingMode.SAMPLED:
        raise ConfigError("uncertainty.q_noise: sensor noise needs simulation.mode = 'sampled'")
    rel = raw.get("tau_max_rel", UNCERTAINTY_KEYS["tau_max_rel"].default)
    out["tau_max_rel"] = check_value("uncertainty.tau_max_rel", rel, "non-negative float", None, None)
    if out["tau_max_rel"] >= 1:
        raise ConfigError("uncertainty.tau_max_rel: must be < 1")

    d = _table("uncertainty.disturbance", raw.get("disturbance", {}), DISTURBANCE_KEYS)
    dist: dict = {
        "include_base": check_value(
            "uncertainty.disturbance.include_base",
            d.get("include_base", DISTURBANCE_KEYS["include_base"].default),
            "boolean",
            None,
            None,
        )
    }
    if "bias" in d:
        dist["bias"] = channel_ranges("uncertainty.disturbance.bias", d["bias"], n, nonneg=False)
    if "multisine" in d:
        k = "uncertainty.disturbance.multisine"
        m = _table(k, d["multisine"], MULTISINE_KEYS)
        dist["multisine"] = {
            "modes": _count(f"{k}.modes", m.get("modes", MULTISINE_KEYS["modes"].default)),
            "amplitude": channel_ranges(f"{k}.amplitude", m.get("amplitude", MULTISINE_KEYS["amplitude"].default), n),
            "frequency": channel_ranges(f"{k}.frequency", m.get("frequency", MULTISINE_KEYS["frequency"].default), n),
        }
    if "steps" in d:
        k = "uncertainty.disturbance.steps"
        s = _table(k, d["steps"], STEP_KEYS)
        dist["steps"] = {
            "count": _count(f"{k}.count", s.get("count", STEP_KEYS["count"].default)),
            "height": channel_ranges(f"{k}.height", s.get("height", STEP_KEYS["height"].default), n, nonneg=False),
            "time": channel_ranges(f"{k}.time", s.get("time", [0.0, cfg["simulation"]["horizon"]]), n),
        }
    if "noise" in d:
        k = "uncertainty.disturbance.noise"
        s = _table(k, d["noise"], NOISE_KEYS)
        dist["noise"] = {
            "modes": _count(f"{k}.modes", s.get("modes", NOISE_KEYS["modes"].default)),
            "cutoff": channel_level(f"{k}.cutoff", s.get("cutoff", NOISE_KEYS["cutoff"].default), VEC_POS, n),
            "std": channel_level(f"{k}.std", s.get("std", NOISE_KEYS["std"].default), VEC_NONNEG, n),
        }
    out["disturbance"] = dist
    out.update(check_implementation_families(raw, cfg, n))
    return out


def _delay_range(key, v):
    if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and not isinstance(x, bool) for x in v)):
        raise ConfigError(f"{key}: expected a range [lo, hi] of whole control periods, got {v!r}")
    if not 0 <= v[0] <= v[1]:
        raise ConfigError(f"{key}: expected 0 <= lo <= hi, got {v!r}")
    return list(v)


def check_implementation_families(raw: dict, cfg: dict, n: int) -> dict:
    """The implementation families of ``[uncertainty]`` (see `mmjax.engine.sampling`): delays drawn
    uniformly among whole control periods [lo, hi], actuator bandwidths (rad/s) uniform in [lo, hi] (or
    one range per channel), sensor biases ± spread around ``simulation.q_bias`` / ``qd_bias``, and
    Gauss–Markov sensor noise (stationary std per channel, correlation time ``markov_time`` in s,
    default 0.1). Absent families are left out. Every one needs ``simulation.mode = "sampled"``."""
    out: dict = {}
    given = [k for k in IMPLEMENTATION_KEYS if k in raw]
    if given and cfg["simulation"]["mode"] != TimingMode.SAMPLED:
        raise ConfigError(f"uncertainty.{given[0]}: an implementation family needs simulation.mode = 'sampled'")
    for k in ("input_delay", "measurement_delay"):
        if k in raw:
            out[k] = _delay_range(f"uncertainty.{k}", raw[k])
    if "actuator_bandwidth" in raw:
        key = "uncertainty.actuator_bandwidth"
        out["actuator_bandwidth"] = ranges = channel_ranges(key, raw["actuator_bandwidth"], n)
        lowest = min(r[0] for r in ranges) if isinstance(ranges[0], list) else ranges[0]
        if lowest <= 0:
            raise ConfigError(f"{key}: bandwidths must be > 0 rad/s, got a range from {lowest:g}")
    for k in ("q_bias", "qd_bias", "q_markov", "qd_markov"):
        if k in raw:
            out[k] = check_value(
                f"uncertainty.{k}", raw[k], "non-negative float or list of n non-negative floats", None, n
            )
    if "q_markov" in out or "qd_markov" in out:
        time = raw.get("markov_time", UNCERTAINTY_KEYS["markov_time"].default)
        out["markov_time"] = check_value("uncertainty.markov_time", time, "positive float", None, None)
    elif "markov_time" in raw:
        raise ConfigError("uncertainty.markov_time: the correlation time of q_markov / qd_markov, which are not set")
    return out
