"""The marginals of ``[uncertainty.params]`` and the payload's range, as frozen values: each kind once.

A parameter's table ``{dist, rel | sigma, trunc, a, b, mode, values}`` resolves (`check_param`) to the
JSON the results files store, and `marginal_of` reads that back into one of the classes below, registered
in `MARGINALS` by its ``dist``. A class holds everything about its kind:

- its keys (`Marginal.keys`, the declarations of ``uncertainty.params.<name>``) and their check;
- `Marginal.draw`: an independent draw from a sample's key (what a Monte Carlo sample takes);
- `Marginal.of_score`: the value whose quantile is Φ(z) of a standard-normal score z (the copula and the
  rare-event space, `mmjax.engine.dependence`, `mmjax.search.rare_event`);
- `Marginal.box`: the range it gives the worst-case / Sobol box (`mmjax.engine.box`);
- `Marginal.check_scale`: the largest uncertainty scale that keeps it positive (the sweep's scale axis);
- `Marginal.truncation` (a normal's ±k σ) and `Marginal.ties` (a data marginal's repeated values, for the
  rank correlation, `mmjax.config.dependence`).

s is the uncertainty scale (`mmjax.engine.sampling.UncertaintyScales.params`, traced): it multiplies rel
or σ, and scales a data value geometrically around the nominal. Draws and quantiles are written with the
primitives of `Ops` (JAX's, `mmjax.engine.dependence.JAX_OPS`), so config stays free of JAX; each formula
is the one the sampler always used, so every draw is bit for bit the same. A new marginal is one class
here, added to the `MARGINALS` table (tests/test_normal_marginal.py adds a toy one so).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any, ClassVar, Protocol

import numpy as np

from mmjax.config.schema import FLOAT, NONE, NONNEG, POS, STR, ConfigError, Key, check_value

NEGATIVE_PROBABILITY = 1e-9  # the largest P(parameter ≤ 0) an untruncated normal may give (`mmjax.config.uncertainty`)
BETA_MAX_SHAPE = 1000.0  # a, b: `mmjax.core.marginals.betainc_fixed`'s terms are accurate up to here
NORMAL_SIGMAS = 3.0  # an untruncated normal parameter's box: nominal·(1 ± 3·rel) (truncated: ± rel·trunc)
LOGNORMAL_SIGMAS = 3.0  # a lognormal parameter's box: nominal·exp(±3σ)

# the keys of uncertainty.params.<name>, each declared once (a marginal lists those it reads)
REL = Key(NONNEG, None, None, NONE, "relative half-range (uniform, beta, triangular) or σ (normal)")
SIGMA = Key(NONNEG, None, None, NONE, "σ of the log (lognormal)")
TRUNC = Key(POS, None, None, "σ", "a normal's truncation at ± trunc σ (absent: untruncated)")
SHAPE_A = Key(POS, None, None, NONE, "beta: first shape parameter")
SHAPE_B = Key(POS, None, None, NONE, "beta: second shape parameter")
MODE = Key(FLOAT, 0.0, None, NONE, "triangular: its peak at nominal·(1 + mode), |mode| ≤ rel")
VALUES = Key("list of floats", None, None, "SI", "data: identified values, resampled uniformly")


class Ops(Protocol):
    """The primitives a marginal draws with, on scalars (float64): `mmjax.engine.dependence.JAX_OPS`."""

    def uniform(self, key, lo: float, hi: float) -> Any: ...  # U[lo, hi)
    def normal(self, key) -> Any: ...  # N(0, 1)
    def truncated_normal(self, key, lo: float, hi: float) -> Any: ...  # N(0, 1) truncated to [lo, hi]
    def beta(self, key, a: float, b: float) -> Any: ...  # Beta(a, b)
    def randint(self, key, n: int) -> Any: ...  # uniform on 0, ..., n − 1
    def array(self, values) -> Any: ...  # a float64 array
    def exp(self, x) -> Any: ...
    def log(self, x) -> Any: ...
    def where(self, c, x, y) -> Any: ...
    def ndtr(self, z) -> Any: ...  # Φ(z)
    def beta_ppf(self, u, a: float, b: float) -> Any: ...
    def triangular_ppf(self, u, c: float) -> Any: ...  # triangular(−1, c, 1)
    def truncated_normal_ppf(self, u, t: float) -> Any: ...  # N(0, 1) truncated to [−t, t]
    def empirical_ppf(self, u, sorted_values) -> Any: ...


def normal_negative_probability(rel: float, scale: float = 1.0) -> float:
    """P(nominal·(1 + scale·rel·Z) ≤ 0) = Φ(−1/(scale·rel)) of an untruncated normal parameter."""
    width = scale * rel
    return 0.0 if width <= 0 else 0.5 * math.erfc(1 / (width * math.sqrt(2)))


def untruncated_positive_limit(rel: float) -> float:
    """The largest scale s at which an untruncated normal of `rel` keeps Φ(−1/(s·rel)) ≤ `NEGATIVE_PROBABILITY`
    (inf at rel = 0): bisection on the monotone tail probability of the width s·rel."""
    if rel <= 0:
        return math.inf
    lo, hi = 0.0, 1 / rel
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if normal_negative_probability(rel, mid) <= NEGATIVE_PROBABILITY else (lo, mid)
    return lo


def _rel(key: str, spec: Mapping, dist: str, what: str = "relative half-range") -> float:
    if "rel" not in spec:
        raise ConfigError(f"{key}.rel: required for dist = {dist!r} ({what})")
    return check_value(f"{key}.rel", spec["rel"], "non-negative float", None, None)


def _below_one(key: str, rel: float) -> float:
    if rel >= 1:
        raise ConfigError(f"{key}.rel: must be < 1 so the parameter stays positive, got {rel}")
    return rel


def _relative_scale(key: str, name: str, hi: float, rel: float) -> None:
    """The scale check of nominal·(1 + s·rel·T), T in [−1, 1]: s·rel < 1."""
    if hi * rel >= 1:
        raise ConfigError(
            f"{key}: scale {hi:g} × uncertainty.params.{name}.rel = {rel:g} gives ±{100 * hi * rel:.4g} %, "
            f"which can make {name} negative; allowed: scale < {1 / rel:.4g}"
        )


@dataclasses.dataclass(frozen=True)
class Marginal:
    """One parameter's distribution around its nominal value (a subclass per ``dist``; see the module)."""

    kind: ClassVar[str] = ""
    keys: ClassVar[dict[str, Key]] = {}  # the keys of uncertainty.params.<name> it reads, beside dist
    own: ClassVar[tuple[str, ...]] = ()  # of those, the keys no other dist takes (refused with another dist)
    box_uniform: ClassVar[bool] = False  # its quantile is lo + (hi − lo)·Φ(z) over its box (rare maps it so)

    @classmethod
    def check(cls, key: str, name: str, spec: Mapping) -> dict:
        """The resolved keys (beside dist) of a validated table `spec`; ConfigError naming `key`.<k>."""
        return {}

    @classmethod
    def foreign(cls, key: str, k: str, dist: str) -> str:
        """The error for its own key `k` given with another `dist`."""
        return f"{key}.{k}: only for dist = {cls.kind!r}, got dist = {dist!r}"

    @classmethod
    def of(cls, resolved: Mapping) -> Marginal:
        """From its resolved table (`check`'s keys; an older file's may lack one with a default)."""
        return cls(**{f.name: _frozen(resolved[f.name]) for f in dataclasses.fields(cls) if f.name in resolved})

    def draw(self, ops: Ops, key, nominal, s):
        """An independent draw (scalar) from `key` at scale s."""
        raise NotImplementedError

    def of_score(self, ops: Ops, nominal, z, s):
        """The value (scalar) whose quantile is Φ(z), z a standard-normal score, at scale s."""
        raise NotImplementedError

    def box(self, nominal: float) -> tuple[float, float]:
        """(lo, hi): the range it gives the uncertainty box."""
        raise NotImplementedError

    def check_scale(self, key: str, name: str, hi: float) -> None:
        """ConfigError (naming `key`, the sweep axis) when scale `hi` can make the parameter ≤ 0."""

    @property
    def truncation(self) -> float | None:
        """k of a normal truncated to ±k σ (None: untruncated, or not a normal)."""
        return None

    @property
    def ties(self) -> np.ndarray | None:
        """The probabilities (K,) of a discrete marginal's distinct values, ascending; None: continuous."""
        return None


