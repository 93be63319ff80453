"""Run configuration: TOML in, validated frozen config out, refused before anything compiles.

A config is a nested dict of sections (see `SCHEMA`). `load_config` reads a
TOML file, `apply_overrides` applies ``--set section.key=value`` strings, and
`validate` checks every key, type and range, merges the defaults and returns
the resolved config (a plain dict, JSON-serializable, stored in every results
file). Errors are `ConfigError` naming the key and what is allowed.

The default config is the paper's scenario (SPEC): cart2link, zero initial
state, q_d,i = sin t, d_i = 5 + 0.15 sin t, 10 s, RK4 with dt = 1 ms.
"""

from __future__ import annotations

import copy
import json
import math
import tomllib
from collections.abc import Mapping
from typing import Any

from mmjax.core.control import SWITCHING
from mmjax.core.models import MODELS
from mmjax.core.observer import OBSERVERS
from mmjax.core.path import PATHS
from mmjax.core.reference import REFERENCES


class ConfigError(ValueError):
    """A config value that is not allowed; the message names the key."""


# kinds of values
FLOAT, POS, NONNEG, INT_POS, STR, BOOL, VEC, VEC_POS, VEC_NONNEG, VEC_POS_INF, DICT = (
    "float", "positive float", "non-negative float", "positive integer", "string", "boolean",
    "float or list of n floats", "positive float or list of n positive floats",
    "non-negative float or list of n non-negative floats",
    "positive float (inf for none) or list of n of them", "table",
)  # fmt: skip
STRLIST = "list of strings"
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
    "controller": {
        "switching": (STR, "sat", tuple(SWITCHING)),
        "c1": (VEC_POS, 5.0, None),
        "k": (VEC_NONNEG, 5.0, None),
        "h": (VEC_POS, 20.0, None),
        "eta": (VEC_NONNEG, 0.5, None),
        "phi": (VEC_POS, 0.05, None),
        "allow_unstable": (BOOL, False, None),
    },
    "observer": {
        "kind": (STR, "ndo", tuple(OBSERVERS)),
        # L0 = bandwidth · diag(M̂(q0)) unless L0 is given explicitly
        "bandwidth": (POS, 80.0, None),
        "L0": (VEC_POS, None, None),
    },
    "reference": {
        # default per model (Model.config_defaults): "path" for a mobile base
        "kind": (STR, "sine", tuple(REFERENCES)),
        # sines; with kind = "path" on the channels the base does not drive (the arm)
        "amplitude": (VEC, 1.0, None),
        "frequency": (VEC_NONNEG, 1.0, None),
        "phase": (VEC, 0.0, None),
        "offset": (VEC, 0.0, None),
        # kind = "path" (see mmjax.path): base path, speed (m/s; figure8: mean),
        # size (m: circle radius, figure8 half-length), heading (rad), ramp (s, start from rest)
        "path": (STR, "figure8", PATHS),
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
        "mode": (STR, "continuous", ("continuous", "sampled")),
        "control_period": (INT_POS, 1, None),
        "transient": (NONNEG, 5.0, None),
        "settle_tol": (POS, 1e-3, None),
        "q_bound": (POS, 1e3, None),
        "qd_bound": (POS, 1e4, None),
        "tau_max": (VEC_POS_INF, math.inf, None),
        "dtype": (STR, "float64", ("float64", "float32")),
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
        "chunk_size": (INT_POS, 512, None),
        "observers": (STRLIST, ["ndo", "none"], tuple(OBSERVERS)),
        # failure spec for P(failure): "<metric>[<channel>] <op> <threshold>"
        "failure": (STR, "rms_total_late > 1e-3", None),
        "confidence": (POS, 0.95, None),
    },
}

# sections that accept a bare value as shorthand for one key: --set model=diffdrive2link
PRIMARY_KEY = {"model": "name", "observer": "kind", "reference": "kind"}

# sections other modules add (Monte Carlo uncertainty, sweeps, tuning) register here
EXTRA_SECTIONS: dict[str, Any] = {}


def _load_extensions():
    """Import the modules that add config sections (they register in EXTRA_SECTIONS)."""
    from mmjax import uncertainty  # noqa: F401  ([uncertainty])
    from mmjax.jobs import sweep_design  # noqa: F401  ([sweep], after [uncertainty]: its scales are checked against it)
    from mmjax.jobs import tune  # noqa: F401  ([tune])


def default_config() -> dict:
    """The paper's scenario, unresolved (vectors still scalars where given so)."""
    return {sec: {k: copy.deepcopy(v[1]) for k, v in keys.items()} for sec, keys in SCHEMA.items()}


