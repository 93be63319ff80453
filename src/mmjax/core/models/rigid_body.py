"""Rigid-body dynamics of a kinematic tree in JAX: CRBA for M(q), RNEA for C(q, q̇) q̇, composite inertias for G(q).

Featherstone's algorithms ("Rigid Body Dynamics Algorithms", 2008, ch. 5–6), unrolled in Python for the
tree's fixed topology, so XLA sees straight-line code (batched with vmap, differentiable both ways, any
float dtype). Every node of a `Tree` is one joint with one degree of freedom. Spatial quantities are in
node coordinates, motion (ω, v) and force (n, f) as pairs of 3-vectors; a transform X from the parent
node's frame to a node's is (E, r): E rotates parent coordinates into node coordinates, r is the node's
origin in parent coordinates (Featherstone's plx form, so no 6×6 matrix is ever built). A rigid-body
inertia is (m, h = m c, Ī) with c the COM and Ī the inertia about the frame's origin.

A node's transform for joint value q: the fixed part (E0, r0) (parent frame -> the node's frame at q = 0),
then the joint: a hinge rotates about the unit axis a through the anchor p (node coordinates), a slide
translates along a. Motion subspace S = (a, p × a) for a hinge, (0, a) for a slide.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True, eq=False)
class Tree:
    """Static structure: per node (one joint each, parents before children) its parent node (-1: the
    world), fixed transform (E0 (3, 3), r0 (3,) m), kind ("hinge" | "slide"), axis and anchor (node
    coordinates); gravity (3,) m/s² in the world frame (the frame of the root nodes' parent)."""

    parent: tuple
    E0: tuple
    r0: tuple
    kind: tuple
    axis: tuple
    anchor: tuple
    gravity: tuple

    @property
    def n(self) -> int:
        return len(self.parent)

    def hinges(self) -> tuple:
        """The indices of the hinge nodes (their coordinates enter only through sin and cos)."""
        return tuple(i for i, k in enumerate(self.kind) if k == "hinge")

    def motion(self, i) -> tuple:
        """S_i = (S_ω, S_v) as numpy 3-vectors."""
        a = np.asarray(self.axis[i])
        if self.kind[i] == "slide":
            return np.zeros(3), a
        return a, np.cross(np.asarray(self.anchor[i]), a)


def skew(x):
    """[x]× (3, 3) of a 3-vector."""
    z = jnp.zeros_like(x[0])
    return jnp.stack([jnp.stack([z, -x[2], x[1]]), jnp.stack([x[2], z, -x[0]]), jnp.stack([-x[1], x[0], z])])


def transforms(tree: Tree, q, trig=None) -> list:
    """[(E_i, r_i)] for the joint values q (n,); trig: ((sin, cos) of q_i for i in `tree.hinges()`) or None."""
    dtype = q.dtype
    sc = dict(zip(tree.hinges(), trig, strict=True)) if trig is not None else {}
    out = []
    for i in range(tree.n):
        E0 = jnp.asarray(tree.E0[i], dtype)
        r0 = jnp.asarray(tree.r0[i], dtype)
        a = np.asarray(tree.axis[i])
        if tree.kind[i] == "slide":
            out.append((E0, r0 + jnp.asarray(np.asarray(tree.E0[i]).T @ a, dtype) * q[i]))
            continue
        s, c = sc[i] if i in sc else (jnp.sin(q[i]), jnp.cos(q[i]))
        A = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        A2 = A @ A
        p = np.asarray(tree.anchor[i])
        # E = R(a, q)ᵀ E0 with R = I + s A + (1 - c) A²; r = r0 + E0ᵀ (p - R p)
        E = E0 - s * jnp.asarray(A @ tree.E0[i], dtype) + (1 - c) * jnp.asarray(A2 @ tree.E0[i], dtype)
        E0T = np.asarray(tree.E0[i]).T
        r = r0 - s * jnp.asarray(E0T @ (A @ p), dtype) - (1 - c) * jnp.asarray(E0T @ (A2 @ p), dtype)
        out.append((E, r))
    return out


def _inertia_to_parent(E, r, m, h, Ib):
    """Xᵀ I X: a rigid-body inertia in node coordinates expressed in the parent's."""
    hb = E.T @ h
    R, H = skew(r), skew(hb)
    return m, hb + m * r, E.T @ Ib @ E - R @ H - skew(hb + m * r) @ R


def _force_to_parent(E, r, n, f):
    """Xᵀ f: a force in node coordinates expressed in the parent's."""
    fp = E.T @ f
    return E.T @ n + jnp.cross(r, fp), fp


def _apply_inertia(m, h, Ib, w, v):
    """I (ω, v) = (Ī ω + h × v, m v − h × ω)."""
    return Ib @ w + jnp.cross(h, v), m * v - jnp.cross(h, w)


def composite(tree: Tree, X, inertia) -> list:
    """Composite inertias [(m, h, Ī)] of every node's subtree, in node coordinates; inertia: the nodes' own."""
    Ic = list(inertia)
    for i in reversed(range(tree.n)):
        j = tree.parent[i]
        if j >= 0:
            m, h, Ib = _inertia_to_parent(*X[i], *Ic[i])
            Ic[j] = (Ic[j][0] + m, Ic[j][1] + h, Ic[j][2] + Ib)
    return Ic


def mass_matrix(tree: Tree, X, Ic, dtype) -> jnp.ndarray:
    """M (n, n) by CRBA from the transforms and composite inertias (no armature)."""
    n = tree.n
    S = [tuple(jnp.asarray(x, dtype) for x in tree.motion(i)) for i in range(n)]
    rows = [[None] * n for _ in range(n)]
    for i in range(n):
        nf = _apply_inertia(*Ic[i], *S[i])
        rows[i][i] = S[i][0] @ nf[0] + S[i][1] @ nf[1]
        j = i
        while tree.parent[j] >= 0:
            nf = _force_to_parent(*X[j], *nf)
            j = tree.parent[j]
            rows[i][j] = rows[j][i] = S[j][0] @ nf[0] + S[j][1] @ nf[1]
    zero = jnp.zeros((), dtype)
    return jnp.stack([jnp.stack([zero if x is None else x for x in row]) for row in rows])


def gravity_force(tree: Tree, X, Ic, dtype) -> jnp.ndarray:
    """G (n,) = Sᵢ · (Ic_i a_i) with a_i the reversed gravity −g (pure linear acceleration) in node i's axes."""
    g = -jnp.asarray(tree.gravity, dtype)
    acc = [None] * tree.n
    out = []
    for i in range(tree.n):
        j = tree.parent[i]
        acc[i] = X[i][0] @ (g if j < 0 else acc[j])
        m, h, _ = Ic[i]
        sw, sv = tree.motion(i)
        out.append(jnp.asarray(sw, dtype) @ jnp.cross(h, acc[i]) + jnp.asarray(sv, dtype) @ (m * acc[i]))
    return jnp.stack(out)


def velocity_force(tree: Tree, X, inertia, qd) -> jnp.ndarray:
    """C(q, q̇) q̇ (n,) by RNEA with q̈ = 0 and no gravity."""
    dtype = qd.dtype
    n = tree.n
    vel, acc, force = [None] * n, [None] * n, [None] * n
    for i in range(n):
        sw, sv = (jnp.asarray(x, dtype) for x in tree.motion(i))
        E, r = X[i]
        j = tree.parent[i]
        jw, jv = sw * qd[i], sv * qd[i]
        if j < 0:
            w, v = jw, jv
            aw, av = jnp.zeros(3, dtype), jnp.zeros(3, dtype)
        else:
            pw, pv = vel[j]
            w, v = E @ pw + jw, E @ (pv - jnp.cross(r, pw)) + jv
            qw, qv = acc[j]
            aw, av = E @ qw, E @ (qv - jnp.cross(r, qw))
        # a = X a_parent + v ×m (S q̇)
        aw, av = aw + jnp.cross(w, jw), av + jnp.cross(w, jv) + jnp.cross(v, jw)
        vel[i], acc[i] = (w, v), (aw, av)
        m, h, Ib = inertia[i]
        fa = _apply_inertia(m, h, Ib, aw, av)
        lw, lv = _apply_inertia(m, h, Ib, w, v)  # momentum; v ×f (n, f) = (ω × n + v × f, ω × f)
        force[i] = (fa[0] + jnp.cross(w, lw) + jnp.cross(v, lv), fa[1] + jnp.cross(w, lv))
    tau = [None] * n
    for i in reversed(range(n)):
        sw, sv = (jnp.asarray(x, dtype) for x in tree.motion(i))
        tau[i] = sw @ force[i][0] + sv @ force[i][1]
        j = tree.parent[i]
        if j >= 0:
            fn, ff = _force_to_parent(*X[i], *force[i])
            force[j] = (force[j][0] + fn, force[j][1] + ff)
    return jnp.stack(tau)


def world_frames(tree: Tree, X) -> list:
    """[(R_i, p_i)]: node i's axes in world coordinates (3, 3) and its origin (3,) m."""
    out = []
    for i, (E, r) in enumerate(X):
        j = tree.parent[i]
        if j < 0:
            out.append((E.T, r))
        else:
            R, p = out[j]
            out.append((R @ E.T, p + R @ r))
    return out


def potential(tree: Tree, X, inertia, dtype) -> jnp.ndarray:
    """V (J) = −Σ g · (m p + R h) over the nodes' own inertias (zero at the world origin)."""
    g = jnp.asarray(tree.gravity, dtype)
    total = jnp.zeros((), dtype)
    for (R, p), (m, h, _) in zip(world_frames(tree, X), inertia, strict=True):
        total = total - g @ (m * p + R @ h)
    return total
