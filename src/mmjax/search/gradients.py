"""The gradient of a scalar closed-loop objective in reverse or forward mode, written once for the searches.

Reverse mode is ``jax.value_and_grad`` (the rollout's checkpointed adjoint makes its memory
independent of the horizon, `mmjax.core.adjoint`); forward mode is ``jax.jacfwd`` with one
tangent per scalar of the argument, cheaper below a few scalars (`mmjax.config.tune.AUTO_FORWARD_MAX`).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
from jax.flatten_util import ravel_pytree

from mmjax.config.tune import MODES


def value_and_grad(f: Callable, mode: str, has_aux: bool = False) -> Callable:
    """``vg(x, *args) -> (f(x, *args), ∂f/∂x)`` of a scalar `f` (with `has_aux`, f returns (value, aux) and
    vg gives ((value, aux), ∂value/∂x)), the gradient shaped as `x` (any pytree of arrays).

    mode: ``"reverse"`` (``jax.value_and_grad``) or ``"forward"`` (``jax.jacfwd``: one tangent per scalar of x).
    """
    if mode == "reverse":
        return jax.value_and_grad(f, has_aux=has_aux)
    if mode != "forward":
        raise ValueError(f"mode: {mode!r}; allowed: {list(MODES)}")

    def vg(x, *args):
        flat, unravel = ravel_pytree(x)

        def value(y):
            out = f(unravel(y), *args)
            return (out[0] if has_aux else out), out

        jac, out = jax.jacfwd(value, has_aux=True)(flat)
        return out, unravel(jac)

    return vg