def _frozen(v):
    return tuple(v) if isinstance(v, list | tuple) else v


@dataclasses.dataclass(frozen=True)
class Uniform(Marginal):
    """nominal·(1 + s·rel·U(−1, 1)), rel < 1."""

    kind: ClassVar[str] = "uniform"
    keys: ClassVar[dict[str, Key]] = {"rel": REL}
    box_uniform: ClassVar[bool] = True
    rel: float = 0.0

    @classmethod
    def check(cls, key, name, spec):
        return {"rel": _below_one(key, _rel(key, spec, cls.kind, "relative half-range or σ"))}

    def draw(self, ops, key, nominal, s):
        return nominal * (1 + s * self.rel * ops.uniform(key, -1.0, 1.0))

    def of_score(self, ops, nominal, z, s):
        return nominal * (1 + s * self.rel * (2 * ops.ndtr(z) - 1))

    def box(self, nominal):
        return nominal * (1 - self.rel), nominal * (1 + self.rel)

    def check_scale(self, key, name, hi):
        _relative_scale(key, name, hi, self.rel)


@dataclasses.dataclass(frozen=True)
class Normal(Marginal):
    """nominal·(1 + s·rel·Z), Z ~ N(0, 1), untruncated, or truncated to [−trunc, trunc] (rel·trunc < 1). An
    untruncated one is refused where P(≤ 0) = Φ(−1/rel) > `NEGATIVE_PROBABILITY`."""

    kind: ClassVar[str] = "normal"
    keys: ClassVar[dict[str, Key]] = {"rel": REL, "trunc": TRUNC}
    own: ClassVar[tuple[str, ...]] = ("trunc",)
    rel: float = 0.0
    trunc: float | None = None

    @classmethod
    def check(cls, key, name, spec):
        out = {"rel": _rel(key, spec, cls.kind, "relative half-range or σ")}
        if spec.get("trunc", TRUNC.default) is not None:
            out["trunc"] = check_value(f"{key}.trunc", spec["trunc"], "positive float", None, None)
            if out["rel"] * out["trunc"] >= 1:
                raise ConfigError(f"{key}: rel·trunc must be < 1 so the parameter stays positive")
        elif normal_negative_probability(out["rel"]) > NEGATIVE_PROBABILITY:
            raise ConfigError(
                f"{key}: an untruncated normal of rel = {out['rel']:g} makes {name} ≤ 0 with probability "
                f"{normal_negative_probability(out['rel']):.2g} (allowed: ≤ {NEGATIVE_PROBABILITY:g}, "
                f"rel ≤ {untruncated_positive_limit(1.0):.4g}); use dist = 'lognormal' or truncate it "
                f"(trunc = k σ with rel·k < 1)"
            )
        return out

    @classmethod
    def foreign(cls, key, k, dist):
        return f"{key}.{k}: only a normal is truncated (dist = 'normal'), got dist = {dist!r}"

    def draw(self, ops, key, nominal, s):
        z = ops.normal(key) if self.trunc is None else ops.truncated_normal(key, -self.trunc, self.trunc)
        return nominal * (1 + s * self.rel * z)

    def of_score(self, ops, nominal, z, s):  # untruncated: z itself; truncated at ±trunc σ: its quantile
        z = z if self.trunc is None else ops.truncated_normal_ppf(ops.ndtr(z), self.trunc)
        return nominal * (1 + s * self.rel * z)

    def box(self, nominal):
        k = NORMAL_SIGMAS if self.trunc is None else self.trunc
        return nominal * (1 - self.rel * k), nominal * (1 + self.rel * k)

    def positive_limit(self) -> float:
        """The largest scale that keeps it positive: rel·trunc·s < 1 truncated, else `untruncated_positive_limit`."""
        if self.rel <= 0:
            return math.inf
        return 1 / (self.rel * self.trunc) if self.trunc is not None else untruncated_positive_limit(self.rel)

    def check_scale(self, key, name, hi):
        if self.trunc is not None and hi * self.rel * self.trunc >= 1:
            raise ConfigError(
                f"{key}: scale {hi:g} × uncertainty.params.{name}.rel·trunc = {self.rel * self.trunc:g} can make "
                f"{name} negative; allowed: scale < {1 / (self.rel * self.trunc):.4g}"
            )
        if self.trunc is None and hi > self.positive_limit():
            raise ConfigError(
                f"{key}: scale {hi:g} × uncertainty.params.{name}.rel = {self.rel:g} (untruncated normal) makes "
                f"{name} ≤ 0 with probability {normal_negative_probability(self.rel, hi):.2g} (allowed: "
                f"≤ {NEGATIVE_PROBABILITY:g}, scale ≤ {self.positive_limit():.4g}); use dist = 'lognormal' or "
                f"truncate it (trunc = k σ)"
            )

    @property
    def truncation(self):
        return None if self.trunc is None else float(self.trunc)


