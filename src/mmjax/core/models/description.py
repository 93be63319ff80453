"""Robot descriptions (URDF or MJCF) read with MuJoCo's compiler into a static kinematic tree.

`compile_description(path)` parses the file with `mujoco.MjSpec` and compiles it with these compiler
options, set explicitly whatever the file says (its ``<mujoco><compiler>`` block included):

- ``fusestatic = false``: every link keeps its own body and frame (a payload can attach to a link that
  a fixed joint welds to its parent); mmjax folds rigidly attached links into their moving parent
  itself (`mmjax.core.models.robot`), which gives the same dynamics as MuJoCo's fusion.
- ``inertiafromgeom = false``: inertia comes from ``<inertial>`` only. Every geom, mesh, height field,
  skin and texture is removed before compiling (the dynamics need none, so absent mesh files do not
  matter); a moving link without mass is refused by the model builder, naming the link.
- ``balanceinertia = false``, ``boundmass = boundinertia = 0``, ``settotalmass = -1``: no silent change
  of a mass or an inertia. A tensor that is not physically possible (not positive semi-definite, or
  against the triangle inequality) is refused naming the link, unless ``repair_inertia = True``: its
  off-diagonal terms are zeroed (and, if still impossible, the principal moments raised to the
  triangle inequality); the repaired links are listed in `Description.repaired`.
- ``discardvisual = true``; angles stay in the file's unit (URDF: radians; MJCF: its ``<compiler angle>``).

MuJoCo keeps a body's inertia as principal moments ``body_inertia`` in the frame ``body_iquat`` at
``body_ipos``; `Link.inertia_matrix` turns them back into the tensor about the COM in link axes.
Joint armature, damping (viscous) and frictionloss (Coulomb) are MuJoCo's (from a URDF: ``<dynamics>``;
armature 0); a URDF ``<limit effort>`` becomes the joint's ``actfrcrange`` (the `Joint.effort`).

Refused, naming the element: free and ball joints, tendons, equality constraints other than joint
couplings (closed chains, welds), files that do not parse (MuJoCo's message and the file). A joint
coupling (a URDF ``<mimic>``, e.g. the Panda's second finger) is removed; the model builder refuses it
unless both of its joints are locked.
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np


class DescriptionError(ValueError):
    """A robot description that mmjax cannot use; the message names the file and the element."""


@dataclasses.dataclass(frozen=True)
class Joint:
    """One joint: kind "hinge" (rad) or "slide" (m), unit axis and anchor (m) in its link's frame, position
    limits (lo, hi) or None, armature (kg m² or kg), damping (N m s/rad), frictionloss (N m), effort
    limit (N m or N; inf if none)."""

    name: str
    kind: str
    link: int
    axis: tuple
    anchor: tuple
    limits: tuple | None
    armature: float
    damping: float
    frictionloss: float
    effort: float


@dataclasses.dataclass(frozen=True)
class Link:
    """One link (MuJoCo body): its parent link (-1: the world), position (m) and orientation (w, x, y, z)
    in the parent's frame, its joints (indices, applied in order), mass (kg), COM (m, link frame),
    principal inertia (kg m²) in the frame `iquat`, and the radius (m) of its largest cylinder geom
    (0 if none; a wheel's radius)."""

    name: str
    parent: int
    pos: tuple
    quat: tuple
    joints: tuple
    mass: float
    ipos: tuple
    iquat: tuple
    inertia: tuple
    cylinder_radius: float = 0.0

    def inertia_matrix(self) -> np.ndarray:
        """The inertia tensor about the COM in the link's axes, (3, 3) kg m²."""
        R = quat_to_matrix(self.iquat)
        return R @ np.diag(self.inertia) @ R.T


@dataclasses.dataclass(frozen=True)
class Description:
    """A compiled description: file, links (parents before children), joints, gravity (m/s², world), the links
    whose inertia was repaired, and the joint couplings (name, joint 1, joint 2) of ``<mimic>`` / joint
    equalities (removed before compiling: allowed only between locked joints)."""

    path: str
    links: tuple
    joints: tuple
    gravity: tuple
    repaired: tuple = ()
    couplings: tuple = ()

    def link_names(self) -> tuple:
        return tuple(b.name for b in self.links)

    def joint_names(self) -> tuple:
        return tuple(j.name for j in self.joints)


# the compiler options mmjax sets (see the module docstring)
COMPILER = dict(
    fusestatic=False, discardvisual=True, balanceinertia=False, boundmass=0.0, boundinertia=0.0, settotalmass=-1.0
)


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrix (3, 3) of the unit quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def prepared_spec(path: str, repair_inertia: bool = False):
    """The parsed `mujoco.MjSpec` with mmjax's compiler options, stripped of geometry and checked (see the module
    docstring): (spec, cylinder radius per link name, repaired links, joint couplings)."""
    import mujoco

    if not os.path.isfile(path):
        raise DescriptionError(f"{path}: robot description not found")
    try:
        spec = mujoco.MjSpec.from_file(path)
    except Exception as e:  # MuJoCo's parser raises ValueError with its own message
        raise DescriptionError(f"{path}: MuJoCo could not parse the description: {_line(e)}") from None
    if spec.tendons:
        raise DescriptionError(
            f"{path}: tendon {spec.tendons[0].name or '#0'!r}: not supported (mmjax models "
            "open kinematic trees of hinge and slide joints)"
        )
    couplings = []
    for i, e in enumerate(list(spec.equalities)):
        if e.type != mujoco.mjtEq.mjEQ_JOINT:
            raise DescriptionError(
                f"{path}: equality constraint {e.name or f'#{i}'!r} ({e.type.name}): not supported "
                "(mmjax models open kinematic trees: no closed chains, no welds)"
            )
        couplings.append((e.name or f"#{i}", e.name1, e.name2))  # a joint coupling (URDF <mimic>)
        spec.delete(e)
    for j in spec.joints:
        if j.type in (mujoco.mjtJoint.mjJNT_FREE, mujoco.mjtJoint.mjJNT_BALL):
            kind = "free" if j.type == mujoco.mjtJoint.mjJNT_FREE else "ball"
            raise DescriptionError(
                f"{path}: joint {j.name!r} of link {j.parent.name!r} is a {kind} joint: not "
                "supported (hinge and slide joints only; for a mobile base use base = 'planar' "
                "or 'diffdrive')"
            )

    def carried(body) -> float:
        """The mass of `body` and of the links welded to it (children without joints, recursively)."""
        return body.mass + sum(carried(c) for c in body.bodies if not c.joints)

    for b in spec.bodies[1:]:
        if b.joints and carried(b) <= 0:
            raise DescriptionError(
                f"{path}: link {b.name!r} moves (joint {b.joints[0].name!r}) but has no mass "
                "(no <inertial>, and none on the links welded to it): "
                "give it an <inertial>"
            )
    radius = {}
    for g in spec.geoms:
        if g.type == mujoco.mjtGeom.mjGEOM_CYLINDER:
            radius[g.parent.name] = max(radius.get(g.parent.name, 0.0), float(g.size[0]))
    for items in (spec.geoms, spec.meshes, spec.hfields, spec.skins, spec.textures, spec.materials):
        for item in list(items):
            spec.delete(item)
    for k, v in COMPILER.items():
        setattr(spec.compiler, k, v)
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    repaired = []
    for b in spec.bodies[1:]:
        full = np.asarray(b.fullinertia, dtype=np.float64)
        if np.all(np.isnan(full)) or not np.any(full):
            tensor = np.diag(np.asarray(b.inertia, dtype=np.float64))
        else:
            xx, yy, zz, xy, xz, yz = full
            tensor = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
        problem = inertia_problem(tensor)
        if problem is None:
            continue
        if not repair_inertia:
            raise DescriptionError(
                f"{path}: link {b.name!r}: inertia tensor {_fmt(tensor)} is not physically "
                f"possible ({problem}); fix the <inertial>, or pass repair_inertia = true "
                "to zero its off-diagonal terms"
            )
        d = np.maximum(np.diag(tensor), 0.0)
        big = int(np.argmax(d))
        rest = d.sum() - d[big]
        if d[big] > rest:  # still against the triangle inequality: raise the two smaller moments to it
            others = [i for i in range(3) if i != big]
            d[others] = d[others] * (d[big] / rest) if rest > 0 else 0.5 * d[big]
        b.fullinertia = np.full(6, np.nan)  # unset: the principal moments below, in the inertial frame
        b.inertia = d
        repaired.append(b.name)
    return spec, radius, tuple(repaired), tuple(couplings)


def inertia_problem(tensor: np.ndarray) -> str | None:
    """Why the inertia tensor (3, 3) is not physically possible, or None: its principal moments must be
    ≥ 0 and each at most the sum of the other two (relative tolerance 1e-9)."""
    eig = np.linalg.eigvalsh(0.5 * (tensor + tensor.T))
    scale = max(float(np.max(np.abs(eig))), 1e-300)
    if eig[0] < -1e-9 * scale:
        return f"principal moments {_fmt(eig)}, one negative"
    a, b, c = eig
    if c > (a + b) * (1 + 1e-9) + 1e-12 * scale:
        return f"principal moments {_fmt(eig)} break the triangle inequality"
    return None


def _line(e) -> str:
    """MuJoCo's message on one line."""
    return " ".join(str(e).split())


def _fmt(x) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in np.ravel(x)) + "]"


