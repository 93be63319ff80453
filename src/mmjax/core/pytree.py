"""Frozen dataclasses registered as JAX pytrees.

Every field of a `pytree_dataclass` is a traced leaf (an array), so physical
parameters and gains can be vmapped over and differentiated. Structural
choices (switching function, observer kind, ...) never live in these objects;
they are static Python values held by the functions that use them.
"""

from __future__ import annotations

import dataclasses

import jax


def pytree_dataclass(cls):
    """Make `cls` a frozen dataclass whose fields are all pytree leaves."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = [f.name for f in dataclasses.fields(cls)]
    return jax.tree_util.register_dataclass(cls, data_fields=fields, meta_fields=[])


def replace(obj, **changes):
    """`dataclasses.replace` re-exported for pytree dataclasses."""
    return dataclasses.replace(obj, **changes)


def as_dict(obj) -> dict:
    """Field name -> value, one level deep."""
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
