"""The run spec: everything a run needs, resolved once from a validated config.

`RunSpec.from_config(cfg)` freezes the validated config into its typed sections
(`mmjax.config.Config`, held as ``spec.config``), looks the model, the control law
and the observer up once and resolves the step counts, the structural choices
and every law parameter, derived defaults included (the NDO's L0 from its bandwidth). The
engine's objects come from it: `system()` (static structure), `scenario()`
(the nominal traced scenario) and `params` (traced law parameters).
`stability_margin` is the configured law's own margin (`Controller.margin`).

`validate(raw)` is config validation against the registered models, and
`resolve_config(config)` accepts what the Python API accepts: a dict (raw or
already validated), a TOML path, or None for the paper's scenario.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import logging
import os
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mmjax import config as config_lib
from mmjax.config import Config, VariantSection
from mmjax.core import baselines  # noqa: F401  (registers the shipped baseline laws)
from mmjax.core import observer as observers  # noqa: F401  (registers ndo and none)
from mmjax.core.disturbance import Disturbance
from mmjax.core.implementation import IDEAL, Implementation, ImplementationParams
from mmjax.core.law import CONTROLLERS, OBSERVERS, Controller, Observer, get_controller, get_observer
from mmjax.core.loop import Plant, Scenario, System
from mmjax.core.models import MODELS, DescriptionError, Model, get_model, robot, robot_info
from mmjax.core.monitor import Monitor, make_monitor
from mmjax.core.monitor import memory as monitor_memory
from mmjax.core.path import PathReference, start_pose
from mmjax.core.reference import SineReference, evaluate_reference
from mmjax.core.registry import lent
from mmjax.core.spline import SplineReference, cubic_spline, spline_values
from mmjax.domain.choices import ReferenceKind, TimingMode, variant_label
from mmjax.domain.params import LawContext, Param, resolve_values


def validate(raw: Mapping | None = None) -> dict:
    """Validate a raw config against the registered models and laws (`mmjax.config.validate`); a `Config`
    (e.g. one read back from a results file) is validated as its plain tables."""
    if isinstance(raw, Config):
        raw = raw.to_dict()
    raw = with_robot(raw)
    cfg = config_lib.validate(raw, MODELS, CONTROLLERS, OBSERVERS)
    check_reference_limits(cfg)
    check_conditioning(cfg)
    return cfg


# cond(M(q0)) above which float32 gives meaningless accelerations (its ~1e-7 relative precision, times cond)
FLOAT32_COND = 1e6


def check_conditioning(cfg: Mapping) -> None:
    """Refuse ``simulation.dtype = "float32"`` for a robot whose M(q0) has a condition number > `FLOAT32_COND`
    (computed in float64, eagerly, before anything compiles)."""
    model = get_model(cfg["model"]["name"])
    if cfg["simulation"]["dtype"] != "float32" or robot_info(model) is None:
        return
    nominal = dataclasses.replace(model.nominal, **cfg["model"]["params"])
    with jax.enable_x64(True):
        q0 = np.asarray(cfg["initial"]["q"], np.float64)
        cond = float(np.linalg.cond(np.asarray(model.mass_matrix(nominal, jnp.asarray(q0)))))
    if cond > FLOAT32_COND:
        raise config_lib.ConfigError(
            f"simulation.dtype: float32 is refused for {model.name}: its mass matrix at initial.q has condition "
            f"number {cond:.3g} > {FLOAT32_COND:.0e}, so float32 accelerations would be noise; use float64"
        )


def with_robot(raw: Mapping | None, base_dir=None) -> Mapping | None:
    """`raw` with ``model.name`` set to the robot its ``model.description`` builds (`mmjax.core.models.robot`,
    registered), the description's path made absolute (from `base_dir`, default the working folder); `raw`
    itself when it names no description.

    Raises:
        ConfigError: a robot key that does not check, or a description mmjax cannot use (the file's message).
    """
    table = config_lib.robot_table((raw or {}).get("model", {}))
    if not table:
        return raw
    keys = config_lib.check_robot(table, base_dir)
    try:
        model = robot(
            keys["description"],
            base=keys["base"],
            joints=keys.get("joints"),
            locked=keys["locked"],
            payload_body=keys.get("payload_body"),
            payload_com=keys["payload_com"],
            repair_inertia=keys["repair_inertia"],
            wheels=keys.get("wheels"),
            wheel_radius=keys.get("wheel_radius"),
        )
    except DescriptionError as e:
        raise config_lib.ConfigError(f"model.description: {e}") from None
    given = raw["model"].get("name")
    if given is not None and given != model.name and given in MODELS and robot_info(MODELS[given]) is None:
        raise config_lib.ConfigError(
            f"model.name: {given!r} is a built-in model; a config with model.description "
            "names its robot by the description"
        )
    return {**raw, "model": {**raw["model"], **keys, "name": model.name}}


@functools.lru_cache(maxsize=8)
def _file_spline(path: str, mtime: float, channels: tuple, horizon: float, end: str):
    t, q = config_lib.read_reference_file(path, channels, horizon)
    return cubic_spline(t, q, end)


def file_spline(path: str, end: str, channels, horizon: float) -> tuple[np.ndarray, np.ndarray]:
    """(knots, coef) of the cubic spline (end conditions `end`) through the samples of reference file `path`
    (`mmjax.core.spline`), fitted once per file version."""
    return _file_spline(path, os.path.getmtime(path), tuple(channels), float(horizon), end)


def check_reference_limits(cfg: Mapping) -> None:
    """Refuse a sine or file reference that leaves a robot joint's position limits (`ConfigError` naming the
    joint and the first time it does, on the simulation's step grid); nothing to check for other models."""
    model = get_model(cfg["model"]["name"])
    info = robot_info(model)
    if info is None or cfg["reference"]["kind"] not in (ReferenceKind.SINE, ReferenceKind.FILE):
        return
    r, sim = cfg["reference"], cfg["simulation"]
    t = np.arange(config_lib.step_count(sim["horizon"], sim["dt"], "simulation.horizon") + 1) * sim["dt"]
    n = model.n
    if r["kind"] == ReferenceKind.FILE:
        qs = spline_values(*file_spline(r["file"], r["spline"], model.channels, sim["horizon"]), t)[0]
        fix = f"change the samples of {r['file']} for it"
    else:  # frequency in rad/s: q_d = offset + amplitude sin(ωt + phase)
        qs = np.stack(
            [r["offset"][i] + r["amplitude"][i] * np.sin(r["frequency"][i] * t + r["phase"][i]) for i in range(n)],
            axis=1,
        )
        fix = "change reference.offset / amplitude for it"
    offset = n - len(info.limits)  # a planar base's coordinates come first and have no limits
    for k, lim in enumerate(info.limits):
        if lim is None:
            continue
        i = offset + k
        q = qs[:, i]
        out = np.flatnonzero((q < lim[0] - 1e-12) | (q > lim[1] + 1e-12))
        if out.size:
            j = out[0]
            name = get_model(cfg["model"]["name"]).channels[i]
            raise config_lib.ConfigError(
                f"reference: joint {name!r} leaves its position limits [{lim[0]:.6g}, {lim[1]:.6g}] at t = "
                f"{t[j]:.6g} s (q_d = {q[j]:.6g}); {fix}"
            )


def configured_laws(cfg: Config | VariantSection) -> tuple[Controller, Observer]:
    """The controller (with its options) and observer of a config or of one of its ``[[mc.variants]]``,
    also of a results file written before laws were values (no ``controller.law``: the SMC)."""
    ctrl = cfg.controller
    law = get_controller(ctrl.name)
    law = law.with_options(**{o.name: ctrl.values[o.name] for o in law.options if o.name in ctrl.values})
    return law, get_observer(cfg.observer.name)


LAW_ARGUMENTS = {"model": "model.name", "controller": "controller.law", "observer": "observer.kind"}  # the
# values a job takes beside its config, and the config key that names each


@contextlib.contextmanager
def laws_lent(model: Model | None = None, controller: Controller | None = None, observer: Observer | None = None):
    """A `Model`, `Controller` and `Observer` value passed to a job (None: not passed), in the registries under
    their own names while the job runs (`mmjax.core.registry.lent`), so that the config names them and the
    results file describes them (`mmjax.store.laws`); gone again after. A value of the wrong type, or of a name
    registered for another one, is refused naming the argument."""
    given = {
        "model": (model, MODELS, Model),
        "controller": (controller, CONTROLLERS, Controller),
        "observer": (observer, OBSERVERS, Observer),
    }
    for arg, (item, registry, cls) in given.items():
        if item is None:
            continue
        if not isinstance(item, cls):
            raise config_lib.ConfigError(f"{arg}: expected a mmjax.{cls.__name__}, got {type(item).__name__}")
        if registry.get(item.name, item) is not item:
            raise config_lib.ConfigError(
                f"{arg}: another {arg} named {item.name!r} is registered; name this one "
                "otherwise (dataclasses.replace(value, name=...))"
            )
    with contextlib.ExitStack() as stack:
        for arg, (item, registry, cls) in given.items():
            stack.enter_context(lent(registry, arg, item, cls))
        yield


def named_by(overrides, model=None, controller=None, observer=None):
    """`overrides` (``section.key=value`` strings or a dict) with the config keys that name the values passed
    (`LAW_ARGUMENTS`) set to their names."""
    names = {
        LAW_ARGUMENTS[a]: v.name
        for a, v in (("model", model), ("controller", controller), ("observer", observer))
        if v is not None
    }
    if not names:
        return overrides
    if isinstance(overrides, Mapping) or not overrides:
        return {**(overrides or {}), **names}
    return [*overrides, *(f"{k}={json.dumps(v)}" for k, v in names.items())]


def current_config_json(config_json: str) -> str:
    """A stored config (JSON, of any mmjax version) as this version resolves it: keys added since
    (e.g. ``controller.law``) at their defaults; the text unchanged when it no longer validates."""
    try:
        return config_lib.to_json(validate(config_lib.from_json(config_json)))
    except (config_lib.ConfigError, ValueError, KeyError, TypeError):
        return config_json


def resolve_config(
    cfg: Mapping | str | os.PathLike | None = None, overrides: config_lib.Overrides | None = None
) -> dict:
    """A validated config from a dict (raw or validated), a TOML path (or a ready config's name, see
    `mmjax.config.ready`) or None (the paper's scenario).

    overrides: ``section.key=value`` strings (as ``--set``) or a dict {"section.key": value}, applied
    before validation.
    """
    if cfg is None:
        raw: Mapping = {}
    elif isinstance(cfg, (str, os.PathLike)):
        path = config_lib.config_path(cfg)  # a file, or a ready config's name
        folder = os.path.dirname(os.path.abspath(path))
        raw = with_robot(config_lib.with_reference_path(config_lib.load_config(path), folder), folder)
    elif isinstance(cfg, Mapping):
        raw = cfg
    else:
        raise config_lib.ConfigError(f"config: expected a dict, a TOML path or None, got {type(cfg).__name__}")
    return validate(config_lib.apply_overrides(raw, overrides))


log = logging.getLogger("mmjax")


def check_sampled_observers(spec: RunSpec) -> None:
    """In sampled mode each observer is integrated by forward Euler over the control period Ts, stable where
    Ts · rate < 2 for its fastest error mode (`RunSpec.observer_error_rates`). Refused (`ConfigError`) where
    that fails all along the reference, unless ``controller.allow_unstable``; a warning where it fails on part."""
    ts = spec.dt * spec.control_every
    for name, (lo, hi) in spec.observer_error_rates().items():
        v = spec.variant(name)
        bounds = f"Ts < {2e3 / hi:.3g} ms keeps it stable all along, Ts < {2e3 / lo:.3g} ms somewhere"
        what = (
            f"the observer {v.observer.name!r} of {v.label!r}, integrated by forward Euler every Ts = {ts * 1e3:g} ms,"
        )
        if ts * lo >= 2 and not spec.config.controller.allow_unstable:
            raise config_lib.ConfigError(
                f"simulation.control_period: {what} is unstable all along the reference (its fastest error mode "
                f"is {lo:.0f} to {hi:.0f} /s there, and Ts · rate must stay below 2: {bounds}). Lower "
                "simulation.control_period or the observer's bandwidth, or set controller.allow_unstable = true "
                "to run it anyway."
            )
        if ts * hi >= 2:
            log.warning(
                f"simulation.control_period: {what} is unstable on part of the reference (its fastest "
                f"error mode reaches {hi:.0f} /s; {bounds}): expect its estimate and the torque to "
                "oscillate there"
            )


RK4_REAL_BOUND = 2.785293563405282  # RK4 is stable for dt·λ below this on the negative real axis


def check_continuous_observers(spec: RunSpec) -> None:
    """In continuous mode each observer is integrated by RK4 with the step dt, stable where dt · rate stays below
    `RK4_REAL_BOUND` for its fastest error mode (`RunSpec.observer_error_rates`: real for the NDO). Refused
    (`ConfigError`) where that fails anywhere along the reference (an RK4-unstable mode grows by a factor of
    several per step and the run diverges), unless ``controller.allow_unstable``. On a robot whose M̂ couples
    its joints strongly the NDO's derived L0 = bandwidth · diag M̂(q0) puts modes far above the bandwidth."""
    if spec.config.controller.allow_unstable:
        return
    for name, (lo, hi) in spec.observer_error_rates().items():
        if spec.dt * hi < RK4_REAL_BOUND:
            continue
        v = spec.variant(name)
        raise config_lib.ConfigError(
            f"observer.bandwidth: the observer {v.observer.name!r} of {v.label!r}, integrated by RK4 with dt = "
            f"{spec.dt * 1e3:g} ms, is unstable on the reference: its fastest error mode is {lo:.4g} to {hi:.4g} /s "
            f"there and dt · rate must stay below {RK4_REAL_BOUND:.4g} (rate < {RK4_REAL_BOUND / spec.dt:.4g} /s). "
            "Lower the observer's bandwidth or L0 (its modes scale with them), or simulation.dt, or set "
            "controller.allow_unstable = true to run it anyway."
        )


def _vec(x) -> jnp.ndarray:
    return jnp.asarray(x, jnp.float64)


@dataclasses.dataclass(frozen=True, eq=False)
class Variant:
    """One (controller, observer) pair of a run: every variant of a run sees the same samples.

    name: its group in results files ("ndo", "none", or an ``[[mc.variants]]`` name); label: for figures;
    params: its law parameters (traced, as `RunSpec.params`).
    """

    name: str
    label: str
    controller: Controller
    observer: Observer
    params: dict


@dataclasses.dataclass(frozen=True, eq=False)
class RunSpec:
    """A validated config resolved for the engine.

    model: the `Model` named by ``model.name``; nominal: the controller's
    parameters (the model's nominal ones with ``model.params`` overrides).
    dt (s), n_steps, transient_steps: step size and counts (horizon = n_steps·dt).
    controller, observer: the configured law (with its options) and observer (`mmjax.core.law`).
    params: their parameters, name -> traced (n,) or () float64, derived defaults resolved.
    variants: the `Variant`s of a Monte Carlo run: ``[[mc.variants]]``, or the configured law with each
        observer of ``mc.observers``.
    """

    config: Config
    model: Model
    nominal: Any
    dt: float
    n_steps: int
    transient_steps: int
    record_every: int
    control_every: int
    controller: Controller
    observer: Observer
    mode: TimingMode
    reference: ReferenceKind
    variants: tuple[Variant, ...]
    friction: bool
    dtype: str
    params: dict

    @classmethod
    def from_config(cls, cfg: Mapping | Config) -> RunSpec:
        """From a validated config (see `validate`), plain or frozen (`mmjax.config.Config`)."""
        cfg = Config.of(cfg)
        model = get_model(cfg.model.name)
        sim = cfg.simulation
        unc = cfg.uncertainty
        nominal = dataclasses.replace(model.nominal, **cfg.model.params)
        dt = sim.dt
        law, observer = configured_laws(cfg)
        spec = cls(
            config=cfg,
            model=model,
            nominal=nominal,
            dt=dt,
            n_steps=config_lib.step_count(sim.horizon, dt, "simulation.horizon"),
            transient_steps=config_lib.window_steps(sim.transient, dt),
            record_every=cfg.output.record_every,
            control_every=sim.control_period,
            controller=law,
            observer=observer,
            mode=TimingMode(sim.mode),
            reference=ReferenceKind(cfg.reference.kind),
            variants=(),
            friction=unc.friction,
            dtype=sim.dtype,
            params={},
        )
        object.__setattr__(spec, "params", spec.resolve_params(spec.law_values))
        object.__setattr__(spec, "variants", spec.resolve_variants())
        if spec.mode == TimingMode.SAMPLED:
            check_sampled_observers(spec)
        else:
            check_continuous_observers(spec)
        return spec

    def resolve_variants(self) -> tuple[Variant, ...]:
        """The run's variants (see `Variant`) from ``[[mc.variants]]`` or ``mc.observers``."""
        mc = self.config.mc
        if not mc.variants:
            return tuple(
                Variant(o, variant_label(o), self.controller, get_observer(o), self.params) for o in mc.observers
            )
        out = []
        for v in mc.variants:
            law, obs = configured_laws(v)
            given = {**v.controller.values, **v.observer.values}
            values = {p.name: given.get(p.name) for p in law.params + obs.params}
            resolved = resolve_values(law.params + obs.params, values, self.law_context)
            params = {k: jnp.asarray(x, jnp.float64) for k, x in resolved.items()}
            out.append(Variant(v.name, v.label, law, obs, params))
        return tuple(out)

    def variant(self, name: str) -> Variant:
        """The variant called `name`; also any registered observer with the configured law (its parameters
        at their defaults; with ``[[mc.variants]]`` only the configured observer, which the gradient jobs
        run). KeyError naming the run's variants."""
        for v in self.variants:
            if v.name == name:
                return v
        if name in OBSERVERS and (not self.config.mc.variants or name == self.observer.name):
            obs = get_observer(name)
            own = {p.name: None if p.derived else p.default for p in obs.params if p.name not in self.params}
            extra = resolve_values(tuple(p for p in obs.params if p.name in own), own, self.law_context)
            params = {**self.params, **{k: jnp.asarray(x, jnp.float64) for k, x in extra.items()}}
            return Variant(name, variant_label(name), self.controller, obs, params)
        raise KeyError(f"variant {name!r}; this run's variants: {[v.name for v in self.variants]}")

    @property
    def horizon(self) -> float:
        return self.n_steps * self.dt

    @property
    def name(self) -> str:
        return self.config.run.name

    @property
    def seed(self) -> int:
        return self.config.run.seed

    @property
    def law_params(self) -> tuple[Param, ...]:
        """The declared parameters of the configured controller and observer, the controller's first,
        then those of the other observers of ``mc.observers`` (at their defaults)."""
        out = list(self.controller.params + self.observer.params)
        for v in () if self.config.mc.variants else self.config.mc.observers:
            out += [p for p in get_observer(v).params if p.name not in {q.name for q in out}]
        return tuple(out)

    @property
    def law_values(self) -> dict:
        """The configured values of `law_params` (lists, floats, or None for a derived default); a
        variant's own observer parameters at their defaults."""
        given = {**self.config.controller.values, **self.config.observer.values}
        return {p.name: given.get(p.name, None if p.derived else p.default) for p in self.law_params}

    @property
    def law_context(self) -> LawContext:
        """What derived defaults read: n and M̂(q0) of the nominal model at ``initial.q`` (host floats)."""
        q0 = _vec(self.config.initial.q)
        return LawContext(self.model.n, np.asarray(self.model.mass_matrix(self.nominal, q0)))

    def resolve_params(self, values: Mapping) -> dict:
        """Traced law parameters (float64 arrays) from config-style values (derived ones may be None)."""
        resolved = resolve_values(self.law_params, values, self.law_context)
        return {k: jnp.asarray(v, jnp.float64) for k, v in resolved.items()}

    def observer_error_rates(self) -> dict[str, tuple[float, float]]:
        """{variant: (lowest, highest) over the reference of its observer's fastest error mode (1/s)}, from
        M̂ at ``initial.q`` and at q_d(t) for 65 times over the horizon (`Observer.error_rate`), for the run's
        variants and the configured observer (simulate's); a variant whose observer states none is left out."""
        runs = {v.name: v for v in self.variants}
        runs.setdefault(self.observer.name, self.variant(self.observer.name))
        rated = [v for v in runs.values() if v.observer.error_rate is not None]
        if not rated:
            return {}
        rp = self.reference_params()
        qs = jax.vmap(lambda t: evaluate_reference(self.reference, rp, t).q)(jnp.linspace(0.0, self.horizon, 65))
        qs = jnp.concatenate([_vec(self.config.initial.q)[None], qs])
        masses = np.asarray(jax.vmap(lambda q: self.model.mass_matrix(self.nominal, q))(qs), np.float64)
        out = {}
        for v in rated:
            p = {k: np.asarray(x) for k, x in v.params.items()}
            rates = [v.observer.error_rate(p, m) for m in masses]
            out[v.name] = (min(rates), max(rates))
        return out

    @property
    def implementation(self) -> Implementation:
        """Which implementation effects the loop has (`mmjax.core.implementation`): those whose
        ``[simulation]`` value is not ideal, or that ``[uncertainty]`` draws. `IDEAL` outside sampled mode."""
        if self.mode != TimingMode.SAMPLED:
            return IDEAL
        sim, unc = self.config.simulation, self.config.uncertainty
        fixed = config_lib.implementation_keys_set(dataclasses.asdict(sim))
        on = set(fixed) | unc.implementation_drawn  # fixed or drawn
        slots = lambda k: max(getattr(sim, k), *(getattr(unc, k) or (0, 0)))  # noqa: E731
        return Implementation(
            input_delay_slots=slots("input_delay"),
            measurement_delay_slots=slots("measurement_delay"),
            quantized="encoder_resolution" in on,
            velocity=sim.velocity,
            actuator_lag="actuator_bandwidth" in on,
            white_noise=any(unc.q_noise or ()) or any(unc.qd_noise or ()),
            bias=bool(on & {"q_bias", "qd_bias"}),
            markov_noise=bool(on & {"q_markov", "qd_markov"}),
        )

    def implementation_params(self) -> ImplementationParams:
        """The configured ``[simulation]`` values of the implementation effects (the nominal sample's)."""
        sim = self.config.simulation
        return dataclasses.replace(
            ImplementationParams.ideal(self.model.n),
            input_delay=jnp.int32(sim.input_delay),
            measurement_delay=jnp.int32(sim.measurement_delay),
            resolution=_vec(sim.encoder_resolution),
            velocity_cutoff=_vec(sim.velocity_cutoff),
            actuator_bandwidth=_vec(sim.actuator_bandwidth),
            q_bias=_vec(sim.q_bias),
            qd_bias=_vec(sim.qd_bias),
        )

    @property
    def stability_margin(self) -> np.ndarray:
        """The configured law's stability margin per channel (n,): positive where its condition holds
        (+inf everywhere for a law that states none)."""
        if self.controller.margin is None:
            return np.full(self.model.n, np.inf)
        return np.asarray(self.controller.margin({k: np.asarray(v) for k, v in self.params.items()}))

    def system(
        self,
        variant: str | None = None,
        controller: Controller | None = None,
        horizon: float | None = None,
        transient: float | None = None,
        gradient: bool = False,
    ) -> System:
        """Static structure; variant (a name of `variants`: its controller and observer), controller (a
        law value), horizon and transient (s) override the configured ones. With ``mc.requirement`` it has the
        requirement's monitor; `gradient`: its derivatives go through the soft min / max at
        ``mc.smooth_temperature`` (values stay exact; `mmjax.core.monitor`)."""
        sim = self.config.simulation
        n_steps = self.n_steps if horizon is None else config_lib.step_count(horizon, self.dt, "horizon")
        transient_steps = self.transient_steps if transient is None else config_lib.window_steps(transient, self.dt)
        return System(
            monitor=self.monitor(n_steps, gradient),
            model=self.model,
            controller=controller or (self.controller if variant is None else self.variant(variant).controller),
            observer=self.observer if variant is None else self.variant(variant).observer,
            reference=self.reference,
            mode=self.mode,
            dt=self.dt,
            n_steps=n_steps,
            control_every=self.control_every,
            transient_steps=transient_steps,
            settle_tol=sim.settle_tol,
            q_bound=sim.q_bound,
            qd_bound=sim.qd_bound,
            friction=self.friction,
            implementation=self.implementation,
            dtype=self.dtype,
        )

    def monitor(self, n_steps: int | None = None, gradient: bool = False) -> Monitor | None:
        """The online monitor of ``mc.requirement`` on a rollout of `n_steps` steps (None: the configured
        horizon); None without a requirement. gradient: smooth derivatives (``mc.smooth_temperature``)."""
        mc = self.config.mc
        if not mc.requirement.strip():
            return None
        steps = self.n_steps if n_steps is None else n_steps
        temperature = mc.smooth_temperature if gradient else 0.0
        return make_monitor(mc.requirement, self.dt, steps, self.model.channels, bool(self.model.n_pose), temperature)

    def log_monitor(self, job: str) -> None:
        """Log the requirement's monitor and its per-sample memory (`mmjax.core.monitor.memory`), if there is one."""
        m = self.monitor()
        if m is not None:
            floats = monitor_memory(m, self.dtype)
            itemsize = np.dtype(self.dtype).itemsize
            log.info(
                f"{job} {self.name}: requirement {m.text!r}, monitored online: {floats} floats "
                f"({floats * itemsize} bytes) per sample at dt = {self.dt:g} s"
            )

    def reference_params(self):
        """The reference's parameter pytree (`SineReference`, `PathReference` for kind = "path", `SplineReference`
        for kind = "file")."""
        r = self.config.reference
        sines = [_vec(x) for x in (r.amplitude, r.frequency, r.phase, r.offset)]
        if self.reference == ReferenceKind.FILE:
            fit = file_spline(r.file, r.spline, self.model.channels, self.config.simulation.horizon)
            return SplineReference(*(jnp.asarray(a, jnp.float64) for a in fit))
        if self.reference == ReferenceKind.PATH:
            return PathReference(
                r.path,
                _vec(r.speed),
                _vec(r.size),
                _vec(r.heading),
                _vec(r.ramp),
                _vec(self.model.base_map(self.nominal)),
                *sines,
            )
        return SineReference(*sines)

    def initial_pose(self, reference) -> jnp.ndarray:
        """(n_pose,): ``initial.pose`` if given, else where a path starts, else the model's initial pose."""
        if self.config.initial.pose is not None:
            return _vec(self.config.initial.pose)
        if isinstance(reference, PathReference):
            return start_pose(reference)
        return _vec(self.model.initial_pose).reshape(self.model.n_pose)

    def disturbance(self) -> Disturbance:
        """The configured ``[disturbance]``: bias + one sine per channel."""
        d = self.config.disturbance
        n = self.model.n
        col = lambda x: _vec(x).reshape(n, 1)  # noqa: E731
        return Disturbance(
            bias=_vec(d.bias),
            sine_amplitude=col(d.sine_amplitude),
            sine_frequency=col(d.sine_frequency),
            sine_phase=col(d.sine_phase),
            step_time=jnp.zeros((n, 0)),
            step_height=jnp.zeros((n, 0)),
        )

    def scenario(self) -> Scenario:
        """The nominal scenario: true plant = nominal model, no friction, the configured disturbance."""
        zeros = jnp.zeros((self.model.n,), jnp.float64)
        plant = Plant(
            params=self.nominal,
            viscous=zeros,
            coulomb=zeros,
            disturbance=self.disturbance(),
            tau_max=_vec(self.config.simulation.tau_max),
            q_noise=zeros,
            qd_noise=zeros,
            implementation=self.implementation_params(),
        )
        reference = self.reference_params()
        return Scenario(
            plant=plant,
            nominal=self.nominal,
            reference=reference,
            q0=_vec(self.config.initial.q),
            qd0=_vec(self.config.initial.qd),
            pose0=self.initial_pose(reference),
            noise_key=jax.random.key_data(jax.random.key(self.seed)),
        )
