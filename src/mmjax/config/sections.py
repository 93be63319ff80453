"""The resolved config as frozen, typed sections: `Config`, built once from a validated config.

A section with fixed keys is a frozen dataclass of `mmjax.config.section_types` whose fields are its
schema's keys, every default filled in (`SCHEMA`, `TUNE_SCHEMA`, `WORST_SCHEMA`, `SENSITIVITY_SCHEMA`,
`RARE_SCHEMA`, `VERIFY_SCHEMA`, `SWEEP_KEYS`): one list of keys per section, the one validation checks.
A table whose keys are data (``model.params``, the uncertainty families, a law's parameters) is a read-only
`Table` (`mmjax.config.frozen`); lists are tuples. `Config.json`
and `Config.hash` are computed here, once: the results files, the run folders and the journals take
them from here, and the program caches key on the sections themselves (`Config.key_without`).

`Config.of` reads any validated config, also one read back from a results file of an older mmjax:
a key or section it lacks takes its default (``[tune]`` and ``[sweep]``: None, no such job).
"""

from __future__ import annotations

import dataclasses
import types
from collections.abc import Mapping
from typing import Any

from mmjax.config.dependence import CORRELATION_KEYS, Correlation
from mmjax.config.frozen import Table, freeze
from mmjax.config.loading import config_hash, from_json, to_json
from mmjax.config.marginals import PARAM_KEYS, Marginal, Range, drawn_marginals
from mmjax.config.rare import RARE_SCHEMA
from mmjax.config.schema import SCHEMA, Key
from mmjax.config.section_types import (
    DisturbanceSection,
    InitialSection,
    LawSection,
    McSection,
    ModelSection,
    OutputSection,
    RareSection,
    ReferenceSection,
    RunSection,
    SensitivitySection,
    SimulationSection,
    SweepSection,
    TuneSection,
    VariantSection,
    VerifySection,
    WorstSection,
)
from mmjax.config.sweep import AXIS_KEYS, SWEEP_KEYS
from mmjax.config.tune import TUNE_SCHEMA
from mmjax.config.uncertainty import (
    DISTURBANCE_KEYS,
    IMPLEMENTATION_KEYS,
    MULTISINE_KEYS,
    NOISE_KEYS,
    STEP_KEYS,
    UNCERTAINTY_KEYS,
)
from mmjax.config.verify import VERIFY_SCHEMA
from mmjax.config.worst import SENSITIVITY_SCHEMA, WORST_SCHEMA
from mmjax.domain.choices import variant_label

# the families of [uncertainty] typed as `Uncertainty` attributes beside the parameters' (each its resolved
# value, None where absent; `mmjax.engine.sampling` draws them); the disturbance's stays a table
FAMILIES = ("viscous", "coulomb", "q0", "qd0", "pose0", "q_noise", "qd_noise", "tau_max_rel", *IMPLEMENTATION_KEYS)


