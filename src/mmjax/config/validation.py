"""Validate a raw config against the schema and the model it names; the resolved config out.

`validate(raw, models, controllers, observers)` merges `raw` over the
defaults, checks every key, type and range, and returns the resolved config
(a plain JSON-able dict, stored in every results file). The optional sections
are checked by their own validators, registered here explicitly (`SECTIONS`).
The models and laws come in as arguments (name -> model, name -> law): config
imports no JAX; the engine passes the registries (see
`mmjax.engine.spec.validate`). ``[controller]`` and ``[observer]`` hold the
named law's own options and parameters (`mmjax.config.schema.law_keys`).

What validation needs of a model (`ModelFacts`): ``name``, ``n``,
``channels``, ``param_names()``, ``n_pose``, ``with_payload`` and
``base_map`` (None when it has none), ``config_defaults``.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple, Protocol

import numpy as np

from mmjax.config.rare import check_rare
from mmjax.config.reference_file import check_reference_file
from mmjax.config.robot import check_robot, robot_table
from mmjax.config.schema import (
    NONNEG,
    POS,
    POSE_VEC,
    SCHEMA,
    VEC,
    ConfigError,
    check_scalar,
    check_value,
    fail,
    law_keys,
    step_count,
)
from mmjax.config.sweep import check_sweep
from mmjax.config.tune import check_tune
from mmjax.config.uncertainty import check_uncertainty
from mmjax.config.verify import check_verify
from mmjax.config.worst import check_sensitivity, check_worst
from mmjax.domain.catalog import POSE_METRICS, ROBUSTNESS
from mmjax.domain.choices import ReferenceKind, TimingMode
from mmjax.domain.params import Option, Param
from mmjax.domain.specs import parse_failure
from mmjax.domain.stl import parse_requirement


class ModelFacts(Protocol):
    name: str
    n: int
    channels: tuple[str, ...]
    n_pose: int
    with_payload: Callable | None
    base_map: Callable | None
    config_defaults: Mapping

    def param_names(self) -> tuple[str, ...]: ...


class LawFacts(Protocol):
    """What validation needs of a controller or an observer (see `mmjax.core.law`)."""

    name: str
    params: tuple[Param, ...]
    options: tuple[Option, ...]


class Laws(NamedTuple):
    """The config's controller and observer (after ``controller.law`` options), for the section validators."""

    controller: Any
    observer: Any

    @property
    def params(self) -> tuple[Param, ...]:
        return tuple(self.controller.params) + tuple(self.observer.params)


# the optional sections and their validators ``check(raw section | None, cfg so far, model, laws) -> section``,
# in order: [sweep] checks its scale axes against [uncertainty]
SECTIONS: dict[str, Callable] = {
    "uncertainty": check_uncertainty,
    "sweep": check_sweep,
    "tune": check_tune,
    "worst": check_worst,
    "sensitivity": check_sensitivity,
    "rare": check_rare,
    "verify": check_verify,
}


