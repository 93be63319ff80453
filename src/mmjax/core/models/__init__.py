"""Model registry: name -> `Model`."""

from __future__ import annotations

from mmjax.core.models.base import Model, coriolis_matrix, parameters
from mmjax.core.models.cart2link import CART2LINK, CART2LINK_AUTODIFF, Cart2LinkParams
from mmjax.core.models.diffdrive2link import DIFFDRIVE2LINK, DIFFDRIVE2LINK_AUTODIFF, DiffDrive2LinkParams
from mmjax.core.models.lagrangian import lagrangian_model

MODELS: dict[str, Model] = {m.name: m for m in (CART2LINK, CART2LINK_AUTODIFF, DIFFDRIVE2LINK, DIFFDRIVE2LINK_AUTODIFF)}


def register_model(model: Model, replace: bool = False) -> Model:
    """Make a user model available by name to configs (``model.name = "<name>"``), the API and the CLI.

    A name already taken by another model is refused unless ``replace=True``.
    """
    if not isinstance(model, Model):
        raise ValueError(f"register_model: expected a mmjax Model (see lagrangian_model), got {type(model).__name__}")
    old = MODELS.get(model.name)
    if old is not None and old is not model and not replace:
        raise ValueError(f"register_model: a model named {model.name!r} is already registered; "
                         "pick another name or pass replace=True")  # fmt: skip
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
    "parameters",
    "register_model",
]
