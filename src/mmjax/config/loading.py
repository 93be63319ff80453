"""Configs in and out: TOML files, ``--set`` overrides, canonical JSON, and TOML writing."""

from __future__ import annotations

import copy
import hashlib
import json
import math
import numbers
import tomllib
from collections.abc import Mapping, Sequence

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


Overrides = Sequence[str] | Mapping[str, object]  # ["controller.c1=8"] or {"controller.c1": 8}


def override_items(overrides: Overrides | None) -> list[tuple[str, object, str]]:
    """(key, value, how to name it in an error) of each override: ``section.key=value`` strings (value in
    TOML syntax; bare words are strings), or a mapping {"section.key": Python value} (the value as it is)."""
    if not overrides:
        return []
    if isinstance(overrides, Mapping):
        return [(str(k), copy.deepcopy(v), f"overrides[{k!r}]") for k, v in overrides.items()]
    if isinstance(overrides, str):
        raise ConfigError(
            f"overrides: expected a list of section.key=value strings or a dict, got the string "
            f"{overrides!r}; write [{overrides!r}]"
        )
    items = []
    for item in overrides:
        if not isinstance(item, str) or "=" not in item:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        key, text = item.split("=", 1)
        items.append((key, _parse_value(text.strip()), f"--set {item!r}"))
    return items


def apply_overrides(raw: Mapping, overrides: Overrides | None) -> dict:
    """Apply overrides (see `override_items`) to a copy of `raw`."""
    cfg = copy.deepcopy(dict(raw))
    for key, value, name in override_items(overrides):
        key = key.strip()
        if not key or any(not p for p in key.split(".")):
            raise ConfigError(f"{name}: expected section.key=value with a non-empty section and key")
        parts = key.split(".")
        if len(parts) == 1 and parts[0] in PRIMARY_KEY:
            parts = [parts[0], PRIMARY_KEY[parts[0]]]
        node = cfg
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{name}: {p!r} is not a section")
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


_BARE_KEY = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_-")
_ESCAPES = {"\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r", '"': '\\"', "\\": "\\\\"}
_INT64 = (-(2**63), 2**63 - 1)


def _toml_string(s: str) -> str:
    """A TOML 1.0 basic string: backslash, quote and control characters escaped (the rest as is, UTF-8)."""
    out = []
    for c in s:
        if c in _ESCAPES:
            out.append(_ESCAPES[c])
        elif c < " " or c == "\x7f":
            out.append(f"\\u{ord(c):04X}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


def _toml_key(k) -> str:
    if not isinstance(k, str):
        raise TypeError(f"cannot write the key {k!r} as TOML: keys are strings")
    return k if k and set(k) <= _BARE_KEY else _toml_string(k)


def _is_table_array(v) -> bool:
    """A non-empty list of dicts: written as ``[[name]]`` sections."""
    return isinstance(v, (list, tuple)) and bool(v) and all(isinstance(x, Mapping) for x in v)


def _toml_value(v) -> str:
    """One value on one line: scalars, arrays and inline tables ({ a = 1 }); None has no TOML form."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, numbers.Integral):
        if not _INT64[0] <= int(v) <= _INT64[1]:
            raise ValueError(f"cannot write the integer {v} as TOML: outside the 64-bit range")
        return str(int(v))
    if isinstance(v, numbers.Real):
        v = float(v)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)  # always with a '.' or an exponent: 1.0, 1e-05, 1e+300
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        items = [f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items() if x is not None]
        return "{ " + ", ".join(items) + " }" if items else "{}"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} as TOML")


def _comment(line: str) -> str:
    """A comment line: control characters (which TOML refuses in comments) written as \\uXXXX."""
    return "# " + "".join(f"\\u{ord(c):04X}" if (c < " " and c != "\t") or c == "\x7f" else c for c in line)


def to_toml(cfg: Mapping, header: str = "") -> str:
    """A config dict as TOML 1.0 text that `tomllib` reads back to the same dict.

    Tables become ``[a.b]`` sections, lists of tables ``[[a.b]]`` sections (their sub-tables
    ``[a.b.c]`` after each), other values ``key = value`` lines: strings escaped, floats with
    inf / nan, lists (dicts inside them as inline tables). Keys that are not bare are quoted.
    None values are left out (TOML has no null). `header`: comment lines on top. tomllib reads
    TOML but does not write it; the subset needed here is small enough not to add a dependency.
    """
    lines = [_comment(x) for x in header.splitlines()] if header else []

    def table(path: tuple[str, ...], d: Mapping, array_item: bool = False) -> None:
        values = {k: v for k, v in d.items() if v is not None and not isinstance(v, Mapping) and not _is_table_array(v)}
        subs = {k: v for k, v in d.items() if isinstance(v, Mapping) or _is_table_array(v)}
        name = ".".join(path)
        if array_item:
            lines.extend(["", f"[[{name}]]"])
        elif path and (values or not subs):  # a table of sub-tables alone is implied by their headers
            lines.extend(["", f"[{name}]"])
        for k, v in values.items():
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        for k, v in subs.items():
            sub = (*path, _toml_key(k))
            if isinstance(v, Mapping):
                table(sub, v)
            else:
                for item in v:
                    table(sub, item, array_item=True)

    table((), cfg)
    return "\n".join(lines).lstrip("\n") + "\n"
