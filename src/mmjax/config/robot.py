"""The robot keys of ``[model]``: a description file (URDF or MJCF) in place of a built-in model's name.

    [model]
    description = "robots/arm.urdf"   # relative to the config file (a dict config: to the working folder),
                                      # or "example-robot-data:panda_description/urdf/panda.urdf"
    base = "planar"                   # "fixed" | "planar" | "diffdrive"
    joints = ["shoulder", "elbow"]    # the kept joints, in order (default: all)
    locked = { wrist = 0.3 }          # values (rad or m) of joints not kept (default 0)
    payload_body = "hand"             # where [uncertainty] payload attaches
    payload_com = [0.0, 0.0, 0.05]    # its position (m) in that link's frame
    repair_inertia = false            # zero the off-diagonal terms of impossible inertia tensors
    wheels = ["wheel_r", "wheel_l"]   # diffdrive: the (right, left) wheel joints
    wheel_radius = 0.1                # diffdrive: m (default: the wheels' cylinder geoms)

Only a config that names a description holds these keys (the resolved config of a built-in model is
unchanged). `check_robot` checks their types here (no JAX); the engine builds the model
(`mmjax.core.models.robot`) and sets ``model.name`` to it.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping

from mmjax.config.schema import BOOL, FLOAT, POS, STR, STRLIST, VEC, ConfigError, check_value

ROBOT_KEYS = (
    "description",
    "base",
    "joints",
    "locked",
    "payload_body",
    "payload_com",
    "repair_inertia",
    "wheels",
    "wheel_radius",
)
BASES = ("fixed", "planar", "diffdrive")


EXAMPLE_ROBOT_DATA = "example-robot-data:"


def description_path(path: str, base_dir=None) -> str:
    """The absolute path of a description: relative to `base_dir` (default the working folder), or
    ``example-robot-data:<robot>/...`` inside the example-robot-data package (the ``robots`` extra)."""
    if path.startswith(EXAMPLE_ROBOT_DATA):
        rel = path[len(EXAMPLE_ROBOT_DATA) :]
        for entry in sys.path:
            root = os.path.join(entry, "cmeel.prefix", "share", "example-robot-data", "robots")
            if os.path.isdir(root):
                return os.path.join(root, rel)
        raise ConfigError(f"model.description: {path!r} needs example-robot-data: pip install 'mmjax[robots]'")
    return os.path.abspath(os.path.join(base_dir or "", os.path.expanduser(path)))


def robot_table(model: Mapping) -> dict:
    """The robot keys given in a raw ``[model]`` table (empty for a built-in model)."""
    return {k: model[k] for k in ROBOT_KEYS if k in model}


def check_robot(table: Mapping, base_dir: str | os.PathLike | None = None) -> dict:
    """The robot keys checked and completed (the description's path absolute, from `base_dir` if relative).

    Raises:
        ConfigError: naming the key and what is allowed.
    """
    if "description" not in table:
        raise ConfigError(f"model.{next(iter(table))}: a robot key; it needs model.description (a URDF or MJCF file)")
    out: dict = {}
    path = check_value("model.description", table["description"], STR, None, None)
    if not path.endswith((".urdf", ".xml", ".URDF", ".XML")):
        raise ConfigError(f"model.description: expected a URDF (.urdf) or MJCF (.xml) file, got {path!r}")
    out["description"] = description_path(path, base_dir)
    out["base"] = check_value("model.base", table.get("base", "fixed"), STR, BASES, None)
    if "joints" in table:
        out["joints"] = check_value("model.joints", table["joints"], STRLIST, None, None)
    locked = table.get("locked", {})
    if not isinstance(locked, Mapping):
        raise ConfigError(f"model.locked: expected a table joint = value (rad or m), got {locked!r}")
    out["locked"] = {str(k): check_value(f"model.locked.{k}", v, FLOAT, None, None) for k, v in locked.items()}
    if "payload_body" in table:
        out["payload_body"] = check_value("model.payload_body", table["payload_body"], STR, None, None)
    com = table.get("payload_com", [0.0, 0.0, 0.0])
    out["payload_com"] = check_value("model.payload_com", com, VEC, None, 3)
    out["repair_inertia"] = check_value("model.repair_inertia", table.get("repair_inertia", False), BOOL, None, None)
    if out["base"] == "diffdrive":
        if "wheels" not in table:
            raise ConfigError("model.wheels: base = 'diffdrive' needs wheels = [right, left] (two joint names)")
        out["wheels"] = check_value("model.wheels", table["wheels"], STRLIST, None, None)
        if len(out["wheels"]) != 2:
            raise ConfigError(f"model.wheels: expected two joint names [right, left], got {out['wheels']!r}")
        if "wheel_radius" in table:
            out["wheel_radius"] = check_value("model.wheel_radius", table["wheel_radius"], POS, None, None)
    else:
        for k in ("wheels", "wheel_radius"):
            if k in table:
                raise ConfigError(f"model.{k}: only for base = 'diffdrive' (base is {out['base']!r})")
    return out
