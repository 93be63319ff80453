"""Validation of the ``[uncertainty]`` section (what each Monte Carlo sample draws).

The families and their keys are described in `mmjax.engine.sampling`, which
draws them. Errors name the key and what is allowed.
"""

from __future__ import annotations

from mmjax.config.dependence import MARGINAL_KEYS, NEW_MARGINALS, check_correlation, check_marginal
from mmjax.config.schema import ConfigError, check_value
from mmjax.domain.choices import TimingMode

DISTRIBUTIONS = ("fixed", "uniform", "normal", "lognormal", *NEW_MARGINALS)
# the implementation families (simulation.mode = "sampled"; see mmjax.core.implementation)
IMPLEMENTATION_KEYS = ("input_delay", "measurement_delay", "actuator_bandwidth", "q_bias", "qd_bias",
                       "q_markov", "qd_markov", "markov_time")  # fmt: skip
_TOP_KEYS = ("params", "payload", "viscous", "coulomb", "q0", "qd0", "q_noise", "qd_noise",
             "tau_max_rel", "disturbance", "pose0", "correlation", *IMPLEMENTATION_KEYS)  # fmt: skip
_DIST_KEYS = ("include_base", "bias", "multisine", "steps", "noise")


def _range(key, v, nonneg=True):
    if not (isinstance(v, list) and len(v) == 2):
        raise ConfigError(f"{key}: expected a range [lo, hi], got {v!r}")
    lo, hi = (check_value(f"{key}[{i}]", x, "non-negative float" if nonneg else "float", None, None)
              for i, x in enumerate(v))  # fmt: skip
    if hi < lo:
        raise ConfigError(f"{key}: expected lo <= hi, got {v!r}")
    return [lo, hi]


