"""The config schema: sections, keys, kinds of values, defaults, and the checks of one value.

`SCHEMA` maps section -> key -> `Key` (kind, default, choices, unit, meaning). `check_value`
checks one value against its kind and returns it normalized (per-channel
vectors as lists of n floats); every error is a `ConfigError` naming the key
and what is allowed. Nothing here imports JAX.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from typing import Any

from mmjax.domain.choices import PathKind, ReferenceKind, TimingMode, VelocityEstimate, values
from mmjax.domain.params import NONNEGATIVE, POSITIVE


class ConfigError(ValueError):
    """A config value that is not allowed; the message names the key."""


# kinds of values
FLOAT, POS, NONNEG, INT_POS, STR, BOOL, VEC, VEC_POS, VEC_NONNEG, VEC_POS_INF, DICT = (
    "float",
    "positive float",
    "non-negative float",
    "positive integer",
    "string",
    "boolean",
    "float or list of n floats",
    "positive float or list of n positive floats",
    "non-negative float or list of n non-negative floats",
    "positive float (inf for none) or list of n of them",
    "table",
)
INT_NONNEG = "non-negative integer"
AUTO_INT_NONNEG, AUTO_INT_POS = '"auto" or a non-negative integer', '"auto" or a positive integer'
STRLIST = "list of strings"
LIST = "list of tables"
SEGMENT = '"auto" or a non-negative integer (steps per checkpoint)'
POSE_VEC = "list of n_pose floats (the model's pose)"

NONE = "—"  # the unit of a key that is dimensionless, a name, a switch or a table


class Key(tuple):
    """One config key, declared once: the triple ``(kind, default, choices)`` the checks unpack (kind of
    value; default, None: resolved elsewhere; allowed choices: a tuple, a registry's name such as "models",
    or None: any), with its `unit` (`NONE` for a dimensionless value, a count, a name or a switch) and its
    `meaning` in one line as attributes (the config reference and ``mmjax <job> --help`` print both)."""

    unit: str
    meaning: str

    def __new__(cls, kind: str, default: Any, choices: Any, unit: str, meaning: str):
        key = super().__new__(cls, (kind, default, choices))
        key.unit, key.meaning = unit, meaning
        return key

    kind = property(lambda self: self[0])
    default = property(lambda self: self[1])
    choices = property(lambda self: self[2])

    def __reduce__(self):
        return Key, (*self, self.unit, self.meaning)

    def __repr__(self) -> str:
        return f"Key{(*self, self.unit, self.meaning)!r}"


Q = "unit of q"  # per channel: m or rad on cart2link, rad on the wheels of diffdrive2link
QD = "unit of q̇"
TAU = "unit of τ"  # per channel: N or N m

# section -> key -> Key(kind, default, choices, unit, meaning)
SCHEMA: dict[str, dict[str, Key]] = {
    "run": {
        "name": Key(STR, "paper", None, NONE, "the run's name: results/<name>/ unless --out"),
        "seed": Key(INT_POS, 0, None, NONE, "the random seed: sample i draws from fold_in(key(seed), i)"),
    },
    "model": {
        "name": Key(STR, "cart2link", "models", NONE, "the robot (a registered model)"),
        "params": Key(DICT, {}, None, "SI", "overrides of the model's nominal physical parameters, name -> value"),
    },
    # the law's own options and parameters come on top (`law_keys`): SMC's switching, c1, k, h, eta, phi
    "controller": {
        "law": Key(STR, "smc", "controllers", NONE, "the control law (a registered controller)"),
        "allow_unstable": Key(BOOL, False, None, NONE, "run a law whose stability condition or sampled bound fails"),
    },
    # the observer's own parameters come on top: the NDO's bandwidth and L0
    "observer": {
        "kind": Key(STR, "ndo", "observers", NONE, "the disturbance observer (a registered observer; none: d̂ = 0)"),
    },
    "reference": {
        # default per model (Model.config_defaults): "path" for a mobile base
        "kind": Key(
            STR,
            "sine",
            values(ReferenceKind),
            NONE,
            "sine: q_d = offset + amplitude sin(ωt + phase); path; file: a planner's samples",
        ),
        # sines; with kind = "path" on the channels the base does not drive (the arm)
        "amplitude": Key(VEC, 1.0, None, Q, "amplitude of the reference sine per channel"),
        "frequency": Key(VEC_NONNEG, 1.0, None, "rad/s", "angular frequency of the reference sine per channel"),
        "phase": Key(VEC, 0.0, None, "rad", "phase of the reference sine per channel"),
        "offset": Key(VEC, 0.0, None, Q, "constant added to the reference sine per channel"),
        # kind = "path" (see mmjax.core.path)
        "path": Key(STR, "figure8", values(PathKind), NONE, "the base path (figure8: the lemniscate of Gerono)"),
        "speed": Key(POS, 0.5, None, "m/s", "the base's speed along the path (figure8: its mean)"),
        "size": Key(POS, 0.75, None, "m", "the circle's radius or the figure-eight's half-length"),
        "heading": Key(FLOAT, 0.0, None, "rad", "rotation of the path in the plane"),
        "ramp": Key(NONNEG, 1.0, None, "s", "the path's reference starts from rest over this time"),
        # kind = "file" (see mmjax.config.reference_file and mmjax.core.spline)
        "file": Key(STR, None, None, NONE, "a sampled q_d(t): CSV or NPZ, time (s) then one column per channel"),
        "spline": Key(
            STR,
            "not-a-knot",
            ("not-a-knot", "clamped", "natural"),
            NONE,
            "the cubic spline's end conditions (clamped: q̇_d = 0, natural: q̈_d = 0 at both ends)",
        ),
    },
    "disturbance": {
        "bias": Key(VEC, 5.0, None, TAU, "constant external disturbance per channel"),
        "sine_amplitude": Key(VEC, 0.15, None, TAU, "amplitude of the disturbance sine per channel"),
        "sine_frequency": Key(VEC_NONNEG, 1.0, None, "rad/s", "angular frequency of the disturbance sine"),
        "sine_phase": Key(VEC, 0.0, None, "rad", "phase of the disturbance sine"),
    },
    "simulation": {
        "dt": Key(POS, 1e-3, None, "s", "RK4 integration step"),
        "horizon": Key(POS, 10.0, None, "s", "simulated time (a whole number of steps dt)"),
        "mode": Key(
            STR, "continuous", values(TimingMode), NONE, "continuous: law in every RK4 stage; sampled: held over Ts"
        ),
        "control_period": Key(INT_POS, 1, None, "steps", "the sampled loop's period Ts in steps of dt"),
        "transient": Key(NONNEG, 5.0, None, "s", "start-up time excluded from the late metrics (*_late)"),
        "settle_tol": Key(POS, 1e-3, None, Q, "tolerance on |z1| of the settling time"),
        "q_bound": Key(POS, 1e3, None, Q, "a sample with |q| above this is diverged"),
        "qd_bound": Key(POS, 1e4, None, QD, "a sample with |q̇| above this is diverged"),
        "tau_max": Key(VEC_POS_INF, math.inf, None, TAU, "actuator limit |τ| ≤ tau_max per channel (inf: none)"),
        "dtype": Key(STR, "float64", ("float64", "float32"), NONE, "floating-point precision of the rollout"),
        # the loop as it is built (mode = "sampled"; see mmjax.core.implementation)
        "input_delay": Key(INT_NONNEG, 0, None, "control periods", "delay of the command before the actuators"),
        "measurement_delay": Key(INT_NONNEG, 0, None, "control periods", "delay of the measurement before the law"),
        "encoder_resolution": Key(VEC_NONNEG, 0.0, None, Q, "quantization step of the measured q (0: exact)"),
        "velocity": Key(STR, "measured", values(VelocityEstimate), NONE, "the q̇ the law takes: measured or from q"),
        "velocity_cutoff": Key(POS, 100.0, None, "rad/s", "cutoff of the velocity filter (velocity = filter)"),
        "actuator_bandwidth": Key(VEC_POS_INF, math.inf, None, "rad/s", "first-order actuator lag (inf: none)"),
        "q_bias": Key(VEC, 0.0, None, Q, "constant bias of the measured q"),
        "qd_bias": Key(VEC, 0.0, None, QD, "constant bias of the measured q̇"),
    },
    "initial": {
        "q": Key(VEC, 0.0, None, Q, "initial q per channel"),
        "qd": Key(VEC, 0.0, None, QD, "initial q̇ per channel"),
        # default: the reference's start pose (kind = "path": on the path) or the model's initial pose
        "pose": Key(POSE_VEC, None, None, "m, m, rad", "initial base pose [x, y, φ] of a model with a pose"),
    },
    "output": {
        "record_every": Key(INT_POS, 10, None, "steps", "trajectories (simulate, replay) keep every this many steps"),
        "compare_without_observer": Key(BOOL, True, None, NONE, "simulate also runs the law without its observer"),
    },
    "mc": {
        "samples": Key(INT_POS, 4096, None, "samples", "number of Monte Carlo samples (perturbed plants)"),
        "chunk_size": Key(INT_POS, 256, None, "samples", "samples per device and call, the journal's unit"),
        "observers": Key(STRLIST, ["ndo", "none"], "observers", NONE, "observer variants of the configured law"),
        # or (controller, observer) pairs on the same samples: see mmjax.config.validation.check_variants
        "variants": Key(LIST, [], None, NONE, "(controller, observer) pairs run on the same samples, instead"),
        "failure": Key(STR, "rms_total_late > 1e-3", None, NONE, "'<metric>[<channel>] <op> <threshold>', and, or"),
        # a bounded STL formula over the recorded signals (mmjax.domain.stl; "" = none); when set, every rollout
        # also yields the metric robustness, and mc.failure (unless given) becomes "robustness < 0"
        "requirement": Key(STR, "", None, NONE, "STL requirement, e.g. 'G[1,2](abs(z1[0]) < 1e-3)' (\"\": none)"),
        "smooth_temperature": Key(
            POS, 1e-4, None, "units of the robustness", "log-sum-exp min/max of the robustness in gradient programs"
        ),
        "confidence": Key(POS, 0.95, None, NONE, "confidence level of the Clopper–Pearson intervals"),
        # stopping early (mmjax.analysis.sequential.precise_enough), checked after each chunk; mc.samples the most
        "half_width": Key(POS, None, None, NONE, "stop once each variant's P(failure) interval is narrower than ±this"),
        "target_cov": Key(POS, None, None, NONE, "stop once each variant's P(failure) estimate has a CoV below this"),
    },
}

# sections that accept a bare value as shorthand for one key: --set model=diffdrive2link
PRIMARY_KEY = {"model": "name", "observer": "kind", "reference": "kind"}


# a law parameter's sign and shape -> the kind of its config value
PARAM_KINDS = {
    (POSITIVE, True): VEC_POS,
    (NONNEGATIVE, True): VEC_NONNEG,
    (None, True): VEC,
    (POSITIVE, False): POS,
    (NONNEGATIVE, False): NONNEG,
    (None, False): FLOAT,
}


def law_keys(law) -> dict[str, Key]:
    """The config keys of a law's options and parameters: key -> `Key`, as `SCHEMA`, with the unit and
    meaning the law declares (a derived parameter's default is None: resolved by the engine, see
    `mmjax.domain.params.Param`)."""
    keys = {o.name: Key(STR, o.default, o.choices, NONE, o.doc) for o in law.options}
    for p in law.params:
        sign = p.sign if p.sign in (POSITIVE, NONNEGATIVE) else None
        kind = PARAM_KINDS[sign, p.per_channel]
        keys[p.name] = Key(kind, None if p.derived else p.default, None, p.unit or NONE, p.doc)
    return keys


def default_config() -> dict:
    """The paper's scenario, unresolved (vectors still scalars where given so)."""
    return {sec: {k: copy.deepcopy(v.default) for k, v in keys.items()} for sec, keys in SCHEMA.items()}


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