def load_config(path) -> dict:
    """Read a TOML file into a raw (unvalidated) config dict."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read config: {e.strerror}") from None


def _parse_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word is a string: observer.kind=none


def apply_overrides(raw: Mapping, overrides: list[str] | None) -> dict:
    """Apply ``section.key=value`` strings (value in TOML syntax; bare words are strings)."""
    cfg = copy.deepcopy(dict(raw))
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        key, text = item.split("=", 1)
        key = key.strip()
        value = _parse_value(text.strip())
        parts = key.split(".")
        if len(parts) == 1 and parts[0] in PRIMARY_KEY:
            parts = [parts[0], PRIMARY_KEY[parts[0]]]
        node = cfg
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set {key}: {p!r} is not a section")
        node[parts[-1]] = value
    return cfg


def _fail(key, msg):
    raise ConfigError(f"{key}: {msg}")


def _is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_scalar(key, v, kind):
    if not _is_num(v):
        _fail(key, f"expected a number, got {type(v).__name__} {v!r}")
    v = float(v)
    if math.isnan(v):
        _fail(key, "NaN is not allowed")
    if kind in (POS, VEC_POS) and not (v > 0 and math.isfinite(v)):
        _fail(key, f"must be a positive finite number, got {v}")
    if kind in (NONNEG, VEC_NONNEG) and not (v >= 0 and math.isfinite(v)):
        _fail(key, f"must be a non-negative finite number, got {v}")
    if kind == VEC_POS_INF and not v > 0:
        _fail(key, f"must be positive (inf for no limit), got {v}")
    if kind in (FLOAT, VEC) and not math.isfinite(v):
        _fail(key, f"must be finite, got {v}")
    return v


def check_value(key: str, v, kind: str, choices, n: int | None):
    """Check one value against its kind; returns it normalized (vectors as lists of n floats)."""
    if kind == STR:
        if not isinstance(v, str):
            _fail(key, f"expected a string, got {type(v).__name__} {v!r}")
        if choices is not None and v not in choices:
            _fail(key, f"{v!r} is not allowed; allowed: {sorted(choices)}")
        return v
    if kind == STRLIST:
        if not (isinstance(v, list) and v and all(isinstance(x, str) for x in v)):
            _fail(key, f"expected a non-empty list of strings, got {v!r}")
        for x in v:
            if choices is not None and x not in choices:
                _fail(key, f"{x!r} is not allowed; allowed: {sorted(choices)}")
        if len(set(v)) != len(v):
            _fail(key, f"duplicates in {v!r}")
        return list(v)
    if kind == BOOL:
        if not isinstance(v, bool):
            _fail(key, f"expected true or false, got {v!r}")
        return v
    if kind == INT_POS:
        if not isinstance(v, int) or isinstance(v, bool) or v < (0 if key.endswith("seed") else 1):
            allowed = "a non-negative integer" if key.endswith("seed") else "a positive integer"
            _fail(key, f"expected {allowed}, got {v!r}")
        return v
    if kind == DICT:
        if not isinstance(v, Mapping):
            _fail(key, f"expected a table, got {v!r}")
        return dict(v)
    if kind in (FLOAT, POS, NONNEG):
        return _check_scalar(key, v, kind)
    # vectors
    if isinstance(v, list):
        if n is not None and len(v) != n:
            _fail(key, f"expected a number or a list of {n} numbers (one per channel), got {len(v)}")
        return [_check_scalar(f"{key}[{i}]", x, kind) for i, x in enumerate(v)]
    x = _check_scalar(key, v, kind)
    return [x] * n if n is not None else x


def validate(raw: Mapping | None = None) -> dict:
    """Merge `raw` over the defaults, check everything, resolve vectors; returns the config.

    Raises:
        ConfigError: naming the first offending key and what is allowed.
    """
    raw = dict(raw or {})
    _load_extensions()
    allowed_sections = set(SCHEMA) | set(EXTRA_SECTIONS)
    for sec in raw:
        if sec not in allowed_sections:
            _fail(sec, f"unknown section; allowed: {sorted(allowed_sections)}")
        if not isinstance(raw[sec], Mapping):
            _fail(sec, f"expected a table of keys, got {raw[sec]!r}")

    model_name = raw.get("model", {}).get("name", SCHEMA["model"]["name"][1])
    if model_name not in MODELS:
        _fail("model.name", f"{model_name!r} is not allowed; allowed: {sorted(MODELS)}")
    model = MODELS[model_name]
    n = model.n

    cfg: dict[str, Any] = {}
    for sec, keys in SCHEMA.items():
        given = dict(raw.get(sec, {}))
        for k in given:
            if k not in keys:
                _fail(f"{sec}.{k}", f"unknown key; allowed: {sorted(keys)}")
        out = {}
        model_defaults = model.config_defaults.get(sec, {})
        for k, (kind, default, choices) in keys.items():
            v = given.get(k, copy.deepcopy(model_defaults.get(k, default)))
            if v is None:
                out[k] = None
                continue
            if choices == "models":
                choices = tuple(MODELS)
            if kind == POSE_VEC:
                if not model.n_pose:
                    _fail(f"{sec}.{k}", f"model {model_name} has no pose")
                out[k] = check_value(f"{sec}.{k}", v, VEC, None, model.n_pose)
                continue
            out[k] = check_value(f"{sec}.{k}", v, kind, choices, n)
        cfg[sec] = out
    if cfg["reference"]["kind"] == "path" and model.base_map is None:
        allowed = sorted(m for m, mod in MODELS.items() if mod.base_map is not None)
        _fail(
            "reference.kind",
            f"'path' drives a mobile base along a path; model {model_name} has none "
            f"(no Model.base_map). Models with a mobile base: {allowed}",
        )

    # physical parameters: known names, positive (g may be 0)
    names = model.param_names()
    params = {}
    for k, v in cfg["model"]["params"].items():
        if k not in names:
            _fail(f"model.params.{k}", f"unknown parameter of {model_name}; allowed: {list(names)}")
        kind = NONNEG if k == "g" else POS
        params[k] = _check_scalar(f"model.params.{k}", v, kind)
    cfg["model"]["params"] = params

    sim = cfg["simulation"]
    steps = sim["horizon"] / sim["dt"]
    if abs(steps - round(steps)) > 1e-6 * max(steps, 1):
        _fail(
            "simulation.horizon",
            f"must be a whole number of steps dt={sim['dt']}, got {sim['horizon']}",
        )
    n_steps = round(steps)
    if sim["transient"] >= sim["horizon"]:
        _fail("simulation.transient", f"must be shorter than the horizon {sim['horizon']} s")
    if sim["mode"] == "sampled" and n_steps % sim["control_period"]:
        _fail("simulation.control_period", f"must divide the number of steps {n_steps}")
    every = cfg["output"]["record_every"]
    if n_steps % every:
        _fail("output.record_every", f"must divide the number of steps {n_steps}")

    _check_stability(cfg["controller"])
    _check_failure_spec(cfg["mc"]["failure"], model)
    if not 0 < cfg["mc"]["confidence"] < 1:
        _fail("mc.confidence", f"must be in (0, 1), got {cfg['mc']['confidence']}")

    for sec, checker in EXTRA_SECTIONS.items():
        cfg[sec] = checker(raw.get(sec), cfg, model)
    return cfg


def _check_stability(ctrl: dict):
    c1, k, h = ctrl["c1"], ctrl["k"], ctrl["h"]
    bad = [i for i in range(len(c1)) if not (h[i] * (c1[i] + k[i]) > 0.25)]
    if bad and not ctrl["allow_unstable"]:
        i = bad[0]
        _fail(
            "controller",
            f"stability condition h (c1 + k) > 1/4 fails on channel {i}: "
            f"h={h[i]}, c1={c1[i]}, k={k[i]} gives {h[i] * (c1[i] + k[i]):.4g}. "
            "V2 = ½z1² + ½s² decreases only if Q = [[c1 + h k², h k − ½], [h k − ½, h]] is "
            "positive definite, i.e. h > 0 and h (c1 + k) > 1/4. Raise h, c1 or k, or set "
            "controller.allow_unstable = true to run it anyway.",
        )


def _check_failure_spec(text: str, model):
    from mmjax.core.metrics import POSE_METRICS
    from mmjax.analysis.statistics import FailureSpec

    try:
        spec = FailureSpec.parse(text, channels=model.channels)
    except ValueError as e:
        _fail("mc.failure", str(e))
    if spec.metric in POSE_METRICS and not model.n_pose:
        _fail("mc.failure", f"{spec.metric!r} needs a model with a pose; {model.name} has none")


def to_json(cfg: Mapping) -> str:
    """Canonical JSON of a resolved config (inf written as the string "inf")."""

    def enc(x):
        if isinstance(x, float) and math.isinf(x):
            return "inf" if x > 0 else "-inf"
        if isinstance(x, dict):
            return {k: enc(v) for k, v in x.items()}
        if isinstance(x, list):
            return [enc(v) for v in x]
        return x

    return json.dumps(enc(cfg), sort_keys=True)


def from_json(text: str) -> dict:
    def dec(x):
        if x in ("inf", "-inf"):
            return float(x)
        if isinstance(x, dict):
            return {k: dec(v) for k, v in x.items()}
        if isinstance(x, list):
            return [dec(v) for v in x]
        return x

    return dec(json.loads(text))
