"""The small SPD solve (mmjax.core.linalg.spd_solve): values, and JAX's derivatives through its unrolled
LDLᵀ against JAX's derivatives of LAPACK's solve of the same symmetric matrix, in both modes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mmjax.core.linalg import spd_solve
from mmjax.core.svec import SVec


def _spd(rng, n):
    a = rng.normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


def _symmetric_from_lower(M):
    """What spd_solve reads: the lower triangle, mirrored."""
    return jnp.tril(M) + jnp.tril(M, -1).T


@pytest.mark.parametrize("n", [2, 3, 4])
def test_values_and_both_modes_of_derivative_match_a_dense_solve(n):
    rng = np.random.default_rng(n)
    M, b = jnp.asarray(_spd(rng, n)), jnp.asarray(rng.normal(size=n))
    dM, db = jnp.asarray(rng.normal(size=(n, n))), jnp.asarray(rng.normal(size=n))  # dM not symmetric

    def ours(M, b):
        return spd_solve(M, SVec.of(b)).array()

    def dense(M, b):
        return jnp.linalg.solve(_symmetric_from_lower(M), b)

    np.testing.assert_allclose(ours(M, b), np.linalg.solve(np.asarray(M), np.asarray(b)), rtol=1e-13)
    x, dx = jax.jvp(ours, (M, b), (dM, db))
    x_ref, dx_ref = jax.jvp(dense, (M, b), (dM, db))
    np.testing.assert_allclose(x, x_ref, rtol=1e-13)
    np.testing.assert_allclose(dx, dx_ref, rtol=1e-12, atol=1e-14)
    ct = jnp.asarray(rng.normal(size=n))
    for got, want in zip(jax.vjp(ours, M, b)[1](ct), jax.vjp(dense, M, b)[1](ct), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)
    # under vmap (the engine's form: every entry a per-sample scalar), with an array right-hand side
    Ms = jnp.stack([M, 2.0 * M]), jnp.stack([b, -b])
    np.testing.assert_allclose(jax.vmap(spd_solve)(*Ms), jax.vmap(dense)(*Ms), rtol=1e-13)