def channel_ranges(key, v, n):
    """One range [lo, hi] for every channel, or one per channel ([[lo, hi], ...], n of them)."""
    if isinstance(v, list) and v and all(isinstance(x, list) for x in v):  # per channel
        if len(v) != n:
            raise ConfigError(f"{key}: expected [lo, hi] or {n} of them (one per channel), got {len(v)}")
        return [_range(f"{key}[{i}]", x) for i, x in enumerate(v)]
    return _range(key, v)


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
    raw = _table("uncertainty", dict(raw or {}), _TOP_KEYS)
    n = model.n
    out: dict = {}
    names = model.param_names()
    params = {}
    for name, spec in _table("uncertainty.params", raw.get("params", {}), names).items():
        key = f"uncertainty.params.{name}"
        spec = _table(key, spec, ("dist", "rel", "sigma", "trunc", *MARGINAL_KEYS))
        dist = check_value(f"{key}.dist", spec.get("dist", "uniform"), "string", DISTRIBUTIONS, None)
        res = {"dist": dist}
        if dist in ("uniform", "normal"):
            if "rel" not in spec:
                raise ConfigError(f"{key}.rel: required for dist = {dist!r} (relative half-range or σ)")
            res["rel"] = check_value(f"{key}.rel", spec["rel"], "non-negative float", None, None)
            if dist == "uniform" and res["rel"] >= 1:
                raise ConfigError(f"{key}.rel: must be < 1 so the parameter stays positive, got {res['rel']}")
            if dist == "normal":
                res["trunc"] = check_value(f"{key}.trunc", spec.get("trunc", 2.0), "positive float", None, None)
                if res["rel"] * res["trunc"] >= 1:
                    raise ConfigError(f"{key}: rel·trunc must be < 1 so the parameter stays positive")
        if dist == "lognormal":
            if "sigma" not in spec:
                raise ConfigError(f"{key}.sigma: required for dist = 'lognormal' (σ of the log)")
            res["sigma"] = check_value(f"{key}.sigma", spec["sigma"], "non-negative float", None, None)
        res.update(check_marginal(key, dist, spec))  # beta, triangular, data (`mmjax.config.dependence`)
        params[name] = res
    out["params"] = params
    if "payload" in raw:
        if model.with_payload is None:
            raise ConfigError(f"uncertainty.payload: model {model.name} has no end effector")
        out["payload"] = _range("uncertainty.payload", raw["payload"])
    if "correlation" in raw:
        out["correlation"] = check_correlation(raw["correlation"], params, out.get("payload"))
    for k in ("viscous", "coulomb"):
        if k in raw:
            out[k] = channel_ranges(f"uncertainty.{k}", raw[k], n)
    if "pose0" in raw:
        if not model.n_pose:
            raise ConfigError(f"uncertainty.pose0: model {model.name} has no pose")
        out["pose0"] = check_value(
            "uncertainty.pose0", raw["pose0"],
            "non-negative float or list of n non-negative floats", None, model.n_pose,
        )  # fmt: skip
    for k in ("q0", "qd0", "q_noise", "qd_noise"):
        out[k] = check_value(
            f"uncertainty.{k}",
            raw.get(k, 0.0),
            "non-negative float or list of n non-negative floats",
            None,
            n,
        )
    if (any(out["q_noise"]) or any(out["qd_noise"])) and cfg["simulation"]["mode"] != TimingMode.SAMPLED:
        raise ConfigError("uncertainty.q_noise: sensor noise needs simulation.mode = 'sampled'")
    out["tau_max_rel"] = check_value(
        "uncertainty.tau_max_rel", raw.get("tau_max_rel", 0.0), "non-negative float", None, None
    )
    if out["tau_max_rel"] >= 1:
        raise ConfigError("uncertainty.tau_max_rel: must be < 1")

    d = _table("uncertainty.disturbance", raw.get("disturbance", {}), _DIST_KEYS)
    dist: dict = {
        "include_base": check_value(
            "uncertainty.disturbance.include_base",
            d.get("include_base", True),
            "boolean",
            None,
            None,
        )
    }
    if "bias" in d:
        dist["bias"] = _range("uncertainty.disturbance.bias", d["bias"], nonneg=False)
    if "multisine" in d:
        k = "uncertainty.disturbance.multisine"
        m = _table(k, d["multisine"], ("modes", "amplitude", "frequency"))
        dist["multisine"] = {
            "modes": _count(f"{k}.modes", m.get("modes", 3)),
            "amplitude": _range(f"{k}.amplitude", m.get("amplitude", [0.0, 1.0])),
            "frequency": _range(f"{k}.frequency", m.get("frequency", [0.5, 5.0])),
        }
    if "steps" in d:
        k = "uncertainty.disturbance.steps"
        s = _table(k, d["steps"], ("count", "height", "time"))
        dist["steps"] = {
            "count": _count(f"{k}.count", s.get("count", 1)),
            "height": _range(f"{k}.height", s.get("height", [-1.0, 1.0]), nonneg=False),
            "time": _range(f"{k}.time", s.get("time", [0.0, cfg["simulation"]["horizon"]])),
        }
    if "noise" in d:
        k = "uncertainty.disturbance.noise"
        s = _table(k, d["noise"], ("modes", "cutoff", "std"))
        dist["noise"] = {
            "modes": _count(f"{k}.modes", s.get("modes", 16)),
            "cutoff": check_value(f"{k}.cutoff", s.get("cutoff", 10.0), "positive float", None, None),
            "std": check_value(f"{k}.std", s.get("std", 0.1), "non-negative float", None, None),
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
            out[k] = check_value(f"uncertainty.{k}", raw[k], "non-negative float or list of n non-negative floats",
                                 None, n)  # fmt: skip
    if "q_markov" in out or "qd_markov" in out:
        out["markov_time"] = check_value("uncertainty.markov_time", raw.get("markov_time", 0.1), "positive float",
                                         None, None)  # fmt: skip
    elif "markov_time" in raw:
        raise ConfigError("uncertainty.markov_time: the correlation time of q_markov / qd_markov, which are not set")
    return out