def validate(
    raw: Mapping | None,
    models: Mapping[str, ModelFacts],
    controllers: Mapping[str, LawFacts],
    observers: Mapping[str, LawFacts],
) -> dict:
    """Merge `raw` over the defaults, check everything, resolve vectors; returns the config.

    Args:
        raw: the config as read from TOML (sections of keys), or None for the paper's scenario.
        models: the models a config may name (name -> model).
        controllers, observers: the laws it may name (name -> `mmjax.core.law.Controller` / `Observer`).
    Raises:
        ConfigError: naming the first offending key and what is allowed.
    """
    raw = dict(raw or {})
    allowed_sections = set(SCHEMA) | set(SECTIONS)
    for sec in raw:
        if sec not in allowed_sections:
            homes = [f"{s}.{sec}" for s, keys in SCHEMA.items() if sec in keys]
            hint = f" (a key goes inside its section: {', '.join(homes)}?)" if homes else ""
            fail(sec, f"unknown section; allowed: {sorted(allowed_sections)}{hint}")
        if not isinstance(raw[sec], Mapping):
            fail(sec, f"expected a table of keys, got {raw[sec]!r}")

    model_name = raw.get("model", {}).get("name", SCHEMA["model"]["name"][1])
    if not isinstance(model_name, str) or model_name not in models:
        fail("model.name", f"{model_name!r} is not allowed; allowed: {sorted(models)}")
    model = models[model_name]

    registries = {"models": models, "controllers": controllers, "observers": observers}
    laws = choose_laws(raw, controllers, observers)
    cfg: dict[str, Any] = {}
    robot = robot_table(raw.get("model", {}))  # a description's keys (mmjax.config.robot), only when given
    for sec, keys in SCHEMA.items():
        given = dict(raw.get(sec, {}))
        if sec == "model":
            given = {k: v for k, v in given.items() if k not in robot}
        if sec == "mc":  # variants are checked below, with the laws
            keys = {k: v for k, v in keys.items() if k != "variants"}
            given.pop("variants", None)
        cfg[sec] = check_section(sec, given, keys_of(sec, keys, laws), model, registries, laws)
    if cfg["reference"]["kind"] == ReferenceKind.PATH and model.base_map is None:
        allowed = sorted(m for m, mod in models.items() if mod.base_map is not None)
        fail(
            "reference.kind",
            f"'path' drives a mobile base along a path; model {model_name} has none "
            f"(no Model.base_map). Models with a mobile base: {allowed}",
        )
    check_reference_file(cfg, model.channels)

    # physical parameters: known names, positive (g may be 0)
    names = model.param_names()
    params = {}
    for k, v in cfg["model"]["params"].items():
        if k not in names:
            fail(f"model.params.{k}", f"unknown parameter of {model_name}; allowed: {list(names)}")
        # a model may declare other kinds for some parameters (a robot's COM offsets are signed)
        kind = model.config_defaults.get("model", {}).get("param_kinds", {}).get(k, NONNEG if k == "g" else POS)
        params[k] = check_scalar(f"model.params.{k}", v, kind)
    cfg["model"]["params"] = params
    if robot:
        cfg["model"].update(check_robot(robot))

    sim = cfg["simulation"]
    if sim["dt"] > sim["horizon"]:
        fail("simulation.dt", f"the step dt = {sim['dt']:g} s is longer than the horizon {sim['horizon']:g} s")
    n_steps = step_count(sim["horizon"], sim["dt"], "simulation.horizon")
    if sim["transient"] >= sim["horizon"]:
        fail("simulation.transient", f"must be shorter than the horizon {sim['horizon']} s")
    if sim["mode"] == TimingMode.SAMPLED and n_steps % sim["control_period"]:
        fail("simulation.control_period", f"must divide the number of steps {n_steps}")
    built = implementation_keys_set(sim)
    if built and sim["mode"] != TimingMode.SAMPLED:
        fail(f"simulation.{built[0]}", "an implementation effect needs simulation.mode = 'sampled'")
    every = cfg["output"]["record_every"]
    if n_steps % every:
        fail("output.record_every", f"must divide the number of steps {n_steps}")

    check_stability(cfg["controller"], laws.controller)
    cfg["mc"]["variants"] = check_variants(raw, cfg, model, registries)
    if cfg["mc"]["requirement"].strip() and "failure" not in raw.get("mc", {}):
        cfg["mc"]["failure"] = REQUIREMENT_FAILURE  # the requirement is the failure spec
    check_requirement(cfg["mc"]["requirement"], model, sim["dt"], n_steps)
    check_failure_spec(cfg["mc"]["failure"], model, requirement=bool(cfg["mc"]["requirement"].strip()))
    if not 0 < cfg["mc"]["confidence"] < 1:
        fail("mc.confidence", f"must be in (0, 1), got {cfg['mc']['confidence']}")

    if cfg["mc"]["half_width"] is not None and not cfg["mc"]["half_width"] < 0.5:
        fail("mc.half_width", f"must be in (0, 0.5) (half an interval of a probability), got {cfg['mc']['half_width']}")

    for sec, check in SECTIONS.items():
        cfg[sec] = check(raw.get(sec), cfg, model, laws)
    if cfg["verify"]["failure"] is not None:
        check_failure_spec(
            cfg["verify"]["failure"], model, "verify.failure", requirement=bool(cfg["mc"]["requirement"].strip())
        )
    requirement = cfg["mc"]["requirement"]
    for sec in ("worst", "sensitivity", "tune"):  # jobs on a horizon of their own monitor on it
        if cfg.get(sec) and cfg[sec].get("horizon") is not None and requirement.strip():
            steps = step_count(cfg[sec]["horizon"], sim["dt"], f"{sec}.horizon")
            check_requirement(requirement, model, sim["dt"], steps, key=f"{sec}.horizon")
    if cfg.get("worst") and cfg["worst"].get("metric") == ROBUSTNESS and not requirement.strip():
        fail("worst.metric", f"{ROBUSTNESS!r} is the robustness of mc.requirement, which is not set")
    return cfg


