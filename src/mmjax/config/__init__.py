"""Run configuration: schema, TOML loading, overrides and validation (no JAX, no optax).

`validate(raw, models, controllers, observers)` is the whole check and returns
the plain validated config (what results files store); `Config.of` freezes it
into typed sections, with its JSON and hash computed once. `mmjax.validate(raw)`
calls it with the registered models and laws.
"""

from mmjax.config.frozen import Table
from mmjax.config.loading import (
    ConfigFileError,
    Overrides,
    apply_overrides,
    config_hash,
    differences,
    from_json,
    load_config,
    override_items,
    to_json,
    to_toml,
)
from mmjax.config.ready import config_path, ready_configs
from mmjax.config.reference_file import read_reference_file, with_reference_path
from mmjax.config.robot import ROBOT_KEYS, check_robot, robot_table
from mmjax.config.schema import NONE, SCHEMA, ConfigError, Key, check_value, default_config, step_count, window_steps
from mmjax.config.section_types import LawSection, VariantSection
from mmjax.config.sections import SECTION_KEYS, Config, Uncertainty
from mmjax.config.validation import SECTIONS, implementation_keys_set, validate

__all__ = [
    "NONE",
    "ROBOT_KEYS",
    "check_robot",
    "robot_table",
    "SCHEMA",
    "SECTIONS",
    "SECTION_KEYS",
    "Config",
    "ConfigError",
    "ConfigFileError",
    "Key",
    "LawSection",
    "Overrides",
    "Table",
    "Uncertainty",
    "VariantSection",
    "apply_overrides",
    "check_value",
    "config_hash",
    "config_path",
    "default_config",
    "differences",
    "from_json",
    "implementation_keys_set",
    "load_config",
    "override_items",
    "read_reference_file",
    "ready_configs",
    "step_count",
    "to_json",
    "to_toml",
    "validate",
    "window_steps",
    "with_reference_path",
]
