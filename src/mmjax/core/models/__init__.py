"""Model registry: name -> `Model`."""

from __future__ import annotations

from mmjax.core.models.base import Model, coriolis_matrix
from mmjax.core.models.cart2link import CART2LINK, CART2LINK_AUTODIFF, Cart2LinkParams
from mmjax.core.models.diffdrive2link import DIFFDRIVE2LINK, DIFFDRIVE2LINK_AUTODIFF, DiffDrive2LinkParams
from mmjax.core.models.lagrangian import lagrangian_model

MODELS: dict[str, Model] = {m.name: m for m in (CART2LINK, CART2LINK_AUTODIFF, DIFFDRIVE2LINK, DIFFDRIVE2LINK_AUTODIFF)}


def register_model(model: Model) -> Model:
    """Make a user model available by name to configs and the CLI."""
    MODELS[model.name] = model
    return model


def get_model(name: str) -> Model:
    try:
        return MODELS[name]
    except KeyError:
        raise KeyError(f"model: unknown model {name!r}; allowed: {sorted(MODELS)}") from None


__all__ = [
    "CART2LINK",
    "CART2LINK_AUTODIFF",
    "DIFFDRIVE2LINK",
    "DIFFDRIVE2LINK_AUTODIFF",
    "MODELS",
    "Cart2LinkParams",
    "DiffDrive2LinkParams",
    "Model",
    "coriolis_matrix",
    "get_model",
    "lagrangian_model",
    "register_model",
]