class Uncertainty(Table):
    """The resolved ``[uncertainty]``: a read-only table of its families as resolved (absent ones absent;
    what the JSON and the reports show), with the families typed once:

    params: {name: `mmjax.config.marginals.Marginal`} of the drawn parameters (``fixed`` ones left out);
    payload: the payload's `Range` (None: no payload drawn); correlation: the `Correlation` of
    ``[uncertainty.correlation]`` (None: the inputs are independent); and one attribute per name of
    `FAMILIES` (viscous, q0, tau_max_rel, input_delay, ...: its resolved value, tuples; None where absent).
    Everything past `mmjax.config` reads these families through the attributes."""

    __slots__ = ("params", "payload", "correlation", *FAMILIES)
    params: Mapping[str, Marginal]
    payload: Range | None
    correlation: Correlation | None
    # the `FAMILIES` (a range [lo, hi], per channel n ranges or n floats; the scalars tau_max_rel and markov_time)
    viscous: tuple[Any, ...] | None
    coulomb: tuple[Any, ...] | None
    q0: tuple[float, ...] | None
    qd0: tuple[float, ...] | None
    pose0: tuple[float, ...] | None
    q_noise: tuple[float, ...] | None
    qd_noise: tuple[float, ...] | None
    tau_max_rel: float | None
    input_delay: tuple[int, int] | None
    measurement_delay: tuple[int, int] | None
    actuator_bandwidth: tuple[Any, ...] | None
    q_bias: tuple[float, ...] | None
    qd_bias: tuple[float, ...] | None
    q_markov: tuple[float, ...] | None
    qd_markov: tuple[float, ...] | None
    markov_time: float | None

    def __init__(self, items: Mapping[str, Any]):
        super().__init__(items)
        self.params = types.MappingProxyType(drawn_marginals(items.get("params")))
        self.payload = Range(*items["payload"]) if items.get("payload") is not None else None
        corr = items.get("correlation")
        self.correlation = Correlation.of(corr, self.params, self.payload) if corr else None
        for name in FAMILIES:
            setattr(self, name, self._items.get(name))

    @property
    def friction(self) -> bool:
        """Whether joint friction is drawn (viscous or Coulomb)."""
        return self.viscous is not None or self.coulomb is not None

    @property
    def implementation_drawn(self) -> frozenset[str]:
        """The implementation families it draws (`IMPLEMENTATION_KEYS` present)."""
        return frozenset(k for k in IMPLEMENTATION_KEYS if getattr(self, k) is not None)

    def __reduce__(self):  # pickled and copied as its table: the typed values are made again from it
        return type(self), (dict(self._items),)

    def __repr__(self) -> str:
        return f"Uncertainty({self._items!r})"


def _read(cls, given: Mapping | None, defaults: Mapping):
    """A section object from a validated table; a key it lacks (an older file) takes its default."""
    given = given or {}
    return cls(
        **{
            f.name: freeze(given[f.name] if f.name in given else defaults[f.name].default)
            for f in dataclasses.fields(cls)
        }
    )


# a resolved [sweep] has every key (check_sweep fills them): its fields take no default
_SWEEP_KEYS = {k: Key(key.kind, None, key.choices, key.unit, key.meaning) for k, key in SWEEP_KEYS.items()}

# every section of fixed keys, and the keys of its tables ([[sweep.axes]], [uncertainty]'s) -> their declarations,
# each a `mmjax.config.schema.Key` with its unit and meaning: what the config reference and `mmjax <job> --help` print
SECTION_KEYS: dict[str, Mapping[str, Key]] = {
    **SCHEMA,
    "sweep": SWEEP_KEYS,
    "sweep.axes": AXIS_KEYS,
    "tune": TUNE_SCHEMA,
    "worst": WORST_SCHEMA,
    "sensitivity": SENSITIVITY_SCHEMA,
    "rare": RARE_SCHEMA,
    "verify": VERIFY_SCHEMA,
    "uncertainty": UNCERTAINTY_KEYS,
    "uncertainty.params.<name>": PARAM_KEYS,
    "uncertainty.correlation": CORRELATION_KEYS,
    "uncertainty.disturbance": DISTURBANCE_KEYS,
    "uncertainty.disturbance.multisine": MULTISINE_KEYS,
    "uncertainty.disturbance.steps": STEP_KEYS,
    "uncertainty.disturbance.noise": NOISE_KEYS,
}


