"""Small per-sample vectors stored component by component (structure of arrays).

Under `vmap`, a per-sample (n,) array becomes a (B, n) array whose n
components are interleaved in memory; XLA's CPU loops over such arrays do
not vectorize across samples, and every mix with per-sample scalars ((B,)
arrays: sines, mass-matrix entries) gathers with stride n. An `SVec` holds
the n components as separate scalars, so under `vmap` each is a contiguous
(B,) array and the whole closed-loop step is elementwise work on (B,)
arrays — the layout of a hand-written batched loop. Measured on the Monte
Carlo chunk (2-core CPU): ~2× in float32.

`SVec` is a pytree (its components are the leaves), supports elementwise
arithmetic with other SVecs, scalars and (n,) arrays (indexed per
component), and `cmap` applies any elementwise function per component. The
engine (`mmjax.core.rollout`) carries its state as SVecs; `to_arrays` turns a
pytree's SVecs back into (n,) arrays at its boundaries (metrics, recorded
trajectories, final state). Every helper here also accepts plain arrays, so
the control law and observer work on either.
"""

from __future__ import annotations

import operator

import jax
import jax.numpy as jnp


@jax.tree_util.register_pytree_node_class
class SVec:
    """An n-vector as a tuple of n scalars (or of equally shaped arrays)."""

    __slots__ = ("c",)
    __array_ufunc__ = None  # numpy defers to the reflected operators below

    def __init__(self, components):
        self.c = tuple(components)

    @classmethod
    def of(cls, x) -> SVec:
        """From an (n,) array (components x[i], see `unstack`) or an SVec (itself)."""
        if isinstance(x, SVec):
            return x
        return cls(unstack(x))

    def array(self, dtype=None):
        """The (n,) array (components broadcast to a common shape first); dtype for n = 0."""
        if not self.c:
            return jnp.zeros((0,), dtype)
        return jnp.stack(jnp.broadcast_arrays(*self.c))

    def tree_flatten(self):
        return self.c, None

    @classmethod
    def tree_unflatten(cls, aux, children):
        return cls(children)

    def __len__(self):
        return len(self.c)

    def __iter__(self):
        return iter(self.c)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return SVec(self.c[i])
        return self.c[i]

    def __repr__(self):
        return f"SVec{self.c!r}"

    def __neg__(self):
        return SVec(-x for x in self.c)

    def __abs__(self):
        return SVec(jnp.abs(x) for x in self.c)

    __add__ = lambda a, b: cmap(operator.add, a, b)  # noqa: E731
    __radd__ = lambda a, b: cmap(operator.add, b, a)  # noqa: E731
    __sub__ = lambda a, b: cmap(operator.sub, a, b)  # noqa: E731
    __rsub__ = lambda a, b: cmap(operator.sub, b, a)  # noqa: E731
    __mul__ = lambda a, b: cmap(operator.mul, a, b)  # noqa: E731
    __rmul__ = lambda a, b: cmap(operator.mul, b, a)  # noqa: E731
    __truediv__ = lambda a, b: cmap(operator.truediv, a, b)  # noqa: E731
    __rtruediv__ = lambda a, b: cmap(operator.truediv, b, a)  # noqa: E731
    __pow__ = lambda a, b: cmap(operator.pow, a, b)  # noqa: E731


@jax.custom_jvp
def unstack(x) -> tuple:
    """(x[0], ..., x[n-1]) of an array along its first axis. Values by indexing (what XLA folds best);
    tangents by one split, so that reverse mode gathers the components' cotangents with one
    concatenation, where n reads x[i] would each transpose to an x-shaped array of zeros with one entry
    set, summed (under `vmap`: interleaved (B, n) arrays, a third of a gradient's work)."""
    return tuple(x[i] for i in range(x.shape[0]))


@unstack.defjvp
def _unstack_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    return unstack(x), tuple(jnp.squeeze(p, 0) for p in jax.lax.split(t, (1,) * t.shape[0], axis=0))


def _component(x, i):
    if isinstance(x, SVec):
        return x.c[i]
    if jnp.ndim(x) == 0:
        return x
    return x[i]  # an (n,) array: its i-th channel


def cmap(f, *args):
    """f applied per component when any argument is an SVec ((n,) arrays are indexed, scalars shared); else
    f(*args). Values that carry derivatives should be SVecs already (`SVec.of`): see `unstack`."""
    n = next((len(a) for a in args if isinstance(a, SVec)), None)
    if n is None:
        return f(*args)
    return SVec(f(*(_component(a, i) for a in args)) for i in range(n))


def zeros_like(x):
    return cmap(jnp.zeros_like, x)


def _fold(op, x):
    out = x.c[0]
    for v in x.c[1:]:
        out = op(out, v)
    return out


def total(x):
    """Σ_i x_i, ()."""
    return _fold(operator.add, x) if isinstance(x, SVec) else jnp.sum(x)


def max_abs(x):
    """max_i |x_i|, ()."""
    return _fold(jnp.maximum, abs(x)) if isinstance(x, SVec) else jnp.max(jnp.abs(x))


def any_true(x):
    """any_i x_i for a boolean vector, ()."""
    return _fold(operator.or_, x) if isinstance(x, SVec) else jnp.any(x)


def to_arrays(tree):
    """The pytree with every SVec replaced by its (n,) array."""
    return jax.tree_util.tree_map(
        lambda x: x.array() if isinstance(x, SVec) else x,
        tree,
        is_leaf=lambda x: isinstance(x, SVec),
    )