@dataclasses.dataclass(frozen=True)
class Lognormal(Marginal):
    """nominal·exp(s·σ·Z), Z ~ N(0, 1)."""

    kind: ClassVar[str] = "lognormal"
    keys: ClassVar[dict[str, Key]] = {"sigma": SIGMA}
    sigma: float = 0.0

    @classmethod
    def check(cls, key, name, spec):
        if "sigma" not in spec:
            raise ConfigError(f"{key}.sigma: required for dist = 'lognormal' (σ of the log)")
        return {"sigma": check_value(f"{key}.sigma", spec["sigma"], "non-negative float", None, None)}

    def draw(self, ops, key, nominal, s):
        return nominal * ops.exp(s * self.sigma * ops.normal(key))

    def of_score(self, ops, nominal, z, s):
        return nominal * ops.exp(s * self.sigma * z)  # F⁻¹(Φ(z)) = exp(σ z), no round trip

    def box(self, nominal):
        w = LOGNORMAL_SIGMAS * self.sigma
        return nominal * math.exp(-w), nominal * math.exp(w)


@dataclasses.dataclass(frozen=True)
class Beta(Marginal):
    """nominal·(1 + s·rel·(2B − 1)), B ~ Beta(a, b), rel < 1."""

    kind: ClassVar[str] = "beta"
    keys: ClassVar[dict[str, Key]] = {"rel": REL, "a": SHAPE_A, "b": SHAPE_B}
    own: ClassVar[tuple[str, ...]] = ("a", "b")
    rel: float = 0.0
    a: float = 1.0
    b: float = 1.0

    @classmethod
    def check(cls, key, name, spec):
        out = {"rel": _below_one(key, _rel(key, spec, cls.kind))}
        for k in ("a", "b"):
            if k not in spec:
                raise ConfigError(f"{key}.{k}: required for dist = 'beta' (shape parameter > 0)")
            out[k] = check_value(f"{key}.{k}", spec[k], "positive float", None, None)
            if out[k] > BETA_MAX_SHAPE:
                raise ConfigError(f"{key}.{k}: at most {BETA_MAX_SHAPE:g} (the beta quantile's accuracy), got {out[k]}")
        return out

    def draw(self, ops, key, nominal, s):
        return nominal * (1 + s * self.rel * (2 * ops.beta(key, self.a, self.b) - 1))

    def of_score(self, ops, nominal, z, s):
        return nominal * (1 + s * self.rel * (2 * ops.beta_ppf(ops.ndtr(z), self.a, self.b) - 1))

    def box(self, nominal):
        return nominal * (1 - self.rel), nominal * (1 + self.rel)

    def check_scale(self, key, name, hi):
        _relative_scale(key, name, hi, self.rel)