def compile_description(path, repair_inertia: bool = False):
    """(`mujoco.MjModel`, `Description`) of the URDF or MJCF file `path` (see the module docstring).

    Raises:
        DescriptionError: the file does not parse or compile, or holds what mmjax refuses (one line naming
            the file and the element).
    """

    path = os.fspath(path)
    spec, radius, repaired, couplings = prepared_spec(path, repair_inertia)
    try:
        m = spec.compile()
    except Exception as e:
        raise DescriptionError(f"{path}: MuJoCo could not compile the description: {_line(e)}") from None
    return m, _description(m, path, radius, repaired, couplings)


def _description(m, path, radius, repaired, couplings) -> Description:
    import mujoco

    def name(kind, i):
        return mujoco.mj_id2name(m, kind, i) or f"{'link' if kind == mujoco.mjtObj.mjOBJ_BODY else 'joint'}{i}"

    joints = []
    for j in range(m.njnt):
        kind = {int(mujoco.mjtJoint.mjJNT_HINGE): "hinge", int(mujoco.mjtJoint.mjJNT_SLIDE): "slide"}[
            int(m.jnt_type[j])
        ]
        dof = int(m.jnt_dofadr[j])
        effort = math.inf
        if m.jnt_actfrclimited[j]:
            lo, hi = m.jnt_actfrcrange[j]
            effort = float(min(-lo, hi))
        joints.append(
            Joint(
                name=name(mujoco.mjtObj.mjOBJ_JOINT, j),
                kind=kind,
                link=int(m.jnt_bodyid[j]) - 1,
                axis=tuple(float(x) for x in m.jnt_axis[j]),
                anchor=tuple(float(x) for x in m.jnt_pos[j]),
                limits=tuple(float(x) for x in m.jnt_range[j]) if m.jnt_limited[j] else None,
                armature=float(m.dof_armature[dof]),
                damping=float(m.dof_damping[dof]),
                frictionloss=float(m.dof_frictionloss[dof]),
                effort=effort,
            )
        )
    links = []
    for b in range(1, m.nbody):
        first, count = int(m.body_jntadr[b]), int(m.body_jntnum[b])
        nm = name(mujoco.mjtObj.mjOBJ_BODY, b)
        links.append(
            Link(
                name=nm,
                parent=int(m.body_parentid[b]) - 1,
                pos=tuple(float(x) for x in m.body_pos[b]),
                quat=tuple(float(x) for x in m.body_quat[b]),
                joints=tuple(range(first, first + count)),
                mass=float(m.body_mass[b]),
                ipos=tuple(float(x) for x in m.body_ipos[b]),
                iquat=tuple(float(x) for x in m.body_iquat[b]),
                inertia=tuple(float(x) for x in m.body_inertia[b]),
                cylinder_radius=radius.get(nm, 0.0),
            )
        )
    return Description(
        path=path,
        links=tuple(links),
        joints=tuple(joints),
        gravity=tuple(float(x) for x in m.opt.gravity),
        repaired=repaired,
        couplings=couplings,
    )
