"""What a control law or observer declares about its parameters and options (plain data, no JAX).

A `Param` is a traced number of the law (per channel (n,) or scalar ()), with
its default, unit, sign and whether tuning may change it. An `Option` is a
static choice (a string among `choices`, e.g. the switching function), fixed
when the law is built. Config validation, sweeps, tuning, reports and results
files read these declarations; the law's functions read the values.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping

# the sign a parameter's values must have
POSITIVE, NONNEGATIVE, REAL = "positive", "non-negative", "real"
SIGNS = (POSITIVE, NONNEGATIVE, REAL)


@dataclasses.dataclass(frozen=True)
class Param:
    """One parameter of a controller or observer.

    name: the key in ``[controller]`` / ``[observer]``, in sweep axes and in ``tune.gains``.
    default: a number; or a function ``default(values, context) -> value`` of the law's other values
        and the nominal model at the initial state (`LawContext`), e.g. the NDO's L0 from its bandwidth.
        A config may leave such a parameter unset (None) to get it.
    unit: for tables and figures (e.g. "1/s"; "M/s" reads "units of M per second").
    sign: `POSITIVE`, `NONNEGATIVE` or `REAL`: the values allowed, and how tuning parameterizes it.
    per_channel: a value per channel (n,); False: one scalar ().
    tunable: whether ``tune.gains`` may list it.
    doc: one line for the docs and the config reference.
    derived_from: the other parameters a derived default reads (a sweep may not set both).
    """

    name: str
    default: float | Callable
    unit: str = ""
    sign: str = POSITIVE
    per_channel: bool = True
    tunable: bool = True
    doc: str = ""
    derived_from: tuple[str, ...] = ()

    def __post_init__(self):
        if self.sign not in SIGNS:
            raise ValueError(f"Param {self.name!r}: sign {self.sign!r}; allowed: {list(SIGNS)}")

    @property
    def derived(self) -> bool:
        """Whether the default is computed from the other values (see `default`)."""
        return callable(self.default)


@dataclasses.dataclass(frozen=True)
class Option:
    """A static choice of a law: one of `choices` (strings); the first is the default."""

    name: str
    choices: tuple[str, ...]
    doc: str = ""

    @property
    def default(self) -> str:
        return self.choices[0]


@dataclasses.dataclass(frozen=True)
class LawContext:
    """What a derived default may use: n channels and the nominal mass matrix at the initial state.

    mass_q0: M̂(q0), (n, n) nested lists or an array (host values, float).
    """

    n: int
    mass_q0: object


def declared(params: tuple[Param, ...], name: str) -> Param:
    """The parameter called `name` (KeyError naming the allowed ones)."""
    for p in params:
        if p.name == name:
            return p
    raise KeyError(f"{name!r}; allowed: {[p.name for p in params]}")


def resolve_values(params: tuple[Param, ...], values: Mapping, context: LawContext) -> dict:
    """Values of every parameter: given ones as they are (floats, lists of n floats), unset (None)
    derived ones from their default function, in declaration order (a derived default may read
    earlier ones)."""
    out: dict = {}
    for p in params:
        v = values.get(p.name)
        if v is None:
            if not p.derived:
                raise ValueError(f"{p.name}: no value and no default")
            v = p.default({**values, **out}, context)
        out[p.name] = v
    return out