def implementation_keys_set(sim: Mapping) -> list[str]:
    """The ``[simulation]`` keys of the implementation (`mmjax.core.implementation`) that are not ideal
    (`sim`: the resolved section as a mapping): the one definition of "ideal" that validation's refusal
    outside sampled mode and the run spec's `Implementation` both read."""
    ideal = {
        "input_delay": lambda v: v == 0,
        "measurement_delay": lambda v: v == 0,
        "encoder_resolution": lambda v: not any(v),
        "velocity": lambda v: v == "measured",
        "actuator_bandwidth": lambda v: all(math.isinf(x) for x in v),
        "q_bias": lambda v: not any(v),
        "qd_bias": lambda v: not any(v),
    }
    return [k for k, is_ideal in ideal.items() if not is_ideal(sim[k])]


def keys_of(sec: str, keys: dict, laws: Laws) -> dict:
    """The keys of section `sec`: the schema's, and for ``[controller]`` / ``[observer]`` the law's own."""
    if sec == "controller":
        return {**keys, **law_keys(laws.controller)}
    if sec == "observer":
        return {**keys, **law_keys(laws.observer)}
    return keys


def check_section(key: str, given: dict, keys: dict, model, registries: Mapping, laws: Laws) -> dict:
    """One section (or a variant's law table, `key` its name) checked against `keys`, defaults filled in."""
    sec = key.rsplit(".", 1)[-1]
    for k in given:
        if k not in keys:
            owner = {
                "controller": f" of law {laws.controller.name!r}",
                "observer": f" of observer {laws.observer.name!r}",
            }.get(sec, "")
            fail(f"{key}.{k}", f"unknown key{owner}; allowed: {sorted(keys)}")
    out: dict[str, Any] = {}
    model_defaults = model.config_defaults.get(sec, {})
    for k, spec in keys.items():
        kind, choices = spec.kind, spec.choices
        v = given.get(k, copy.deepcopy(model_defaults.get(k, spec.default)))
        if v is None:
            out[k] = None
            continue
        if isinstance(choices, str):  # a registry's names
            choices = tuple(registries[choices])
        if kind == POSE_VEC:
            if not model.n_pose:
                fail(f"{key}.{k}", f"model {model.name} has no pose")
            out[k] = check_value(f"{key}.{k}", v, VEC, None, model.n_pose)
            continue
        out[k] = check_value(f"{key}.{k}", v, kind, choices, model.n)
    return out


VARIANT_KEYS = ("name", "label", "controller", "observer")


def check_variants(raw: Mapping, cfg: dict, model, registries: Mapping) -> list[dict]:
    """``[[mc.variants]]``: (controller, observer) pairs run on the same samples, each a table with a
    ``name`` (its group in results files), an optional ``label`` (figures), and ``controller`` /
    ``observer`` tables over the configured ones (a table naming another ``law`` or ``kind`` starts
    from that one's defaults). Returns the resolved tables ([] when none: then ``mc.observers``)."""
    given = raw.get("mc", {}).get("variants")
    if given is None or given == []:
        return []
    if not isinstance(given, list) or not all(isinstance(v, Mapping) for v in given):
        fail("mc.variants", f"expected a list of tables ([[mc.variants]] with name = ...), got {given!r}")
    if raw.get("mc", {}).get("observers", SCHEMA["mc"]["observers"][1]) != SCHEMA["mc"]["observers"][1]:
        # (a resolved config states the default: it validates to itself)
        fail(
            "mc.observers",
            "give either mc.observers (observer variants of the configured law) or "
            "[[mc.variants]] (controller and observer pairs), not both",
        )
    out, names = [], set()
    for i, v in enumerate(given):
        key = f"mc.variants[{i}]"
        for k in v:
            if k not in VARIANT_KEYS:
                fail(f"{key}.{k}", f"unknown key; allowed: {list(VARIANT_KEYS)}")
        name = v.get("name")
        if not (isinstance(name, str) and name and name.replace("_", "").replace("-", "").isalnum()):
            fail(f"{key}.name", f"expected letters, digits, _ and - (its group in results files), got {name!r}")
        if name in names or name == "draws":
            fail(f"{key}.name", f"{name!r} is taken" + (" (by another variant)" if name in names else ""))
        names.add(name)
        tables = {}
        for sec, pick in (("controller", "law"), ("observer", "kind")):
            t = v.get(sec, {})
            if not isinstance(t, Mapping):
                fail(f"{key}.{sec}", f"expected a table, got {t!r}")
            base = raw.get(sec, {})
            same = t.get(pick, base.get(pick, SCHEMA[sec][pick][1])) == base.get(pick, SCHEMA[sec][pick][1])
            tables[sec] = {**base, **t} if same else dict(t)
        try:
            laws = choose_laws(tables, registries["controllers"], registries["observers"])
        except ConfigError as e:
            raise ConfigError(f"{key}.{e}") from None
        resolved = {
            sec: check_section(f"{key}.{sec}", tables[sec], keys_of(sec, SCHEMA[sec], laws), model, registries, laws)
            for sec in ("controller", "observer")
        }
        check_stability(resolved["controller"], laws.controller, f"{key}.controller")
        label = v.get("label", f"{laws.controller.name} + {laws.observer.name}")
        label = check_value(f"{key}.label", label, "string", None, None)
        out.append({"name": name, "label": label, **resolved})
    return out


