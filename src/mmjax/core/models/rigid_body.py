"""Rigid-body dynamics of a kinematic tree in JAX: CRBA for M(q), RNEA for C(q, q̇) q̇, composite inertias for G(q).

Featherstone's algorithms ("Rigid Body Dynamics Algorithms", 2008, ch. 5–6), unrolled in Python for the
tree's fixed topology. Every node of a `Tree` is one joint with one degree of freedom. Spatial quantities are
in node coordinates, motion (ω, v) and force (n, f) as pairs of 3-vectors; a transform X from the parent
node's frame to a node's is (E, r): E rotates parent coordinates into node coordinates, r is the node's
origin in parent coordinates (Featherstone's plx form). A rigid-body inertia is (m, h = m c, Ī) with c the
COM and Ī the inertia about the frame's origin.

Generated scalar code. Every vector and matrix is a tuple of scalars, each a Python float (a constant of
the description) or a traced array; products with a constant 0 or ±1 are dropped while tracing, so the
unit axes and the mostly axis-aligned frames of real robots cost nothing. What XLA gets is one straight
line of elementwise operations (under vmap: on whole batches), which it fuses and compiles quickly; no
tiny matrix products. Description constants within 1e-14 of 0 or ±1 (e.g. cos(π/2) from an rpy) are taken
as exactly that.

A node's transform for joint value q: the fixed part (E0, r0) (parent frame -> the node's frame at q = 0),
then the joint: a hinge rotates about the unit axis a through the anchor p (node coordinates), a slide
translates along a. Motion subspace S = (a, p × a) for a hinge, (0, a) for a slide.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

# --------------------------------------------------------------------------- scalar algebra with constant folding


def const(x) -> float:
    """A description constant as a float, snapped to 0 or ±1 within 1e-14."""
    x = float(x)
    for v in (0.0, 1.0, -1.0):
        if abs(x - v) < 1e-14:
            return v
    return x


def _is(x, v) -> bool:
    return isinstance(x, float) and x == v


def add(a, b):
    if _is(a, 0.0):
        return b
    if _is(b, 0.0):
        return a
    return a + b


def sub(a, b):
    if _is(b, 0.0):
        return a
    if _is(a, 0.0):
        return neg(b)
    return a - b


def neg(a):
    return -a


def mul(a, b):
    if _is(a, 0.0) or _is(b, 0.0):
        return 0.0
    if _is(a, 1.0):
        return b
    if _is(b, 1.0):
        return a
    if _is(a, -1.0):
        return -b
    if _is(b, -1.0):
        return -a
    return a * b


def total(*xs):
    out = 0.0
    for x in xs:
        out = add(out, x)
    return out


def dot(u, v):
    return total(*(mul(a, b) for a, b in zip(u, v, strict=True)))


def vadd(u, v):
    return tuple(add(a, b) for a, b in zip(u, v, strict=True))


def vsub(u, v):
    return tuple(sub(a, b) for a, b in zip(u, v, strict=True))


def vscale(s, v):
    return tuple(mul(s, a) for a in v)


def cross(u, v):
    return (
        sub(mul(u[1], v[2]), mul(u[2], v[1])),
        sub(mul(u[2], v[0]), mul(u[0], v[2])),
        sub(mul(u[0], v[1]), mul(u[1], v[0])),
    )


def matvec(A, v):
    return tuple(dot(row, v) for row in A)


def transpose(A):
    return tuple(tuple(A[j][i] for j in range(3)) for i in range(3))


def matmul(A, B):
    Bt = transpose(B)
    return tuple(tuple(dot(row, col) for col in Bt) for row in A)


def madd(A, B):
    return tuple(vadd(a, b) for a, b in zip(A, B, strict=True))


def mscale(s, A):
    return tuple(vscale(s, a) for a in A)


def skew(x):
    return (
        (0.0, neg(x[2]) if not _is(x[2], 0.0) else 0.0, x[1]),
        (x[2], 0.0, neg(x[0]) if not _is(x[0], 0.0) else 0.0),
        (neg(x[1]) if not _is(x[1], 0.0) else 0.0, x[0], 0.0),
    )


def constants(a) -> tuple:
    """A numpy vector or matrix as nested tuples of `const` floats."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1:
        return tuple(const(x) for x in a)
    return tuple(tuple(const(x) for x in row) for row in a)


def to_array(x, dtype):
    """Nested tuples of scalars as an array (constants broadcast)."""
    if isinstance(x, tuple):
        return jnp.stack([to_array(e, dtype) for e in x])
    return jnp.asarray(x, dtype)