@dataclasses.dataclass(frozen=True)
class Triangular(Marginal):
    """nominal·(1 + s·rel·T), T triangular on [−1, 1] peaking at mode / rel (nominal·(1 + mode)), rel < 1."""

    kind: ClassVar[str] = "triangular"
    keys: ClassVar[dict[str, Key]] = {"rel": REL, "mode": MODE}
    own: ClassVar[tuple[str, ...]] = ("mode",)
    rel: float = 0.0
    mode: float = 0.0

    @classmethod
    def check(cls, key, name, spec):
        rel = _below_one(key, _rel(key, spec, cls.kind))
        mode = check_value(f"{key}.mode", spec.get("mode", MODE.default), "float", None, None)
        if abs(mode) > rel:
            raise ConfigError(
                f"{key}.mode: the mode's relative offset must lie in [-rel, rel] = [{-rel}, {rel}], got {mode}"
            )
        return {"rel": rel, "mode": mode}

    @property
    def peak(self) -> float:
        """The mode of T on [−1, 1]."""
        return self.mode / self.rel if self.rel > 0 else 0.0

    def draw(self, ops, key, nominal, s):
        return nominal * (1 + s * self.rel * ops.triangular_ppf(ops.uniform(key, 0.0, 1.0), self.peak))

    def of_score(self, ops, nominal, z, s):
        return nominal * (1 + s * self.rel * ops.triangular_ppf(ops.ndtr(z), self.peak))

    def box(self, nominal):
        return nominal * (1 - self.rel), nominal * (1 + self.rel)

    def check_scale(self, key, name, hi):
        _relative_scale(key, name, hi, self.rel)


