"""Model registry: name -> `Model`."""

from __future__ import annotations

from mmjax.core.models.base import Model, coriolis_matrix, parameters
from mmjax.core.models.cart2link import CART2LINK, CART2LINK_AUTODIFF, Cart2LinkParams
from mmjax.core.models.description import DescriptionError
from mmjax.core.models.diffdrive2link import DIFFDRIVE2LINK, DIFFDRIVE2LINK_AUTODIFF, DiffDrive2LinkParams
from mmjax.core.models.lagrangian import lagrangian_model
from mmjax.core.models.robot import robot_info, robot_model
from mmjax.core.registry import register

MODELS: dict[str, Model] = {m.name: m for m in (CART2LINK, CART2LINK_AUTODIFF, DIFFDRIVE2LINK, DIFFDRIVE2LINK_AUTODIFF)}


def register_model(model: Model, replace: bool = False) -> Model:
    """Make a user model available by name to configs (``model.name = "<name>"``), the API and the CLI.

    A name already taken by another model is refused unless ``replace=True``.
    """
    return register(MODELS, "model", model, Model, replace, hint=" (see lagrangian_model)")


_ROBOT_CACHE: dict = {}


def robot(
    path,
    base: str = "fixed",
    joints=None,
    locked=None,
    payload_body=None,
    payload_com=(0.0, 0.0, 0.0),
    repair_inertia: bool = False,
    wheels=None,
    wheel_radius=None,
    name=None,
) -> Model:
    """The `Model` of a robot description (URDF or MJCF), registered by name so configs and every job can use
    it (``model.name = robot(...).name``); see `mmjax.core.models.robot.robot_model` for the arguments.

    The same file (unchanged) with the same arguments gives the same `Model` (its compiled programs are
    reused). Its name is `name` or the file's stem, with a suffix when another robot already has it.
    """
    import hashlib
    import os

    path = os.path.abspath(os.fspath(path))
    stat = os.stat(path) if os.path.isfile(path) else None
    args = (
        base,
        None if joints is None else tuple(joints),
        tuple(sorted((locked or {}).items())),
        payload_body,
        tuple(float(x) for x in payload_com),
        bool(repair_inertia),
        None if wheels is None else tuple(wheels),
        wheel_radius,
    )
    key = (path, stat and (stat.st_mtime_ns, stat.st_size), args, name)
    if key in _ROBOT_CACHE:
        return _ROBOT_CACHE[key]
    model = robot_model(
        path,
        base=base,
        joints=joints,
        locked=locked,
        payload_body=payload_body,
        payload_com=payload_com,
        repair_inertia=repair_inertia,
        wheels=wheels,
        wheel_radius=wheel_radius,
        name=name,
    )
    if model.name in MODELS and MODELS[model.name] is not model:
        digest = hashlib.sha1(repr((path, args)).encode()).hexdigest()[:8]
        model = robot_model(
            path,
            base=base,
            joints=joints,
            locked=locked,
            payload_body=payload_body,
            payload_com=payload_com,
            repair_inertia=repair_inertia,
            wheels=wheels,
            wheel_radius=wheel_radius,
            name=f"{model.name}_{digest}",
        )
    _ROBOT_CACHE[key] = register_model(model, replace=True)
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
    "DescriptionError",
    "MODELS",
    "Cart2LinkParams",
    "DiffDrive2LinkParams",
    "Model",
    "coriolis_matrix",
    "get_model",
    "lagrangian_model",
    "parameters",
    "register_model",
    "robot",
    "robot_info",
    "robot_model",
]
