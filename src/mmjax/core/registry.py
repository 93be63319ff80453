"""Registries by name (models, controllers, observers): the one rule for adding to them."""

from __future__ import annotations


def register(registry: dict, kind: str, item, cls: type, replace: bool = False, hint: str = ""):
    """Add `item` (an instance of `cls`) to `registry` under ``item.name``; returns it.

    A name already taken by another item is refused unless `replace`; kind names the registry in
    messages (``register_<kind>``), hint says how to make a `cls`.
    """
    if not isinstance(item, cls):
        raise ValueError(f"register_{kind}: expected a mmjax {cls.__name__}{hint}, got {type(item).__name__}")
    old = registry.get(item.name)
    if old is not None and old is not item and not replace:
        raise ValueError(f"register_{kind}: a {kind} named {item.name!r} is already registered; "
                         "pick another name or pass replace=True")  # fmt: skip
    registry[item.name] = item
    return item