def tie_levels(values) -> np.ndarray:
    """The probabilities (K,) of the distinct `values` of a data marginal, ascending (each listed value drawn
    with probability 1/m: a repeated value is a tie of larger weight)."""
    _, counts = np.unique(np.asarray(values, np.float64), return_counts=True)
    return counts / counts.sum()


@dataclasses.dataclass(frozen=True)
class Data(Marginal):
    """One of the identified `values` (SI, > 0), uniformly; at scale s, nominal·(x / nominal)^s (x at s = 1)."""

    kind: ClassVar[str] = "data"
    keys: ClassVar[dict[str, Key]] = {"values": VALUES}
    own: ClassVar[tuple[str, ...]] = ("values",)
    values: tuple[float, ...] = ()

    @classmethod
    def check(cls, key, name, spec):
        v = spec.get("values")
        if not isinstance(v, list | tuple) or len(v) < 2:
            raise ConfigError(
                f"{key}.values: required for dist = 'data': a list of at least 2 identified values (SI, > 0), got {v!r}"
            )
        values = [check_value(f"{key}.values[{i}]", x, "positive float", None, None) for i, x in enumerate(v)]
        if min(values) == max(values):
            raise ConfigError(f"{key}.values: all values are equal ({values[0]}); use dist = 'fixed'")
        return {"values": values}

    @staticmethod
    def _scaled(ops, nominal, x, s):
        """A data value x scaled geometrically around the nominal by s (x itself at s = 1)."""
        return ops.where(s == 1, x, nominal * ops.exp(s * ops.log(x / nominal)))

    def draw(self, ops, key, nominal, s):
        values = ops.array(self.values)
        return self._scaled(ops, nominal, values[ops.randint(key, values.shape[0])], s)

    def of_score(self, ops, nominal, z, s):
        x = ops.empirical_ppf(ops.ndtr(z), np.sort(np.asarray(self.values, np.float64)))
        return self._scaled(ops, nominal, x, s)

    def box(self, nominal):
        return min(self.values), max(self.values)

    @property
    def ties(self):
        return tie_levels(self.values)