_ONE: list = []


def barrier(x):
    """`x` (nested tuples of scalars) divided by a traced 1: XLA counts a division as expensive and so
    materializes it once instead of fusing (and recomputing) its whole history into each of its consumers,
    which for a deep tree's shared intermediates grows without bound. Exact (x / 1 = x); constants pass."""
    if not _ONE:
        return x
    one = _ONE[-1]
    return jax.tree.map(lambda v: v if isinstance(v, float) else v / one, x)


class fusion_barriers:
    """Within the block, `barrier` divides by ``one`` (a traced array equal to 1)."""

    def __init__(self, one):
        self.one = one

    def __enter__(self):
        _ONE.append(self.one)

    def __exit__(self, *exc):
        _ONE.pop()


ZERO3 = (0.0, 0.0, 0.0)
ZERO33 = (ZERO3, ZERO3, ZERO3)
EYE3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


# --------------------------------------------------------------------------- the tree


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
        """S_i = (S_ω, S_v) as tuples of constants."""
        a = np.asarray(self.axis[i], dtype=np.float64)
        if self.kind[i] == "slide":
            return ZERO3, constants(a)
        return constants(a), constants(np.cross(np.asarray(self.anchor[i]), a))


def rigid_inertia(m, c, Ic):
    """(m, h, Ī) of a body of mass m with COM c and inertia Ic about the COM: Ī = Ic + m (|c|² 1 − c cᵀ)."""
    cc = dot(c, c)
    shift = tuple(tuple(sub(mul(cc, EYE3[i][j]), mul(c[i], c[j])) for j in range(3)) for i in range(3))
    return m, vscale(m, c), madd(Ic, mscale(m, shift))


def add_inertia(a, b):
    return add(a[0], b[0]), vadd(a[1], b[1]), madd(a[2], b[2])


def transforms(tree: Tree, q, trig=None) -> list:
    """[(E_i, r_i)] for the joint values q (n,); trig: ((sin, cos) of q_i for i in `tree.hinges()`) or None."""
    sc = dict(zip(tree.hinges(), trig, strict=True)) if trig is not None else {}
    out = []
    for i in range(tree.n):
        E0n = np.asarray(tree.E0[i], dtype=np.float64)
        E0, r0 = constants(E0n), constants(tree.r0[i])
        a = np.asarray(tree.axis[i], dtype=np.float64)
        if tree.kind[i] == "slide":
            out.append((E0, vadd(r0, vscale(q[i], constants(E0n.T @ a)))))
            continue
        s, c = sc[i] if i in sc else (jnp.sin(q[i]), jnp.cos(q[i]))
        c1 = 1 - c
        A = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        A2 = A @ A
        p = np.asarray(tree.anchor[i], dtype=np.float64)
        # E = R(a, q)ᵀ E0 with R = I + s A + (1 - c) A²; r = r0 + E0ᵀ (p - R p)
        AE, A2E = constants(A @ E0n), constants(A2 @ E0n)
        E = tuple(tuple(add(sub(E0[k][j], mul(s, AE[k][j])), mul(c1, A2E[k][j])) for j in range(3)) for k in range(3))
        u, w = constants(E0n.T @ (A @ p)), constants(E0n.T @ (A2 @ p))
        r = tuple(sub(sub(r0[k], mul(s, u[k])), mul(c1, w[k])) for k in range(3))
        out.append(barrier((E, r)))
    return out


def _inertia_to_parent(E, r, m, h, Ib):
    """Xᵀ I X: a rigid-body inertia in node coordinates expressed in the parent's."""
    Et = transpose(E)
    hb = matvec(Et, h)
    R, H = skew(r), skew(hb)
    hp = vadd(hb, vscale(m, r))
    rot = matmul(matmul(Et, Ib), E)
    return m, hp, madd(rot, mscale(-1.0, madd(matmul(R, H), matmul(skew(hp), R))))


def _force_to_parent(E, r, n, f):
    """Xᵀ f: a force in node coordinates expressed in the parent's."""
    Et = transpose(E)
    fp = matvec(Et, f)
    return vadd(matvec(Et, n), cross(r, fp)), fp


def _apply_inertia(m, h, Ib, w, v):
    """I (ω, v) = (Ī ω + h × v, m v − h × ω)."""
    return vadd(matvec(Ib, w), cross(h, v)), vsub(vscale(m, v), cross(h, w))


