"""The frozen, typed config (`mmjax.config.Config`): one list of keys per section (its schema), read-only,
the plain dict round trip, older configs read with defaults, the JSON and hash computed once, and the
program-cache key that leaves out what does not change a program. No JAX compiles here."""

from __future__ import annotations

import dataclasses
import types
import typing

import pytest

from mmjax import validate
from mmjax.config import SCHEMA, Config, config_hash, load_config, ready_configs, to_json
from mmjax.config import schema as kinds
from mmjax.config import section_types as st
from mmjax.config.frozen import Table, freeze
from mmjax.config.rare import RARE_SCHEMA
from mmjax.config.sections import FAMILIES, Uncertainty
from mmjax.config.sweep import SWEEP_KEYS
from mmjax.config.tune import TUNE_SCHEMA
from mmjax.config.verify import VERIFY_SCHEMA
from mmjax.config.worst import SENSITIVITY_SCHEMA, WORST_SCHEMA

TUNE = {"tune": {"gains": ["k"], "steps": 4, "steps_per_call": 2}}


@pytest.fixture(scope="module")
def cfg() -> Config:
    return Config.of(validate(TUNE))


def test_every_section_has_exactly_its_schemas_keys(cfg):
    for name, keys in SCHEMA.items():
        if name not in ("controller", "observer"):
            assert [f.name for f in dataclasses.fields(getattr(cfg, name))] == list(keys), name
    for name, keys in (("tune", TUNE_SCHEMA), ("worst", WORST_SCHEMA), ("sensitivity", SENSITIVITY_SCHEMA)):
        assert [f.name for f in dataclasses.fields(getattr(cfg, name))] == list(keys), name


# a schema kind (`mmjax.config.schema`; [tune] spells some its own way) -> its field's annotation, as written in
# `mmjax.config.section_types` (a None default adds "| None"); the lists of tables by (section, key)
KIND_TYPES = {
    **dict.fromkeys((kinds.FLOAT, kinds.POS, kinds.NONNEG, "pos", "nonneg"), "float"),
    **dict.fromkeys((kinds.INT_POS, kinds.INT_NONNEG, "int", "int0"), "int"),
    **dict.fromkeys((kinds.STR, "str"), "str"),
    **dict.fromkeys((kinds.BOOL, "bool"), "bool"),
    **dict.fromkeys((kinds.VEC, kinds.VEC_POS, kinds.VEC_NONNEG, kinds.VEC_POS_INF, "vec_nonneg"), "PerChannel"),
    kinds.POSE_VEC: "tuple[float, ...]",
    **dict.fromkeys((kinds.STRLIST, "list"), "tuple[str, ...]"),
    kinds.DICT: "Table",
    **dict.fromkeys((kinds.SEGMENT, kinds.AUTO_INT_NONNEG, kinds.AUTO_INT_POS), "int | str"),
}
LISTS = {("mc", "variants"): "tuple[VariantSection, ...]", ("sweep", "axes"): "tuple[Table, ...]"}
SECTIONS = [
    *(
        (getattr(st, f"{name.capitalize()}Section"), name, SCHEMA[name])
        for name in SCHEMA
        if name not in ("controller", "observer")
    ),
    (st.TuneSection, "tune", TUNE_SCHEMA),
    (st.WorstSection, "worst", WORST_SCHEMA),
    (st.SensitivitySection, "sensitivity", SENSITIVITY_SCHEMA),
    (st.RareSection, "rare", RARE_SCHEMA),
    (st.VerifySection, "verify", VERIFY_SCHEMA),
    (st.SweepSection, "sweep", SWEEP_KEYS),  # resolved with every key (check_sweep): no defaults
]


def _is(value, tp) -> bool:
    """Whether `value` is of the (evaluated) annotation `tp`: unions, tuple[X, ...], classes."""
    if isinstance(tp, types.UnionType) or typing.get_origin(tp) is typing.Union:
        return any(_is(value, t) for t in typing.get_args(tp))
    if typing.get_origin(tp) is tuple:
        (item, _) = typing.get_args(tp)
        return isinstance(value, tuple) and all(_is(x, item) for x in value)
    if tp is float:
        return isinstance(value, float)
    return isinstance(value, type(None) if tp is None else tp) and not (tp is int and isinstance(value, bool))


