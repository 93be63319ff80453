"""Frozen config values: `Table` (a read-only table whose keys are data), `freeze` and `thaw`.

A validated config is JSON-like (dicts, lists, numbers, strings); its typed sections
(`mmjax.config.section_types`) hold it frozen: tables as `Table`, lists as tuples, so that every
section is hashable and the program caches can key on it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from typing import Any


class Table(Mapping[str, Any]):
    """A read-only table of a frozen config (keys are data: parameter or family names)."""

    __slots__ = ("_items",)

    def __init__(self, items: Mapping[str, Any]):
        self._items = {k: freeze(v) for k, v in items.items()}

    def __getitem__(self, key: str) -> Any:
        return self._items[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __repr__(self) -> str:
        return f"Table({self._items!r})"

    def __hash__(self) -> int:
        return hash(tuple(self._items.items()))


def freeze(v: Any) -> Any:
    """A JSON-like value made immutable: dicts -> `Table`, lists -> tuples."""
    if isinstance(v, Table):
        return v
    if isinstance(v, Mapping):
        return Table(v)
    if isinstance(v, list | tuple):
        return tuple(freeze(x) for x in v)
    return v


def thaw(v: Any) -> Any:
    """The plain JSON-like value of a frozen one (`Table` -> dict, tuple -> list)."""
    if isinstance(v, Mapping):
        return {k: thaw(x) for k, x in v.items()}
    if isinstance(v, tuple | list):
        return [thaw(x) for x in v]
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: thaw(getattr(v, f.name)) for f in dataclasses.fields(v)}
    return v
