"""Model registry: name -> `Model`."""

from __future__ import annotations

from mmjax.core.models.base import Model, coriolis_matrix, parameters
from mmjax.core.models.cart2link import CART2LINK, CART2LINK_AUTODIFF, Cart2LinkParams
from mmjax.core.models.diffdrive2link import DIFFDRIVE2LINK, DIFFDRIVE2LINK_AUTODIFF, DiffDrive2LinkParams
from mmjax.core.models.lagrangian import lagrangian_model
from mmjax.core.registry import register

MODELS: dict[str, Model] = {m.name: m for m in (CART2LINK, CART2LINK_AUTODIFF, DIFFDRIVE2LINK, DIFFDRIVE2LINK_AUTODIFF)}


def register_model(model: Model, replace: bool = False) -> Model:
    """Make a user model available by name to configs (``model.name = "<name>"``), the API and the CLI.

    A name already taken by another model is refused unless ``replace=True``.
    """
    return register(MODELS, "model", model, Model, replace, hint=" (see lagrangian_model)")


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
    "parameters",
    "register_model",
]