@pytest.mark.parametrize("cls, name, keys", SECTIONS, ids=[s[1] for s in SECTIONS])
def test_each_section_class_declares_its_schemas_keys_types_and_defaults(cls, name, keys):
    """The source's dataclasses against the schema (the one place of kind and default): same keys in order,
    the annotation of each kind, the schema's default frozen, and that default of the annotated type."""
    fields = dataclasses.fields(cls)
    hints = typing.get_type_hints(cls, vars(st))
    assert [f.name for f in fields] == list(keys), name
    defaults = name != "sweep"
    for f in fields:
        key = keys[f.name]
        expected = LISTS.get((name, f.name)) or KIND_TYPES[key.kind]
        expected += " | None" if defaults and key.default is None else ""
        assert f.type == expected, f"{name}.{f.name}: annotated {f.type}, its kind {key.kind!r} is {expected}"
        if not defaults:
            assert f.default is dataclasses.MISSING, f"{name}.{f.name}"
            continue
        assert f.default == freeze(key.default), f"{name}.{f.name}: default {f.default!r}, the schema's {key.default!r}"
        assert _is(f.default, hints[f.name]), f"{name}.{f.name}: default {f.default!r} is no {f.type}"
    assert cls.__dataclass_params__.frozen, name


def test_the_uncertainty_families_are_annotated():
    assert [n for n in typing.get_type_hints(Uncertainty) if n in FAMILIES] == list(FAMILIES)


def test_defaults_filled_and_laws_by_name(cfg):
    assert cfg.mc.samples == 4096 and cfg.simulation.tau_max == (float("inf"),) * 3
    assert cfg.worst.starts == WORST_SCHEMA["starts"][1] and cfg.worst.horizon == cfg.simulation.horizon
    assert cfg.sensitivity.base_samples == SENSITIVITY_SCHEMA["base_samples"][1]
    assert cfg.sweep is None and cfg.tune.gains == ("k",)
    assert cfg.controller.name == "smc" and cfg.controller.values["c1"] == (5.0, 5.0, 5.0)
    assert cfg.observer.name == "ndo" and cfg.observer.values["L0"] is None  # derived: resolved by the engine
    assert cfg.variant_names == ["ndo", "none"] and cfg.variant_labels["none"] == "SMC alone"


def test_read_only(cfg):
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.mc.samples = 1
    with pytest.raises(TypeError):
        cfg.controller.values["c1"] = (1.0, 1.0, 1.0)
    assert isinstance(cfg.uncertainty, Table) and isinstance(cfg.simulation.tau_max, tuple)


def test_plain_round_trip_json_and_hash_once(cfg):
    plain = cfg.to_dict()
    assert validate(plain) == plain and Config.of(plain) == cfg
    assert cfg.json == to_json(plain) and cfg.hash == config_hash(cfg.json)
    assert Config.of(cfg) is cfg  # a Config is taken as it is: nothing dumped or hashed again


def test_every_ready_config_freezes_and_round_trips():
    for name, path in ready_configs().items():
        plain = validate(load_config(path))
        c = Config.of(plain)
        assert c.to_dict() == plain, name
        assert [v.name for v in c.mc.variants] == [v["name"] for v in plain["mc"]["variants"]], name


def test_a_config_of_an_older_file_takes_the_defaults_of_what_it_lacks(cfg):
    old = cfg.to_dict()
    del old["worst"], old["sensitivity"], old["simulation"]["dtype"], old["controller"]["law"]
    c = Config.of(old)
    assert c.worst is None and c.sensitivity is None  # no such job in that file
    assert c.simulation.dtype == "float64" and c.controller.name == "smc"
    assert c.json == to_json(old)  # the text as the file stores it


def test_program_key_leaves_out_the_name_and_mc_but_not_the_law():
    base = Config.of(validate(TUNE))
    renamed = Config.of(validate({**TUNE, "run": {"name": "other"}, "mc": {"samples": 8, "chunk_size": 4}}))
    reseeded = Config.of(validate({**TUNE, "run": {"seed": 5}}))
    regained = Config.of(validate({**TUNE, "controller": {"c1": 6.0}}))
    assert base.key_without("mc") == renamed.key_without("mc")
    assert base.key_without("mc") != reseeded.key_without("mc")
    assert base.key_without("mc") != regained.key_without("mc")
    assert base.json != renamed.json  # the results file and journal do tell them apart