def check_table(name: str, raw, schema: Mapping[str, Key]) -> dict:
    """A section of fixed keys (``[worst]``, ``[sensitivity]``, ``[rare]``) checked against `schema`
    (key -> `Key`), defaults filled in; a None default stays None (resolved later)."""
    raw = {} if raw is None else raw
    if not isinstance(raw, Mapping):
        fail(name, f"expected a table, got {raw!r}")
    for k in raw:
        if k not in schema:
            fail(f"{name}.{k}", f"unknown key; allowed: {sorted(schema)}")
    out: dict[str, Any] = {}
    for k, key in schema.items():
        v = raw.get(k, key.default)
        out[k] = None if v is None else check_value(f"{name}.{k}", v, key.kind, key.choices, None)
    return out


def step_count(duration: float, dt: float, key: str) -> int:
    """round(duration / dt), refusing a duration that is not a whole number of steps (names `key`)."""
    steps = duration / dt
    if steps < 1 - 1e-9:
        fail(key, f"must be at least one step dt = {dt:g} s, got {duration:g} s")
    if abs(steps - round(steps)) > 1e-6 * max(steps, 1):
        n = math.floor(steps)
        fail(
            key,
            f"must be a whole number of steps dt = {dt:g} s, got {duration:g} s "
            f"(= {steps:.6g} steps; e.g. {n * dt:g} or {(n + 1) * dt:g})",
        )
    return round(steps)


def window_steps(duration: float, dt: float) -> int:
    """Steps in a window that need not be whole (the transient): round(duration / dt)."""
    return round(duration / dt)