@dataclasses.dataclass(frozen=True)
class Fixed(Marginal):
    """Not drawn: the nominal value."""

    kind: ClassVar[str] = "fixed"


# dist -> its marginal, the one table of them (the order of the choices of uncertainty.params.<name>.dist)
MARGINALS: dict[str, type[Marginal]] = {m.kind: m for m in (Fixed, Uniform, Normal, Lognormal, Beta, Triangular, Data)}


def param_keys() -> dict[str, Key]:
    """The keys of uncertainty.params.<name> (one physical parameter of the model; its nominal value: the
    model's): dist, among `MARGINALS`, and the keys of every marginal, read from the table when called."""
    dist = Key(STR, "uniform", tuple(MARGINALS), NONE, "its distribution around the nominal value")
    return {"dist": dist, **{k: key for m in MARGINALS.values() for k, key in m.keys.items()}}


DISTRIBUTIONS = tuple(MARGINALS)  # the shipped ones, for the config reference
PARAM_KEYS = param_keys()


def check_param(key: str, name: str, spec: Mapping) -> dict:
    """The resolved table ``{dist, ...}`` of ``uncertainty.params.<name>`` (`key`); `spec`: its keys checked
    against `param_keys`. A key that belongs to another dist is refused."""
    dist = check_value(f"{key}.dist", spec.get("dist", PARAM_KEYS["dist"].default), STR, tuple(MARGINALS), None)
    cls = MARGINALS[dist]
    out = {"dist": dist, **cls.check(key, name, spec)}
    for other in MARGINALS.values():
        for k in other.own:
            if k in spec and other is not cls:
                raise ConfigError(other.foreign(key, k, dist))
    return out


def marginal_of(resolved: Mapping) -> Marginal:
    """The marginal of a resolved ``uncertainty.params.<name>`` table (`check_param`'s, or a results file's)."""
    return MARGINALS[resolved.get("dist", PARAM_KEYS["dist"].default)].of(resolved)


def drawn_marginals(params: Mapping | None) -> dict[str, Marginal]:
    """{name: marginal} of the resolved ``uncertainty.params`` that are drawn (not ``fixed``), in order."""
    out = {name: marginal_of(spec) for name, spec in (params or {}).items()}
    return {name: m for name, m in out.items() if not isinstance(m, Fixed)}


@dataclasses.dataclass(frozen=True)
class Range(Marginal):
    """An absolute range [lo, hi], uniform, scaled by s (the payload's mass, kg); not a dist of a parameter."""

    kind: ClassVar[str] = "uniform"
    box_uniform: ClassVar[bool] = True
    lo: float = 0.0
    hi: float = 0.0

    def draw(self, ops, key, nominal, s):
        return s * ops.uniform(key, self.lo, self.hi)

    def of_score(self, ops, nominal, z, s):
        return s * (self.lo + (self.hi - self.lo) * ops.ndtr(z))

    def box(self, nominal):
        return self.lo, self.hi


__all__ = [
    "BETA_MAX_SHAPE",
    "DISTRIBUTIONS",
    "LOGNORMAL_SIGMAS",
    "MARGINALS",
    "NEGATIVE_PROBABILITY",
    "NORMAL_SIGMAS",
    "PARAM_KEYS",
    "Beta",
    "Data",
    "Fixed",
    "Lognormal",
    "Marginal",
    "Normal",
    "Ops",
    "Range",
    "Triangular",
    "Uniform",
    "check_param",
    "drawn_marginals",
    "marginal_of",
    "normal_negative_probability",
    "param_keys",
    "tie_levels",
    "untruncated_positive_limit",
]