def composite(tree: Tree, X, inertia) -> list:
    """Composite inertias [(m, h, Ī)] of every node's subtree, in node coordinates; inertia: the nodes' own."""
    Ic = list(inertia)
    for i in reversed(range(tree.n)):
        j = tree.parent[i]
        if j >= 0:
            Ic[j] = barrier(add_inertia(Ic[j], _inertia_to_parent(*X[i], *Ic[i])))
    return Ic


def mass_matrix(tree: Tree, X, Ic) -> list:
    """M as rows of scalars (n × n) by CRBA from the transforms and composite inertias (no armature)."""
    n = tree.n
    S = [tree.motion(i) for i in range(n)]
    rows = [[0.0] * n for _ in range(n)]
    for i in range(n):
        nf = _apply_inertia(*Ic[i], *S[i])
        rows[i][i] = add(dot(S[i][0], nf[0]), dot(S[i][1], nf[1]))
        j = i
        while tree.parent[j] >= 0:
            nf = barrier(_force_to_parent(*X[j], *nf))
            j = tree.parent[j]
            rows[i][j] = rows[j][i] = add(dot(S[j][0], nf[0]), dot(S[j][1], nf[1]))
    return rows


def gravity_force(tree: Tree, X, Ic) -> list:
    """G (n scalars) = Sᵢ · (Ic_i a_i), a_i the reversed gravity −g (a pure linear acceleration) in node i's axes."""
    g = tuple(const(-x) for x in tree.gravity)
    acc = [None] * tree.n
    out = []
    for i in range(tree.n):
        j = tree.parent[i]
        acc[i] = barrier(matvec(X[i][0], g if j < 0 else acc[j]))
        m, h, _ = Ic[i]
        sw, sv = tree.motion(i)
        out.append(add(dot(sw, cross(h, acc[i])), dot(sv, vscale(m, acc[i]))))
    return out


def velocity_force(tree: Tree, X, inertia, qd) -> list:
    """C(q, q̇) q̇ (n scalars) by RNEA with q̈ = 0 and no gravity."""
    n = tree.n
    vel, acc, force = [None] * n, [None] * n, [None] * n
    for i in range(n):
        sw, sv = tree.motion(i)
        E, r = X[i]
        j = tree.parent[i]
        jw, jv = vscale(qd[i], sw), vscale(qd[i], sv)
        if j < 0:
            w, v = jw, jv
            aw, av = ZERO3, ZERO3
        else:
            pw, pv = vel[j]
            w, v = vadd(matvec(E, pw), jw), vadd(matvec(E, vsub(pv, cross(r, pw))), jv)
            qw, qv = acc[j]
            aw, av = matvec(E, qw), matvec(E, vsub(qv, cross(r, qw)))
        # a = X a_parent + v ×m (S q̇)
        aw, av = vadd(aw, cross(w, jw)), vadd(av, vadd(cross(w, jv), cross(v, jw)))
        vel[i], acc[i] = barrier(((w, v), (aw, av)))
        m, h, Ib = inertia[i]
        fa = _apply_inertia(m, h, Ib, aw, av)
        lw, lv = _apply_inertia(m, h, Ib, w, v)  # momentum; v ×f (n, f) = (ω × n + v × f, ω × f)
        force[i] = barrier((vadd(fa[0], vadd(cross(w, lw), cross(v, lv))), vadd(fa[1], cross(w, lv))))
    tau = [None] * n
    for i in reversed(range(n)):
        sw, sv = tree.motion(i)
        tau[i] = add(dot(sw, force[i][0]), dot(sv, force[i][1]))
        j = tree.parent[i]
        if j >= 0:
            fn, ff = _force_to_parent(*X[i], *force[i])
            force[j] = barrier((vadd(force[j][0], fn), vadd(force[j][1], ff)))
    return tau


def world_frames(tree: Tree, X) -> list:
    """[(R_i, p_i)]: node i's axes in world coordinates (3 × 3) and its origin (3) m, as scalars."""
    out = []
    for i, (E, r) in enumerate(X):
        j = tree.parent[i]
        if j < 0:
            out.append((transpose(E), r))
        else:
            R, p = out[j]
            out.append((matmul(R, transpose(E)), vadd(p, matvec(R, r))))
    return out


def potential(tree: Tree, X, inertia):
    """V (J) = −Σ g · (m p + R h) over the nodes' own inertias (zero at the world origin), a scalar."""
    g = tuple(const(x) for x in tree.gravity)
    out = 0.0
    for (R, p), (m, h, _) in zip(world_frames(tree, X), inertia, strict=True):
        out = sub(out, dot(g, vadd(vscale(m, p), matvec(R, h))))
    return out
