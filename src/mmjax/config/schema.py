"""The config schema: sections, keys, kinds of values, defaults, and the checks of one value.

`SCHEMA` maps section -> key -> (kind, default, choices). `check_value`
checks one value against its kind and returns it normalized (per-channel
vectors as lists of n floats); every error is a `ConfigError` naming the key
and what is allowed. Nothing here imports JAX.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping

from mmjax.domain.choices import PathKind, ReferenceKind, TimingMode, VelocityEstimate, values
from mmjax.domain.params import NONNEGATIVE, POSITIVE


class ConfigError(ValueError):
    """A config value that is not allowed; the message names the key."""


# kinds of values
FLOAT, POS, NONNEG, INT_POS, STR, BOOL, VEC, VEC_POS, VEC_NONNEG, VEC_POS_INF, DICT = (
    "float", "positive float", "non-negative float", "positive integer", "string", "boolean",
    "float or list of n floats", "positive float or list of n positive floats",
    "non-negative float or list of n non-negative floats",
    "positive float (inf for none) or list of n of them", "table",
)  # fmt: skip
INT_NONNEG = "non-negative integer"
AUTO_INT_NONNEG, AUTO_INT_POS = '"auto" or a non-negative integer', '"auto" or a positive integer'
STRLIST = "list of strings"
LIST = "list of tables"
SEGMENT = '"auto" or a non-negative integer (steps per checkpoint)'
POSE_VEC = "list of n_pose floats (the model's pose)"

# section -> key -> (kind, default, choices or None)
SCHEMA: dict[str, dict[str, tuple]] = {
    "run": {
        "name": (STR, "paper", None),
        "seed": (INT_POS, 0, None),
    },
    "model": {
        "name": (STR, "cart2link", "models"),
        "params": (DICT, {}, None),
    },
    # the law's own options and parameters come on top (`law_keys`): SMC's switching, c1, k, h, eta, phi
    "controller": {
        "law": (STR, "smc", "controllers"),
        "allow_unstable": (BOOL, False, None),
    },
    # the observer's own parameters come on top: the NDO's bandwidth and L0
    "observer": {
        "kind": (STR, "ndo", "observers"),
    },
    "reference": {
        # default per model (Model.config_defaults): "path" for a mobile base
        "kind": (STR, "sine", values(ReferenceKind)),
        # sines; with kind = "path" on the channels the base does not drive (the arm)
        "amplitude": (VEC, 1.0, None),
        "frequency": (VEC_NONNEG, 1.0, None),
        "phase": (VEC, 0.0, None),
        "offset": (VEC, 0.0, None),
        # kind = "path" (see mmjax.core.path): base path, speed (m/s; figure8: mean),
        # size (m: circle radius, figure8 half-length), heading (rad), ramp (s, start from rest)
        "path": (STR, "figure8", values(PathKind)),
        "speed": (POS, 0.5, None),
        "size": (POS, 0.75, None),
        "heading": (FLOAT, 0.0, None),
        "ramp": (NONNEG, 1.0, None),
    },
    "disturbance": {
        "bias": (VEC, 5.0, None),
        "sine_amplitude": (VEC, 0.15, None),
        "sine_frequency": (VEC_NONNEG, 1.0, None),
        "sine_phase": (VEC, 0.0, None),
    },
    "simulation": {
        "dt": (POS, 1e-3, None),
        "horizon": (POS, 10.0, None),
        "mode": (STR, "continuous", values(TimingMode)),
        "control_period": (INT_POS, 1, None),
        "transient": (NONNEG, 5.0, None),
        "settle_tol": (POS, 1e-3, None),
        "q_bound": (POS, 1e3, None),
        "qd_bound": (POS, 1e4, None),
        "tau_max": (VEC_POS_INF, math.inf, None),
        "dtype": (STR, "float64", ("float64", "float32")),
        # the loop as it is built (mode = "sampled"; see mmjax.core.implementation): delays in control
        # periods, encoder resolution (units of q, 0: exact), velocity estimate and its low-pass cutoff
        # (rad/s), actuator bandwidth (rad/s, inf: instantaneous), constant sensor biases
        "input_delay": (INT_NONNEG, 0, None),
        "measurement_delay": (INT_NONNEG, 0, None),
        "encoder_resolution": (VEC_NONNEG, 0.0, None),
        "velocity": (STR, "measured", values(VelocityEstimate)),
        "velocity_cutoff": (POS, 100.0, None),
        "actuator_bandwidth": (VEC_POS_INF, math.inf, None),
        "q_bias": (VEC, 0.0, None),
        "qd_bias": (VEC, 0.0, None),
    },
    "initial": {
        "q": (VEC, 0.0, None),
        "qd": (VEC, 0.0, None),
        # models with a pose: [x (m), y (m), φ (rad)]; default the reference's start pose
        # (kind = "path": on the path) or the model's initial pose
        "pose": (POSE_VEC, None, None),
    },
    "output": {
        "record_every": (INT_POS, 10, None),
        "compare_without_observer": (BOOL, True, None),
    },
    "mc": {
        "samples": (INT_POS, 4096, None),
        "chunk_size": (INT_POS, 256, None),  # samples (rows) per device per call: 256 stay in cache
        "observers": (STRLIST, ["ndo", "none"], "observers"),  # observer variants of the configured law
        # or (controller, observer) pairs on the same samples: see mmjax.config.validation.check_variants
        "variants": (LIST, [], None),
        # failure spec for P(failure): "<metric>[<channel>] <op> <threshold>"
        "failure": (STR, "rms_total_late > 1e-3", None),
        "confidence": (POS, 0.95, None),
    },
}

# sections that accept a bare value as shorthand for one key: --set model=diffdrive2link
PRIMARY_KEY = {"model": "name", "observer": "kind", "reference": "kind"}


# a law parameter's sign and shape -> the kind of its config value
PARAM_KINDS = {(POSITIVE, True): VEC_POS, (NONNEGATIVE, True): VEC_NONNEG, (None, True): VEC,
               (POSITIVE, False): POS, (NONNEGATIVE, False): NONNEG, (None, False): FLOAT}  # fmt: skip


def law_keys(law) -> dict[str, tuple]:
    """The config keys of a law's options and parameters: key -> (kind, default, choices), as `SCHEMA`
    (a derived parameter's default is None: resolved by the engine, see `mmjax.domain.params.Param`)."""
    keys = {o.name: (STR, o.default, o.choices) for o in law.options}
    for p in law.params:
        sign = p.sign if p.sign in (POSITIVE, NONNEGATIVE) else None
        keys[p.name] = (PARAM_KINDS[sign, p.per_channel], None if p.derived else p.default, None)
    return keys


def default_config() -> dict:
    """The paper's scenario, unresolved (vectors still scalars where given so)."""
    return {sec: {k: copy.deepcopy(v[1]) for k, v in keys.items()} for sec, keys in SCHEMA.items()}


def fail(key, msg):
    """Raise `ConfigError` for `key`."""
    raise ConfigError(f"{key}: {msg}")


def is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_scalar(key, v, kind):
    """A finite number of `kind` (positive, non-negative, ...) as float."""
    if not is_number(v):
        fail(key, f"expected a number, got {type(v).__name__} {v!r}")
    v = float(v)
    if math.isnan(v):
        fail(key, "NaN is not allowed")
    if kind in (POS, VEC_POS) and not (v > 0 and math.isfinite(v)):
        fail(key, f"must be a positive finite number, got {v}")
    if kind in (NONNEG, VEC_NONNEG) and not (v >= 0 and math.isfinite(v)):
        fail(key, f"must be a non-negative finite number, got {v}")
    if kind == VEC_POS_INF and not v > 0:
        fail(key, f"must be positive (inf for no limit), got {v}")
    if kind in (FLOAT, VEC) and not math.isfinite(v):
        fail(key, f"must be finite, got {v}")
    return v


def check_value(key: str, v, kind: str, choices, n: int | None):
    """Check one value against its kind; returns it normalized (vectors as lists of n floats)."""
    if kind == STR:
        if not isinstance(v, str):
            fail(key, f"expected a string, got {type(v).__name__} {v!r}")
        if choices is not None and v not in choices:
            fail(key, f"{v!r} is not allowed; allowed: {sorted(choices)}")
        return v
    if kind == STRLIST:
        if not (isinstance(v, list) and v and all(isinstance(x, str) for x in v)):
            fail(key, f"expected a non-empty list of strings, got {v!r}")
        for x in v:
            if choices is not None and x not in choices:
                fail(key, f"{x!r} is not allowed; allowed: {sorted(choices)}")
        if len(set(v)) != len(v):
            fail(key, f"duplicates in {v!r}")
        return list(v)
    if kind == BOOL:
        if not isinstance(v, bool):
            fail(key, f"expected true or false, got {v!r}")
        return v
    if kind in (INT_NONNEG, "int0"):  # "int0": how the [worst] and [tune] schemas spell it
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            fail(key, f"expected a non-negative integer, got {v!r}")
        return v
    if kind in (AUTO_INT_NONNEG, AUTO_INT_POS):
        least = 0 if kind == AUTO_INT_NONNEG else 1
        if v != "auto" and (not isinstance(v, int) or isinstance(v, bool) or v < least):
            fail(key, f"expected {kind}, got {v!r}")
        return v
    if kind == INT_POS:
        if not isinstance(v, int) or isinstance(v, bool) or v < (0 if key.endswith("seed") else 1):
            allowed = "a non-negative integer" if key.endswith("seed") else "a positive integer"
            fail(key, f"expected {allowed}, got {v!r}")
        return v
    if kind == SEGMENT:
        if v != "auto" and (not isinstance(v, int) or isinstance(v, bool) or v < 0):
            fail(key, f"expected {SEGMENT}, got {v!r}")
        return v
    if kind == DICT:
        if not isinstance(v, Mapping):
            fail(key, f"expected a table, got {v!r}")
        return dict(v)
    if kind in (FLOAT, POS, NONNEG):
        return check_scalar(key, v, kind)
    # vectors
    if isinstance(v, list):
        if n is not None and len(v) != n:
            fail(key, f"expected a number or a list of {n} numbers (one per channel), got {len(v)}")
        return [check_scalar(f"{key}[{i}]", x, kind) for i, x in enumerate(v)]
    x = check_scalar(key, v, kind)
    return [x] * n if n is not None else x


def check_table(name: str, raw, schema: Mapping[str, tuple]) -> dict:
    """A section of fixed keys (``[worst]``, ``[sensitivity]``, ``[rare]``) checked against `schema`
    (key -> (kind, default, choices)), defaults filled in; a None default stays None (resolved later)."""
    raw = {} if raw is None else raw
    if not isinstance(raw, Mapping):
        fail(name, f"expected a table, got {raw!r}")
    for k in raw:
        if k not in schema:
            fail(f"{name}.{k}", f"unknown key; allowed: {sorted(schema)}")
    out = {}
    for k, (kind, default, choices) in schema.items():
        v = raw.get(k, default)
        out[k] = None if v is None else check_value(f"{name}.{k}", v, kind, choices, None)
    return out


def step_count(duration: float, dt: float, key: str) -> int:
    """round(duration / dt), refusing a duration that is not a whole number of steps (names `key`)."""
    steps = duration / dt
    if steps < 1 - 1e-9:
        fail(key, f"must be at least one step dt = {dt:g} s, got {duration:g} s")
    if abs(steps - round(steps)) > 1e-6 * max(steps, 1):
        n = math.floor(steps)
        fail(key, f"must be a whole number of steps dt = {dt:g} s, got {duration:g} s "
                  f"(= {steps:.6g} steps; e.g. {n * dt:g} or {(n + 1) * dt:g})")  # fmt: skip
    return round(steps)


def window_steps(duration: float, dt: float) -> int:
    """Steps in a window that need not be whole (the transient): round(duration / dt)."""
    return round(duration / dt)
