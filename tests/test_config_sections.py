"""The frozen, typed config (`mmjax.config.Config`): one list of keys per section (its schema), read-only,
the plain dict round trip, older configs read with defaults, the JSON and hash computed once, and the
program-cache key that leaves out what does not change a program. No JAX compiles here."""

from __future__ import annotations

import dataclasses

import pytest

from mmjax import validate
from mmjax.config import SCHEMA, Config, config_hash, load_config, ready_configs, to_json
from mmjax.config.sections import Table
from mmjax.config.tune import TUNE_SCHEMA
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
