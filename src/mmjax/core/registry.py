"""Registries by name (models, controllers, observers): the one rule for adding to them (`register`), and for
lending a value to them while a job runs (`lent`)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any


def register(registry: dict, kind: str, item: Any, cls: type, replace: bool = False, hint: str = "") -> Any:
    """Add `item` (an instance of `cls`) to `registry` under ``item.name``; returns it.

    A name already taken by another item is refused unless `replace`; kind names the registry in
    messages (``register_<kind>``), hint says how to make a `cls`.
    """
    if not isinstance(item, cls):
        raise ValueError(f"register_{kind}: expected a mmjax {cls.__name__}{hint}, got {type(item).__name__}")
    old = registry.get(item.name)
    if old is not None and old is not item and not replace:
        raise ValueError(
            f"register_{kind}: a {kind} named {item.name!r} is already registered; "
            "pick another name or pass replace=True"
        )
    registry[item.name] = item
    return item


@contextlib.contextmanager
def lent(registry: dict, kind: str, item, cls: type, hint: str = "") -> Iterator:
    """`item` in `registry` under ``item.name`` while the block runs (a value passed to a job), then gone again.

    None lends nothing. A name registered for another item is refused (`register`): a results file names its
    laws, and one name must mean one law.
    """
    if item is None:
        yield None
        return
    had = registry.get(item.name) is item
    register(registry, kind, item, cls, hint=hint)
    try:
        yield item
    finally:
        if not had:
            registry.pop(item.name, None)
