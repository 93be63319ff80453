"""A `Model` from a robot description (URDF or MJCF): `robot_model(path, base, joints, locked, payload_body)`.

The description is compiled by `mmjax.core.models.description`; its kept joints become the nodes of a
`rigid_body.Tree` (one degree of freedom each), every other joint is locked at its stated value (default 0)
and every link is folded, with the links welded to it (fixed joints, locked joints), into the nearest
kept joint above it. Links above every kept joint do not move and drop out.

Bases (the root links' frame in the world):

- ``fixed``: as the description says.
- ``planar``: x, y (m) and yaw (rad) of the root, with world-frame rates (ẋ, ẏ, yaw rate): a chain
  prismatic-x, prismatic-y, revolute-z in front of the description's own joints (channels ``base_x``,
  ``base_y``, ``base_yaw``). Pinocchio's planar joint uses body-frame velocities instead.
- ``diffdrive``: the planar chain constrained by two rolling wheels (Lagrange–d'Alembert, as
  `diffdrive2link`, see `mmjax.core.models.nonholonomic`): the reduced coordinates are the two wheel
  angles (right, left) then `joints`; the pose (x, y, φ) is integrated beside them. The wheels' radius
  is the wheel links' cylinder radius unless given, their lateral positions (the track) come from the
  description, the forward direction is the root's x axis.

Parameters (the `Model.nominal` pytree, each a scalar a config can set or draw, ``model.params.<name>``,
``[uncertainty.params.<name>]``), for every link that moves and has mass (its name, non-identifier
characters replaced by ``_``):

- ``mass_<link>`` (kg); its rotational inertia scales with it (same shape, density changed);
- ``inertia_<link>``: a further factor on the inertia about the COM (nominal 1);
- ``com_<link>_dx, _dy, _dz`` (m): COM offsets in the link frame (nominal 0);
- ``armature_<joint>`` (kg m² or kg) of every kept joint (nominal: the description's, included only when
  nonzero); ``payload_mass`` (kg, nominal 0) at ``payload_body``, at ``payload_x, _y, _z`` (m, link frame).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.core.models import rigid_body as rb
from mmjax.core.models.base import Model, parameters
from mmjax.core.models.description import Description, DescriptionError, compile_description, quat_to_matrix
from mmjax.core.models.nonholonomic import constrained_terms
from mmjax.core.pytree import replace

BASES = ("fixed", "planar", "diffdrive")


def identifier(name: str) -> str:
    """`name` as a Python identifier (non-word characters -> ``_``)."""
    out = re.sub(r"\W", "_", name)
    return out if out and not out[0].isdigit() else f"_{out}"


def _rot(axis, angle) -> np.ndarray:
    a = np.asarray(axis, dtype=np.float64)
    A = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * A + (1 - math.cos(angle)) * A @ A


def _frames(desc: Description, values: Mapping[int, float], kept: Sequence[int]):
    """World frames (R, p) of every link and the pre-joint frame of every kept joint, at the joint values
    `values` (joint index -> value; kept joints at 0), applying each link's joints in order as MuJoCo does."""
    links, pre = [], {}
    for b in desc.links:
        R0, p0 = (np.eye(3), np.zeros(3)) if b.parent < 0 else links[b.parent]
        R, p = R0 @ quat_to_matrix(b.quat), p0 + R0 @ np.asarray(b.pos)
        for j in b.joints:
            jt = desc.joints[j]
            pre[j] = (R, p)
            q = 0.0 if j in kept else values.get(j, 0.0)
            if jt.kind == "hinge":
                anchor = p + R @ np.asarray(jt.anchor)
                R = R @ _rot(jt.axis, q)
                p = anchor - R @ np.asarray(jt.anchor)
            else:
                p = p + R @ np.asarray(jt.axis) * q
        links.append((R, p))
    return links, pre


def _choose(what: str, names: Sequence[str], allowed: Sequence[str], path: str) -> list[int]:
    out = []
    for nm in names:
        if nm not in allowed:
            raise DescriptionError(f"{path}: {what} {nm!r} does not exist; the {what}s: {list(allowed)}")
        out.append(list(allowed).index(nm))
    return out