def choose_laws(raw: Mapping, controllers: Mapping, observers: Mapping) -> Laws:
    """The controller (built with its configured options) and the observer the raw config names."""
    ctrl = raw.get("controller", {})
    name = ctrl.get("law", SCHEMA["controller"]["law"][1])
    if not isinstance(name, str) or name not in controllers:
        fail("controller.law", f"{name!r} is not allowed; allowed: {sorted(controllers)}")
    law = controllers[name]
    options = {}
    for o in law.options:
        v = ctrl.get(o.name, o.default)
        options[o.name] = check_value(f"controller.{o.name}", v, "string", o.choices, None)
    if options:
        law = law.with_options(**options)
    kind = raw.get("observer", {}).get("kind", SCHEMA["observer"]["kind"][1])
    if not isinstance(kind, str) or kind not in observers:
        fail("observer.kind", f"{kind!r} is not allowed; allowed: {sorted(observers)}")
    obs = observers[kind]
    clash = {p.name for p in law.params} & {p.name for p in obs.params}
    if clash:
        fail("observer.kind", f"{kind!r} and controller.law {name!r} both declare {sorted(clash)}")
    return Laws(law, obs)


def check_stability(ctrl: dict, law, key: str = "controller") -> None:
    """Refuse a law's stability condition (`Controller.margin`) failing on any channel unless
    ``controller.allow_unstable`` (`key`: the table's name in messages)."""
    if law.margin is None or ctrl["allow_unstable"]:
        return
    margin = law.margin({p.name: np.asarray(ctrl[p.name], float) for p in law.params if ctrl[p.name] is not None})
    bad = np.flatnonzero(~(np.asarray(margin) > 0))
    if bad.size:
        i = int(bad[0])
        values = ", ".join(f"{p.name}={ctrl[p.name][i]}" for p in law.params if isinstance(ctrl[p.name], list))
        fail(
            key,
            f"the stability condition of law {law.name!r} fails on channel {i} ({values}): "
            f"{law.condition}. Change the gains, or set controller.allow_unstable = true to run "
            "it anyway.",
        )


def check_failure_spec(text: str, model: ModelFacts, key: str = "mc.failure", requirement: bool = False):
    """``mc.failure`` (one comparison, or ``and`` / ``or`` / parentheses over comparisons) parses, names known
    metrics and channels, and fits the model (`key`: the key named in errors; ``robustness`` needs
    ``mc.requirement``)."""
    try:
        spec = parse_failure(text, channels=model.channels)
    except ValueError as e:
        fail(key, str(e))
    for c in spec.comparisons:
        if c.metric in POSE_METRICS and not model.n_pose:
            fail(key, f"{c.metric!r} needs a model with a pose; {model.name} has none")
        if c.metric == ROBUSTNESS and not requirement:
            fail(key, f"{ROBUSTNESS!r} is the robustness of mc.requirement, which is not set")


REQUIREMENT_FAILURE = f"{ROBUSTNESS} < 0"  # mc.failure of a config with a requirement that gives none


def check_requirement(text: str, model: ModelFacts, dt: float, n_steps: int, key: str = "mc.requirement"):
    """``mc.requirement`` ("" none) parses against the model's channels and pose, its bounds are multiples of dt,
    and its windows end within a rollout of `n_steps` steps (else the monitor could not decide it)."""
    if not text.strip():
        return
    try:
        parse_requirement(text, model.channels, bool(model.n_pose)).check_horizon(dt, n_steps)
    except ValueError as e:
        fail(key, str(e))
