"""cart2link: closed form against autodiff, and the invariants of Lagrangian mechanics."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_states

from mmjax.core.models import CART2LINK, CART2LINK_AUTODIFF, Cart2LinkParams, coriolis_matrix, lagrangian_model
from mmjax.core.models.cart2link import kinetic_energy, potential_energy

FIELDS = [f.name for f in dataclasses.fields(Cart2LinkParams)]


def perturbed_params(key, count):
    """Parameters scaled by uniform factors in [0.5, 1.5], batched (count,)."""
    nominal = CART2LINK.nominal
    factors = jax.random.uniform(key, (count, len(FIELDS)), minval=0.5, maxval=1.5)
    return Cart2LinkParams(**{f: getattr(nominal, f) * factors[:, i] for i, f in enumerate(FIELDS)})


@pytest.fixture(scope="module")
def samples():
    q, qd = random_states(jax.random.key(0), 3, 64, scale=3.0)
    return perturbed_params(jax.random.key(1), 64), q, qd


@pytest.mark.parametrize("fn", ["mass_matrix", "gravity", "coriolis_force"])
def test_closed_form_equals_autodiff(samples, fn):
    p, q, qd = samples
    args = (p, q) if fn != "coriolis_force" else (p, q, qd)
    closed = jax.vmap(getattr(CART2LINK, fn))(*args)
    auto = jax.vmap(getattr(CART2LINK_AUTODIFF, fn))(*args)
    np.testing.assert_allclose(closed, auto, rtol=0, atol=1e-12 * max(1.0, float(jnp.max(jnp.abs(auto)))))


def test_mass_matrix_symmetric_positive_definite(samples):
    p, q, _ = samples
    M = jax.vmap(CART2LINK.mass_matrix)(p, q)
    np.testing.assert_allclose(M, jnp.swapaxes(M, 1, 2), atol=0)
    assert float(jnp.min(jnp.linalg.eigvalsh(M))) > 0


def test_skew_symmetry_of_Mdot_minus_2C(samples):
    p, q, qd = samples

    def residual(p, q, qd, x):
        Mdot = jax.jvp(lambda q: CART2LINK.mass_matrix(p, q), (q,), (qd,))[1]
        C = coriolis_matrix(CART2LINK.mass_matrix, p, q, qd)
        return x @ (Mdot - 2 * C) @ x, C @ qd - CART2LINK.coriolis_force(p, q, qd)

    x = jax.random.normal(jax.random.key(2), q.shape, dtype=jnp.float64)
    quad, diff = jax.vmap(residual)(p, q, qd, x)
    assert float(jnp.max(jnp.abs(quad))) < 1e-12
    assert float(jnp.max(jnp.abs(diff))) < 1e-12  # C from Christoffel symbols gives C q̇


def _passive_energy_error(dt, horizon=2.0):
    """|E(T) − E(0)| for τ = 0, d = 0 integrated by RK4 with step dt."""
    p = CART2LINK.nominal

    def f(x):
        q, qd = x
        return qd, CART2LINK.forward_dynamics(p, q, qd, jnp.zeros(3))

    def step(x, _):
        k1 = f(x)
        k2 = f(jax.tree.map(lambda a, b: a + dt / 2 * b, x, k1))
        k3 = f(jax.tree.map(lambda a, b: a + dt / 2 * b, x, k2))
        k4 = f(jax.tree.map(lambda a, b: a + dt * b, x, k3))
        return jax.tree.map(lambda a, b, c, d, e: a + dt / 6 * (b + 2 * c + 2 * d + e), x, k1, k2, k3, k4), None

    x0 = (jnp.array([0.0, 0.3, -0.5]), jnp.array([0.5, 1.0, -2.0]))
    x1, _ = jax.lax.scan(step, x0, None, length=round(horizon / dt))
    return abs(float(CART2LINK.energy(p, *x1) - CART2LINK.energy(p, *x0)))


def test_energy_conserved_with_fourth_order_error():
    errors = [_passive_energy_error(dt) for dt in (0.01, 0.005, 0.0025)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert errors[-1] < 1e-7
    # RK4 is 4th order; on this smooth passive run the energy error converges at
    # about dt^4–dt^5 (measured 5.0, 5.1), never slower than 4th order
    assert np.all((orders > 3.7) & (orders < 5.6)), (errors, orders)


def test_payload_equals_point_mass_energy():
    """with_payload must equal the model whose energy includes a point mass at the tip."""
    mp = 0.7

    def tip(p, q):
        x, t1, t2 = q
        return jnp.stack(
            [
                x + p.l1 * jnp.cos(t1) + p.l2 * jnp.cos(t1 + t2),
                p.l1 * jnp.sin(t1) + p.l2 * jnp.sin(t1 + t2),
            ]
        )

    def T(p, q, qd):
        v = jax.jvp(lambda q: tip(p, q), (q,), (qd,))[1]
        return kinetic_energy(p, q, qd) + 0.5 * mp * v @ v

    def V(p, q):
        return potential_energy(p, q) + mp * p.g * tip(p, q)[1]

    ref = lagrangian_model("cart2link_payload", 3, CART2LINK.nominal, T, V)
    p = CART2LINK.nominal
    pp = CART2LINK.with_payload(p, mp)
    q, qd = random_states(jax.random.key(3), 3, 16, scale=3.0)
    for a, b in [
        (
            jax.vmap(CART2LINK.mass_matrix, (None, 0))(pp, q),
            jax.vmap(ref.mass_matrix, (None, 0))(p, q),
        ),
        (jax.vmap(CART2LINK.gravity, (None, 0))(pp, q), jax.vmap(ref.gravity, (None, 0))(p, q)),
        (
            jax.vmap(CART2LINK.coriolis_force, (None, 0, 0))(pp, q, qd),
            jax.vmap(ref.coriolis_force, (None, 0, 0))(p, q, qd),
        ),
    ]:
        np.testing.assert_allclose(a, b, atol=1e-12)
