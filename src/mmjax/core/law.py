"""Controllers and observers as values: pure functions over declared parameters, and their registries.

In the spirit of optax's ``(init, update)`` pairs, a law is a few pure functions:

    Controller:  init(p, q, qd) -> x                  its own state (a pytree; `no_state` for none)
                 control(p, x, terms, q, qd, ref, d_hat) -> (τ, s, ẋ)
                 surface(p, q, qd, ref) -> s           optional: s between control ticks (sampled mode)
    Observer:    init(p, q, qd) -> ξ
                 rate(p, terms, ξ, q, qd, τ) -> ξ̇
                 estimate(p, terms, ξ, q, qd) -> d̂

p maps each declared `mmjax.domain.params.Param` name to its traced value ((n,) or ()), for the
controller and the observer together (their names may not clash). terms are the nominal model at the
measured state (`mmjax.core.control.NominalTerms`), ref the `Reference` at t, τ and d̂ (n,). Per-channel
values may be (n,) arrays or `mmjax.core.svec.SVec`s: write laws with elementwise arithmetic,
`cmap` and `mmjax.core.linalg` (as the shipped ones are), so they run on both. The engine integrates
x and ξ with the plant (RK4) in ``continuous`` mode, by forward Euler over the control period in
``sampled`` mode.

`register_controller` / `register_observer` make a law available to configs by name
(``[controller] law = "<name>"``, ``[observer] kind = "<name>"``), as `register_model` does for models.
`LawInfo` describes a law as plain data (what results files store, so that reading one needs no law code).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, TypeAlias

from mmjax.core.registry import register
from mmjax.domain.params import Option, Param

if TYPE_CHECKING:  # for the signatures only
    import jax
    import numpy as np

    from mmjax.core.svec import SVec

# The signatures of a law's functions (module docstring). Channels: a per-channel value, (n,) or an `SVec`;
# Params: each declared parameter's name -> its traced value ((n,) or ()); State: the law's own pytree;
# Terms and Ref: `mmjax.core.control.NominalTerms` and `Reference` (named, not imported: that module imports this)
Channels: TypeAlias = "jax.Array | SVec"
Params: TypeAlias = Mapping[str, Any]
State: TypeAlias = Any
Terms: TypeAlias = Any
Ref: TypeAlias = Any
InitFn: TypeAlias = Callable[[Params, Channels, Channels], State]
ControlFn: TypeAlias = Callable[
    [Params, State, Terms, Channels, Channels, Ref, Channels], tuple[Channels, Channels, State]
]
SurfaceFn: TypeAlias = Callable[[Params, Channels, Channels, Ref], Channels]
RateFn: TypeAlias = Callable[[Params, Terms, State, Channels, Channels, Channels], State]
EstimateFn: TypeAlias = Callable[[Params, Terms, State, Channels, Channels], Channels]
# tuning metadata: margin(values) -> (..., n); boundary(name, values) -> (..., n); smooth(options) -> options;
# an observer's error_rate(p, M̂ (n, n)) -> 1/s
MarginFn: TypeAlias = Callable[[Mapping[str, Any]], Any]
BoundaryFn: TypeAlias = Callable[[str, Mapping[str, Any]], Any]
SmoothFn: TypeAlias = Callable[[dict[str, str]], Mapping[str, str]]
ErrorRateFn: TypeAlias = Callable[[Params, "np.ndarray"], float]


def no_state(p: Params, q: Channels, qd: Channels) -> tuple[()]:
    """The state of a law without one: an empty tuple (no leaves, nothing integrated)."""
    return ()


@dataclasses.dataclass(frozen=True, eq=False)
class Controller:
    """A control law. See the module docstring for the signatures.

    name: its registry name; params: its parameters; options: its static choices, and
    `option_values` the ones this instance was built with by ``build(**options) -> Controller``.
    margin: ``margin(values) -> (..., n)`` of host or traced arrays, positive where the law's stability
    condition holds (None: the law states none); condition: that condition in words.
    boundary: ``boundary(name, values) -> (..., n)``, the value of parameter `name` (one of
    `boundary_params`, in the order tuning prefers them) at which the margin is 0, the others fixed:
    tuning keeps the condition by reparameterizing one tuned parameter (`mmjax.search.tuning.parameterization`).
    tune_default: the parameters ``tune.gains`` means when it is not given (empty: every tunable one).
    smooth: the options for gradients (e.g. sign -> tanh), from the built ones; None: unchanged.
    """

    name: str
    params: tuple[Param, ...]
    control: ControlFn
    init: InitFn = no_state
    surface: SurfaceFn | None = None
    options: tuple[Option, ...] = ()
    option_values: tuple[tuple[str, str], ...] = ()
    build: Callable[..., Controller] | None = None
    margin: MarginFn | None = None
    condition: str = ""
    boundary: BoundaryFn | None = None
    boundary_params: tuple[str, ...] = ()
    smooth: SmoothFn | None = None
    tune_default: tuple[str, ...] = ()
    doc: str = ""

    def __post_init__(self):
        explain_svec_errors(self, ("init", "control", "surface", "margin", "boundary"))

    def with_options(self, **options: str) -> Controller:
        """This law built with `options` (the others at their current values); cached, so equal
        options give the same object (the engine's compile cache keys on it)."""
        current = dict(self.option_values)
        current.update(options)
        if current == dict(self.option_values):
            return self
        return _build(self.build, tuple(sorted(current.items())))

    def smoothed(self) -> Controller:
        """The law to differentiate: its `smooth` options, or itself."""
        return self if self.smooth is None else self.with_options(**self.smooth(dict(self.option_values)))

    @property
    def label(self) -> str:
        return _label(self.name, self.option_values)

    def cache_identity(self) -> tuple | None:
        """What identifies the compiled code of a law shipped with mmjax (its source is in the program
        cache's key): name and options; None for a user's law (not cached across processes)."""
        return _identity(self, self.control, self.option_values)


def gradient_law(law: Controller, switching: str = "auto") -> Controller:
    """The law that tuning, the worst-case search and sensitivity differentiate: ``auto``: its
    `Controller.smoothed` options (SMC: sign -> tanh, sat and tanh kept); else that switching option."""
    return law.smoothed() if switching == "auto" else law.with_options(switching=switching)


@dataclasses.dataclass(frozen=True, eq=False)
class Observer:
    """A disturbance observer; d̂ is subtracted by the control law. See the module docstring."""

    name: str
    params: tuple[Param, ...]
    init: InitFn
    rate: RateFn
    estimate: EstimateFn
    doc: str = ""
    tune_default: tuple[str, ...] = ()
    options: tuple[Option, ...] = ()  # none yet: the same shape as a Controller's, for config validation
    # (p, M̂ (n, n) host array) -> the fastest decay rate (1/s) of the estimation error at that inertia, for the
    # stability of forward Euler over the control period in sampled mode (stable where Ts · rate < 2); None: unknown
    error_rate: ErrorRateFn | None = None

    def __post_init__(self):
        explain_svec_errors(self, ("init", "rate", "estimate"))

    def cache_identity(self) -> tuple | None:
        """As `Controller.cache_identity`."""
        return _identity(self, self.rate, ())


SVEC_HINT = (
    "per-channel values reach a law as mmjax.core.svec.SVec (one scalar per channel), which jnp functions "
    "do not take: use mmjax.core.svec.zeros_like(q) for jnp.zeros_like(q), mmjax.core.svec.cmap(f, x) to "
    "apply a jnp function per channel, and mmjax.core.linalg for matrices"
)


def explain_svec_errors(law: Controller | Observer, fields: tuple[str, ...]) -> None:
    """Wrap the user's functions of `law` (not mmjax's own) so that JAX's error on an `SVec` argument
    ("zeros_like requires ndarray ... got SVec") names the helpers to use (`SVEC_HINT`). The wrapper runs
    while JAX traces, so the compiled code is the same."""
    for field in fields:
        fn = getattr(law, field)
        if fn is None or _shipped(fn) or hasattr(fn, "_svec_hint"):
            continue
        object.__setattr__(law, field, _hinted(fn, f"{type(law).__name__.lower()} {law.name!r}: {field}"))


def _hinted(fn: Callable, where: str) -> Callable:
    @functools.wraps(fn)
    def call(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except (TypeError, AttributeError) as e:
            if "SVec" not in str(e):
                raise
            raise type(e)(f"{where}: {e} ({SVEC_HINT})") from e

    call._svec_hint = True  # type: ignore[attr-defined]  # a function attribute: mypy types functions without them
    return call


def _shipped(fn: Callable) -> bool:
    """Whether `fn` is mmjax's own code (a function exec'd without a module has __module__ None)."""
    return (getattr(fn, "__module__", None) or "").startswith("mmjax.")


def _identity(law: Controller | Observer, fn: Callable, options: tuple) -> tuple | None:
    return (law.name, options) if _shipped(fn) else None


@functools.cache
def _build(build: Callable[..., Controller] | None, options: tuple) -> Controller:
    if build is None:
        raise ValueError(f"with_options: this law has no build function, so no options to set: {dict(options)}")
    return build(**dict(options))


def _label(name: str, options: tuple[tuple[str, str], ...]) -> str:
    return name if not options else f"{name}({', '.join(v for _, v in options)})"


@dataclasses.dataclass(frozen=True)
class ParamInfo:
    """A `Param` as plain data: default None when derived (computed by the law's code)."""

    name: str
    unit: str
    sign: str
    per_channel: bool
    tunable: bool
    doc: str
    derived: bool
    derived_from: tuple[str, ...]
    default: float | tuple | None


@dataclasses.dataclass(frozen=True)
class LawInfo:
    """What the reports read of a controller or observer, as plain data (`describe` / `LawInfo.from_dict`).

    kind: "controller" or "observer"; options: the names of its static options; condition, boundary_params:
    as `Controller`'s (empty for an observer); margin: the law's margin function where its code is at hand
    (`describe` of a law), None for a description read back from a file.
    """

    kind: str
    name: str
    doc: str
    params: tuple[ParamInfo, ...]
    options: tuple[str, ...] = ()
    condition: str = ""
    boundary_params: tuple[str, ...] = ()
    margin: MarginFn | None = dataclasses.field(default=None, compare=False)

    def to_dict(self) -> dict:
        """JSON-able (the margin, code, left out)."""
        d = dataclasses.asdict(self)
        d.pop("margin")
        return d

    @classmethod
    def from_dict(cls, d: Mapping) -> LawInfo:
        params = tuple(
            ParamInfo(
                **{
                    **p,
                    "derived_from": tuple(p["derived_from"]),
                    "default": tuple(p["default"]) if isinstance(p["default"], list) else p["default"],
                }
            )
            for p in d["params"]
        )
        return cls(
            d["kind"], d["name"], d["doc"], params, tuple(d["options"]), d["condition"], tuple(d["boundary_params"])
        )


def _plain(default: Any) -> float | tuple:
    return tuple(float(x) for x in default) if isinstance(default, (list, tuple)) else float(default)


def describe(law: Controller | Observer) -> LawInfo:
    """The `LawInfo` of a controller or observer."""
    params = tuple(
        ParamInfo(
            p.name,
            p.unit,
            p.sign,
            p.per_channel,
            p.tunable,
            p.doc,
            p.derived,
            tuple(p.derived_from),
            None if p.derived else _plain(p.default),
        )
        for p in law.params
    )
    options = tuple(o.name for o in law.options)
    if isinstance(law, Controller):
        return LawInfo(
            "controller", law.name, law.doc, params, options, law.condition, tuple(law.boundary_params), law.margin
        )
    return LawInfo("observer", law.name, law.doc, params, options)


CONTROLLERS: dict[str, Controller] = {}
OBSERVERS: dict[str, Observer] = {}


def _register(registry: dict, kind: str, law: Any, cls: type, replace: bool) -> Any:
    names = [p.name for p in getattr(law, "params", ())]
    if len(set(names)) != len(names):
        raise ValueError(f"register_{kind}: {law.name!r} declares a parameter twice: {names}")
    return register(registry, kind, law, cls, replace)


def register_controller(law: Controller, replace: bool = False) -> Controller:
    """Make a control law available by name (``[controller] law = "<name>"``); returns it."""
    return _register(CONTROLLERS, "controller", law, Controller, replace)


def register_observer(observer: Observer, replace: bool = False) -> Observer:
    """Make an observer available by name (``[observer] kind = "<name>"``); returns it."""
    return _register(OBSERVERS, "observer", observer, Observer, replace)


def get_controller(name: str, **options: str) -> Controller:
    try:
        law = CONTROLLERS[name]
    except KeyError:
        raise KeyError(f"controller.law: unknown law {name!r}; allowed: {sorted(CONTROLLERS)}") from None
    return law.with_options(**options) if options else law


def get_observer(name: str) -> Observer:
    try:
        return OBSERVERS[name]
    except KeyError:
        raise KeyError(f"observer.kind: unknown observer {name!r}; allowed: {sorted(OBSERVERS)}") from None


def pair_params(controller: Controller, observer: Observer) -> tuple[Param, ...]:
    """The parameters of a (controller, observer) pair, the controller's first (names must not clash)."""
    clash = {p.name for p in controller.params} & {p.name for p in observer.params}
    if clash:
        raise ValueError(
            f"controller {controller.name!r} and observer {observer.name!r} both declare {sorted(clash)}; rename one"
        )
    return controller.params + observer.params