def robot_model(
    path,
    base: str = "fixed",
    joints: Sequence[str] | None = None,
    locked: Mapping[str, float] | None = None,
    payload_body: str | None = None,
    payload_com=(0.0, 0.0, 0.0),
    repair_inertia: bool = False,
    wheels: Sequence[str] | None = None,
    wheel_radius: float | None = None,
    name: str | None = None,
) -> Model:
    """The `Model` of the description at `path` (see the module docstring).

    Args:
        path: URDF or MJCF file.
        base: "fixed", "planar" or "diffdrive".
        joints: the kept (actuated) joints in order; default every joint (diffdrive: every joint but the wheels).
        locked: joint name -> value (rad or m) for joints not kept (default 0).
        payload_body: the link a payload attaches to (default the last kept joint's link).
        payload_com: the payload's position (m) in that link's frame.
        repair_inertia: zero the off-diagonal terms of physically impossible inertia tensors.
        wheels: diffdrive: the (right, left) wheel joints; wheel_radius: m (default from the description).
        name: the model's name (default the file's stem).
    Raises:
        DescriptionError: one line naming the file and what is wrong.
    """
    _, desc = compile_description(path, repair_inertia)
    path = desc.path
    if base not in BASES:
        raise DescriptionError(f"{path}: base {base!r} is not allowed; allowed: {list(BASES)}")
    jnames = desc.joint_names()
    lnames = desc.link_names()
    wheel_idx: list[int] = []
    if base == "diffdrive":
        if wheels is None or len(wheels) != 2:
            raise DescriptionError(
                f"{path}: base 'diffdrive' needs wheels = [right, left] (two joint names); the joints: {list(jnames)}"
            )
        wheel_idx = _choose("joint", wheels, jnames, path)
    if joints is None:
        kept_arm = [i for i in range(len(jnames)) if i not in wheel_idx and jnames[i] not in (locked or {})]
    else:
        kept_arm = _choose("joint", joints, jnames, path)
        if len(set(kept_arm)) != len(kept_arm) or set(kept_arm) & set(wheel_idx):
            raise DescriptionError(f"{path}: joints {list(joints)}: each joint once, wheels not among them")
    kept = wheel_idx + kept_arm
    locked = dict(locked or {})
    lock_idx = _choose("joint", list(locked), jnames, path)
    for i in lock_idx:
        if i in kept:
            raise DescriptionError(f"{path}: joint {jnames[i]!r} is both kept (joints) and locked")
    values = {i: float(locked[jnames[i]]) for i in lock_idx}
    for cname, a, b in desc.couplings:
        if a in [jnames[j] for j in kept] or b in [jnames[j] for j in kept]:
            raise DescriptionError(
                f"{path}: joints {a!r} and {b!r} are coupled (equality / <mimic> {cname!r}): "
                "not supported among the kept joints; "
                "lock both (leave them out of joints)"
            )
    if payload_body is not None:
        payload_link = _choose("link", [payload_body], lnames, path)[0]
    else:
        payload_link = desc.joints[kept[-1]].link if kept else len(lnames) - 1
    link_frames, pre = _frames(desc, values, kept)

    # nodes: the planar base chain (planar, diffdrive), then the kept joints in tree order
    order = sorted(kept, key=lambda j: (desc.joints[j].link, j))  # parents come before children
    base_nodes = 3 if base in ("planar", "diffdrive") else 0
    node_of = {j: base_nodes + k for k, j in enumerate(order)}
    frames = [(np.eye(3), np.zeros(3))] * base_nodes + [pre[j] for j in order]
    parent = [k - 1 for k in range(base_nodes)]
    kind = ["slide", "slide", "hinge"][:base_nodes]
    axis = [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)][:base_nodes]
    anchor = [(0.0, 0.0, 0.0)] * base_nodes

    def owner(link: int, before_joint: int | None = None) -> int:
        """The node that carries `link` (the last kept joint at or above it; -1: the world)."""
        while link >= 0:
            js = desc.links[link].joints
            if before_joint is not None:
                js = js[: js.index(before_joint)]
                before_joint = None
            for j in reversed(js):
                if j in node_of:
                    return node_of[j]
            link = desc.links[link].parent
        return base_nodes - 1

    for j in order:
        jt = desc.joints[j]
        parent.append(owner(jt.link, before_joint=j))
        kind.append(jt.kind)
        axis.append(jt.axis)
        anchor.append(jt.anchor)
    E0, r0 = [], []
    for k, (R, p) in enumerate(frames):
        Rp, pp = (np.eye(3), np.zeros(3)) if parent[k] < 0 else frames[parent[k]]
        E0.append(R.T @ Rp)
        r0.append(Rp.T @ (p - pp))
    tree = rb.Tree(
        parent=tuple(parent),
        E0=tuple(E0),
        r0=tuple(r0),
        kind=tuple(kind),
        axis=tuple(axis),
        anchor=tuple(anchor),
        gravity=desc.gravity,
    )

    # links onto nodes: (node, link, R (link axes -> node axes), p (link origin in node coordinates))
    attached = []
    for li in range(len(desc.links)):
        k = owner(li)
        if k < 0:
            continue
        R, p = link_frames[li]
        Rn, pn = frames[k]
        attached.append((k, li, Rn.T @ R, Rn.T @ (p - pn)))
    carried = {k: 0.0 for k in range(tree.n)}
    for k, li, _, _ in attached:
        carried[k] += desc.links[li].mass
    for j in order:
        k = node_of[j]
        if carried[k] <= 0:
            link = desc.links[desc.joints[j].link].name
            raise DescriptionError(
                f"{path}: link {link!r} moves (joint {desc.joints[j].name!r}) but has no mass "
                "(no <inertial>, and none on the links welded to it): "
                "give it an <inertial>"
            )
    pname = {li: identifier(desc.links[li].name) for _, li, _, _ in attached}
    nominal: dict = {}
    for _, li, _, _ in attached:
        if desc.links[li].mass > 0:
            nm = pname[li]
            nominal.update(
                {
                    f"mass_{nm}": desc.links[li].mass,
                    f"inertia_{nm}": 1.0,
                    f"com_{nm}_dx": 0.0,
                    f"com_{nm}_dy": 0.0,
                    f"com_{nm}_dz": 0.0,
                }
            )
    armature = {}
    for j in kept:
        if desc.joints[j].armature:
            armature[node_of[j]] = f"armature_{identifier(desc.joints[j].name)}"
            nominal[armature[node_of[j]]] = desc.joints[j].armature
    pay = next(((k, R, p) for k, li, R, p in attached if li == payload_link), None)
    if pay is not None:
        nominal.update(
            payload_mass=0.0,
            payload_x=float(payload_com[0]),
            payload_y=float(payload_com[1]),
            payload_z=float(payload_com[2]),
        )
    stem = re.sub(r"\.(urdf|xml)$", "", str(path).replace("\\", "/").rsplit("/", 1)[-1])
    model_name = name or (stem if base == "fixed" else f"{stem}_{base}")
    params0 = parameters(model_name, nominal)

    def node_inertia(p):
        """The nodes' own rigid-body inertias [(m, h, Ī)] (node coordinates, `rigid_body` scalars) from the
        parameters."""
        out = [(0.0, rb.ZERO3, rb.ZERO33) for _ in range(tree.n)]
        for k, li, R, pos in attached:
            b = desc.links[li]
            if b.mass <= 0:
                continue
            nm = pname[li]
            m = getattr(p, f"mass_{nm}")
            offset = tuple(getattr(p, f"com_{nm}_{a}") for a in ("dx", "dy", "dz"))
            c = rb.vadd(rb.constants(pos + R @ np.asarray(b.ipos)), rb.matvec(rb.constants(R), offset))
            scale = getattr(p, f"inertia_{nm}") * m / b.mass
            out[k] = rb.add_inertia(
                out[k], rb.rigid_inertia(m, c, rb.mscale(scale, rb.constants(R @ b.inertia_matrix() @ R.T)))
            )
        if pay is not None:
            k, R, pos = pay
            c = rb.vadd(rb.constants(pos), rb.matvec(rb.constants(R), (p.payload_x, p.payload_y, p.payload_z)))
            out[k] = rb.add_inertia(out[k], rb.rigid_inertia(p.payload_mass, c, rb.ZERO33))
        return out

    def full_terms(p, q, qd, trig=None):
        """(M, C q̇, G) of the tree (armature included) at q, q̇ (tree.n,)."""
        dtype = q.dtype
        p = jax.tree.map(lambda x: jnp.asarray(x, dtype), p)
        with rb.fusion_barriers(jnp.cos(0.0 * q[0])):
            X = rb.transforms(tree, q, trig)
            inertia = node_inertia(p)
            Ic = rb.composite(tree, X, inertia)
            rows = rb.mass_matrix(tree, X, Ic)
            for k, name_ in armature.items():
                rows[k][k] = rb.add(rows[k][k], getattr(p, name_))
            as_array = lambda x: rb.to_array(tuple(x), dtype)  # noqa: E731
            M = jnp.stack([as_array(row) for row in rows])
            return M, as_array(rb.velocity_force(tree, X, inertia, qd)), as_array(rb.gravity_force(tree, X, Ic))

    def potential_full(p, q):
        p = jax.tree.map(lambda x: jnp.asarray(x, q.dtype), p)
        return rb.to_array(rb.potential(tree, rb.transforms(tree, q), node_inertia(p)), q.dtype)

    def with_payload(p, mass):
        return replace(p, payload_mass=p.payload_mass + mass)

    chan = [jnames[j] for j in kept]
    units = [{"hinge": "rad", "slide": "m"}[desc.joints[j].kind] for j in kept]
    torque = [{"hinge": "N m", "slide": "N"}[desc.joints[j].kind] for j in kept]
    effort = [desc.joints[j].effort for j in kept]
    if base == "planar":
        chan, units = ["base_x", "base_y", "base_yaw", *chan], ["m", "m", "rad", *units]
        torque, effort = ["N", "N", "N m", *torque], [math.inf] * 3 + effort
    # the description's effort limits are the default saturation (simulation.tau_max)
    kinds = {k: "float" for k in nominal if k.startswith("com_") or k in ("payload_x", "payload_y", "payload_z")}
    kinds.update({k: "non-negative float" for k in nominal if k.startswith("armature_") or k == "payload_mass"})
    defaults = {"simulation": {"tau_max": list(effort)}, "run": {"name": model_name}, "model": {"param_kinds": kinds}}
    meta = dict(with_payload=with_payload if pay is not None else None, config_defaults=defaults)
    info = RobotInfo(
        description=desc,
        tree=tree,
        kept=tuple(kept),
        locked=tuple((jnames[i], values[i]) for i in lock_idx),
        base=base,
        payload_link=payload_link,
        effort=tuple(effort),
        limits=tuple(desc.joints[j].limits for j in kept),
    )
    if base in ("fixed", "planar"):
        hinges = tree.hinges()

        def terms(p, q, qd):
            return full_terms(p, q, qd)

        def trig_terms(p, trig, q, qd):
            return full_terms(p, q, qd, trig)

        model = Model(
            name=model_name,
            n=tree.n,
            nominal=params0,
            mass_matrix=lambda p, q: full_terms(p, q, jnp.zeros_like(q))[0],
            coriolis_force=lambda p, q, qd: full_terms(p, q, qd)[1],
            gravity=lambda p, q: full_terms(p, q, jnp.zeros_like(q))[2],
            kinetic_energy=lambda p, q, qd: 0.5 * qd @ full_terms(p, q, qd)[0] @ qd,
            potential_energy=potential_full,
            channels=tuple(chan),
            units=tuple(units),
            torque_units=tuple(torque),
            terms_fn=terms,
            angles=hinges,
            trig_terms_fn=trig_terms,
            **meta,
        )
        ROBOTS[model] = info
        return model
    return _diffdrive(
        desc,
        tree,
        info,
        full_terms,
        potential_full,
        params0,
        model_name,
        wheel_idx,
        node_of,
        frames,
        link_frames,
        wheel_radius,
        chan,
        units,
        torque,
        meta,
    )


