"""Controller and observer gains as one pytree of per-channel vectors.

All gains are traced arrays of shape (n,), so sweeps vmap over them and the
tuner differentiates with respect to them; nothing here is static.
"""

from __future__ import annotations

import jax.numpy as jnp

from mmjax.core.pytree import pytree_dataclass


@pytree_dataclass
class Gains:
    """SMC gains c1, k, h, η, boundary layer φ (units of s), and NDO gain L0.

    c1 (1/s): backstepping gain, α1 = c1 z1.
    k (1/s): sliding-surface gain, s = k z1 + z2.
    h (1/s): reaching-law gain, ṡ = −h s − η sw(s).
    eta: switching gain (units of q̈).
    phi: boundary-layer width (units of s) for `sat` and `tanh`.
    L0: observer gain (units of M / s), L(q) = L0 M̂(q)⁻¹.
    """

    c1: jnp.ndarray
    k: jnp.ndarray
    h: jnp.ndarray
    eta: jnp.ndarray
    phi: jnp.ndarray
    L0: jnp.ndarray
