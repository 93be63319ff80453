"""Run configuration: schema, TOML loading, overrides and validation (no JAX, no optax)."""

from mmjax.config.validation import ConfigError, apply_overrides, from_json, load_config, to_json, validate

__all__ = ["ConfigError", "apply_overrides", "from_json", "load_config", "to_json", "validate"]