class RobotInfo:
    """What a robot model was built from: the `Description`, the `Tree`, the kept joints (description
    indices, in the model's order), the locked (name, value) pairs, the base, the payload link, the kept
    joints' effort limits (N m or N; inf: none) and position limits ((lo, hi) or None)."""

    def __init__(self, **kw):
        self.__dict__.update(kw)


# Model -> RobotInfo for every model built here (a Model is hashed by identity)
ROBOTS: dict = {}


def robot_info(model: Model) -> RobotInfo | None:
    """The `RobotInfo` of a model built by `robot_model`, or None."""
    return ROBOTS.get(model)


def _diffdrive(
    desc,
    tree,
    info,
    full_terms,
    potential_full,
    params0,
    model_name,
    wheel_idx,
    node_of,
    frames,
    link_frames,
    wheel_radius,
    chan,
    units,
    torque,
    meta,
) -> Model:
    """The Lagrange–d'Alembert reduction of the planar tree with two rolling wheels."""
    path = desc.path
    xs, ys, signs, radii = [], [], [], []
    for j in wheel_idx:
        jt = desc.joints[j]
        R, p = link_frames[jt.link]
        p = p + R @ np.asarray(jt.anchor)
        a = R @ np.asarray(jt.axis)  # the spin axis in world (= root) axes at the zero pose
        forward = np.cross(a, [0.0, 0.0, 1.0])[0]  # a wheel's centre moves r θ̇ (a × z)
        if abs(abs(forward) - 1) > 1e-9:
            raise DescriptionError(
                f"{path}: wheel joint {jt.name!r}: its axis {tuple(np.round(a, 6))} must be "
                "the root's lateral (y) axis for a differential drive"
            )
        signs.append(math.copysign(1.0, forward))
        xs.append(float(p[0]))
        ys.append(float(p[1]))
        radii.append(desc.links[jt.link].cylinder_radius)
    r = wheel_radius if wheel_radius is not None else radii[0]
    if not r or r <= 0:
        raise DescriptionError(
            f"{path}: wheel radius unknown (the wheel links have no cylinder geom); give wheel_radius"
        )
    yR, yL = ys
    if not yL > yR:
        raise DescriptionError(
            f"{path}: wheels {[desc.joints[j].name for j in wheel_idx]}: the first (right) must "
            f"be right of the second (left) (lateral positions {yR:g}, {yL:g} m)"
        )
    if abs(xs[0] - xs[1]) > 1e-9:
        raise DescriptionError(
            f"{path}: wheels {[desc.joints[j].name for j in wheel_idx]}: not on one axle "
            f"(forward positions {xs[0]:g}, {xs[1]:g} m)"
        )
    xw = xs[0]
    sR, sL = signs
    n = tree.n - 3
    wR, wL = node_of[wheel_idx[0]] - 3, node_of[wheel_idx[1]] - 3
    # reduced coordinates: the kept joints in the order given (wheels first); full ones: base chain + tree order
    order = sorted(node_of, key=lambda j: node_of[j])
    kept = list(info.kept)
    perm = np.asarray([node_of[j] - 3 for j in kept])  # reduced index -> tree index (among the joints)

    def selector(p, q_f):
        phi = q_f[2]
        vR, vL = sR * r, sL * r  # wheel centre speed per unit wheel rate
        # ω = (v_R − v_L)/(y_L − y_R), u0 = v_R + ω y_R (speed of the root origin)
        w_row = np.zeros(n)
        w_row[wR], w_row[wL] = vR / (yL - yR), -vL / (yL - yR)
        u_row = np.zeros(n)
        u_row[wR], u_row[wL] = vR, 0.0
        u_row = u_row + w_row * yR
        c, s = jnp.cos(phi), jnp.sin(phi)
        u = jnp.asarray(u_row, q_f.dtype)
        lat = jnp.asarray(-xw * w_row, q_f.dtype)  # the root's lateral speed: the axle does not slide sideways
        rows = jnp.stack([c * u - s * lat, s * u + c * lat, jnp.asarray(w_row, q_f.dtype)])
        return jnp.concatenate([rows, jnp.eye(n, dtype=q_f.dtype)])[:, perm]

    def full_coordinates(q, pose):
        joints = jnp.zeros(n, q.dtype).at[perm].set(q)
        return jnp.concatenate([pose, joints])

    def terms(p, q, qd):
        q_f = full_coordinates(q, jnp.zeros(3, q.dtype))

        def tree_terms(qf, qdf):
            return full_terms(p, qf, qdf)

        return constrained_terms(tree_terms, lambda qf: selector(p, qf), q_f, qd)

    def pose_rate(p, q, qd, pose):
        return (selector(p, full_coordinates(q, pose)) @ qd)[:3]

    del order
    model = Model(
        name=model_name,
        n=n,
        nominal=params0,
        mass_matrix=lambda p, q: terms(p, q, jnp.zeros_like(q))[0],
        coriolis_force=lambda p, q, qd: terms(p, q, qd)[1],
        gravity=lambda p, q: terms(p, q, jnp.zeros_like(q))[2],
        kinetic_energy=lambda p, q, qd: 0.5 * qd @ terms(p, q, qd)[0] @ qd,
        potential_energy=lambda p, q: potential_full(p, full_coordinates(q, jnp.zeros(3, q.dtype))),
        channels=tuple(chan),
        units=tuple(units),
        torque_units=tuple(torque),
        n_pose=3,
        pose_rate=pose_rate,
        pose_names=("x", "y", "phi"),
        terms_fn=terms,
        base_map=lambda p: _base_map(n, wR, wL, sR * r, sL * r, yR, yL, perm),
        **{**meta, "config_defaults": {**meta["config_defaults"], "reference": {"kind": "path"}}},
    )
    ROBOTS[model] = info
    return model


def _base_map(n, wR, wL, vR, vL, yR, yL, perm):
    """[θ̇] = B [v, ω]: wheel rates for the root moving at v (m/s) and yaw rate ω (rad/s); zero arm rows."""
    B = np.zeros((n, 2))
    # wheel centre speed = v − ω y_wheel = (wheel speed per rate) · θ̇
    B[wR] = [1.0 / vR, -yR / vR]
    B[wL] = [1.0 / vL, -yL / vL]
    return jnp.asarray(B[perm])
