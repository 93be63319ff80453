"""Configs in and out: TOML files, ``--set`` overrides, canonical JSON, and TOML writing."""

from __future__ import annotations

import copy
import hashlib
import json
import math
import tomllib
from collections.abc import Mapping

from mmjax.config.schema import PRIMARY_KEY, ConfigError


class ConfigFileError(ConfigError):
    """A config file that cannot be read as TOML; the message names the file."""


def load_config(path) -> dict:
    """Read a TOML file into a raw (unvalidated) config dict."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigFileError(f"{path}: not valid TOML: {e}") from None
    except UnicodeDecodeError:
        raise ConfigFileError(f"{path}: not a TOML text file (it is not UTF-8 text)") from None
    except IsADirectoryError:
        raise ConfigFileError(f"{path}: is a folder, not a TOML config file") from None
    except OSError as e:
        raise ConfigFileError(f"{path}: cannot read config: {e.strerror}") from None


def _parse_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word is a string: observer.kind=none


def apply_overrides(raw: Mapping, overrides: list[str] | None) -> dict:
    """Apply ``section.key=value`` strings (value in TOML syntax; bare words are strings)."""
    cfg = copy.deepcopy(dict(raw))
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        key, text = item.split("=", 1)
        key = key.strip()
        if not key or any(not p for p in key.split(".")):
            raise ConfigError(f"--set {item!r}: expected section.key=value with a non-empty section and key")
        value = _parse_value(text.strip())
        parts = key.split(".")
        if len(parts) == 1 and parts[0] in PRIMARY_KEY:
            parts = [parts[0], PRIMARY_KEY[parts[0]]]
        node = cfg
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set {key}: {p!r} is not a section")
        node[parts[-1]] = value
    return cfg


def to_json(cfg: Mapping) -> str:
    """Canonical JSON of a resolved config (inf written as the string "inf")."""

    def enc(x):
        if isinstance(x, float) and math.isinf(x):
            return "inf" if x > 0 else "-inf"
        if isinstance(x, dict):
            return {k: enc(v) for k, v in x.items()}
        if isinstance(x, list):
            return [enc(v) for v in x]
        return x

    return json.dumps(enc(cfg), sort_keys=True)


def differences(old_json: str, new_json: str, limit: int = 5) -> list[str]:
    """The dotted keys whose values differ between two config JSONs (at most `limit`, then "...")."""

    def flat(x, prefix=""):
        if isinstance(x, dict):
            out = {}
            for k, v in x.items():
                out.update(flat(v, f"{prefix}{k}."))
            return out
        return {prefix[:-1]: x}

    a, b = flat(json.loads(old_json)), flat(json.loads(new_json))
    keys = sorted(k for k in set(a) | set(b) if a.get(k, "<absent>") != b.get(k, "<absent>"))
    shown = [f"{k} ({json.dumps(a.get(k, '<absent>'))} -> {json.dumps(b.get(k, '<absent>'))})" for k in keys[:limit]]
    return shown + (["..."] if len(keys) > limit else [])


def config_hash(config_json: str) -> str:
    """Short SHA-256 of a canonical config JSON: identifies what a journal or results file belongs to."""
    return hashlib.sha256(config_json.encode()).hexdigest()[:16]


def from_json(text: str) -> dict:
    def dec(x):
        if x in ("inf", "-inf"):
            return float(x)
        if isinstance(x, dict):
            return {k: dec(v) for k, v in x.items()}
        if isinstance(x, list):
            return [dec(v) for v in x]
        return x

    return dec(json.loads(text))


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} as TOML")


def to_toml(cfg: dict, header: str = "") -> str:
    """A config dict (tables of numbers, strings, booleans, lists and sub-tables) as TOML text.

    None values are left out (TOML has no null). tomllib reads TOML but does not write it; the
    subset needed here is small enough not to add a dependency for it.
    """
    lines = [f"# {x}" for x in header.splitlines()] if header else []

    def table(name, d):
        scalars = {k: v for k, v in d.items() if not isinstance(v, dict) and v is not None}
        subs = {k: v for k, v in d.items() if isinstance(v, dict)}
        if name and (scalars or not subs):
            lines.extend(["", f"[{name}]"])
        for k, v in scalars.items():
            lines.append(f"{k} = {_toml_value(v)}")
        for k, v in subs.items():
            table(f"{name}.{k}" if name else k, v)

    table("", cfg)
    return "\n".join(lines).lstrip("\n") + "\n"