@dataclasses.dataclass(frozen=True)
class Config:
    """A validated config, frozen and typed, with its JSON text and hash (computed once).

    Sections as in the TOML; ``uncertainty`` is the `Uncertainty` of the drawn families (absent ones absent);
    ``sweep`` and ``tune`` are None in a config without them; ``mc.variants`` holds the
    `VariantSection`s of ``[[mc.variants]]``.
    """

    run: RunSection
    model: ModelSection
    controller: LawSection
    observer: LawSection
    reference: ReferenceSection
    disturbance: DisturbanceSection
    simulation: SimulationSection
    initial: InitialSection
    output: OutputSection
    mc: McSection
    uncertainty: Uncertainty
    sweep: SweepSection | None
    tune: TuneSection | None
    worst: WorstSection | None
    sensitivity: SensitivitySection | None
    rare: RareSection | None
    verify: VerifySection | None
    json: str = dataclasses.field(repr=False)
    hash: str = dataclasses.field(repr=False)

    @classmethod
    def of(cls, cfg: Mapping | Config) -> Config:
        """From a validated config (`mmjax.config.validate`), or one read back from a results file."""
        if isinstance(cfg, Config):
            return cfg
        text = to_json(cfg)
        law = SCHEMA["controller"]["law"][1], SCHEMA["observer"]["kind"][1]
        mc = cfg.get("mc") or {}
        variants = tuple(
            VariantSection(
                v["name"],
                v["label"],
                LawSection.of(v["controller"], "law", law[0]),
                LawSection.of(v["observer"], "kind", law[1]),
            )
            for v in mc.get("variants") or ()
        )

        def section(c, name, keys):
            return _read(c, cfg.get(name), keys)

        def optional(c, name, keys):  # None: the config has no such job
            return _read(c, cfg[name], keys) if cfg.get(name) else None

        return cls(
            run=section(RunSection, "run", SCHEMA["run"]),
            model=section(ModelSection, "model", SCHEMA["model"]),
            controller=LawSection.of(cfg.get("controller") or {}, "law", law[0]),
            observer=LawSection.of(cfg.get("observer") or {}, "kind", law[1]),
            reference=section(ReferenceSection, "reference", SCHEMA["reference"]),
            disturbance=section(DisturbanceSection, "disturbance", SCHEMA["disturbance"]),
            simulation=section(SimulationSection, "simulation", SCHEMA["simulation"]),
            initial=section(InitialSection, "initial", SCHEMA["initial"]),
            output=section(OutputSection, "output", SCHEMA["output"]),
            mc=dataclasses.replace(section(McSection, "mc", SCHEMA["mc"]), variants=variants),
            uncertainty=Uncertainty(cfg.get("uncertainty") or {}),
            sweep=optional(SweepSection, "sweep", _SWEEP_KEYS),
            tune=optional(TuneSection, "tune", TUNE_SCHEMA),
            worst=optional(WorstSection, "worst", WORST_SCHEMA),
            sensitivity=optional(SensitivitySection, "sensitivity", SENSITIVITY_SCHEMA),
            rare=optional(RareSection, "rare", RARE_SCHEMA),
            verify=optional(VerifySection, "verify", VERIFY_SCHEMA),
            json=text,
            hash=config_hash(text),
        )

    def key_without(self, *sections: str) -> tuple:
        """((name, section), ...) of every section but `sections`, with the run's seed and not its name: what a
        compiled program of this config depends on, for the program caches (`mmjax.engine.programs`)."""
        skip = {"run", "json", "hash", *sections}
        return (
            ("run.seed", self.run.seed),
            *((f.name, getattr(self, f.name)) for f in dataclasses.fields(self) if f.name not in skip),
        )

    def to_dict(self) -> dict:
        """The plain config (JSON-able dict of lists), as validated: for TOML and for `validate` again."""
        return from_json(self.json)

    @property
    def variant_names(self) -> list[str]:
        """The run's variants in order: the ``[[mc.variants]]`` names, or else the observers of
        ``mc.observers`` (each the group of its metrics in results files)."""
        return [v.name for v in self.mc.variants] or list(self.mc.observers)

    @property
    def variant_labels(self) -> dict[str, str]:
        """How figures name each variant: its ``label``; for observer variants, "SMC + NDO" style names."""
        given = {v.name: v.label for v in self.mc.variants}
        return {n: given.get(n) or variant_label(n, self.controller.name) for n in self.variant_names}

    @property
    def variant_observers(self) -> dict[str, str]:
        """The observer (``kind``) of each variant: its own, or the variant's name for ``mc.observers``."""
        given = {v.name: v.observer.name for v in self.mc.variants}
        return {n: given.get(n, n) for n in self.variant_names}
