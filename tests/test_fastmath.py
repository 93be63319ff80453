"""Fast trigonometry: the RK4 stages' sin/cos by angle addition, and the stages' disturbances by rotation, against
the exact forms, alone and in the closed loop."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mmjax.core.disturbance import Disturbance, disturbance_force, rotations, step_disturbance
from mmjax.core.fastmath import clip, maximum, reciprocal, sincos, sincos_shift
from mmjax.core.models import CART2LINK, Model
from mmjax.core.rollout import rollout


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_angle_addition_matches_exact_sincos(dtype):
    """|δ| ≤ 0.3 rad (q̇ up to 300 rad/s at dt = 1 ms): within a few ulp of sincos(x + δ)."""
    x = jnp.linspace(-20.0, 20.0, 20001, dtype=dtype)
    eps = float(jnp.finfo(dtype).eps)
    for dmax in (1e-4, 1e-2, 0.3):
        d = (dmax * jnp.sin(7.3 * x)).astype(dtype)
        s, c = jax.jit(lambda x, d: sincos_shift(*sincos(x), d))(x, d)
        se, ce = sincos(x + d)
        # the exact form rounds x + δ first (½ ulp of |x| ≤ 20, i.e. 8 eps): compare at that scale
        assert float(jnp.max(jnp.abs(s - se))) <= 12 * eps, dmax
        assert float(jnp.max(jnp.abs(c - ce))) <= 12 * eps, dmax
    # far beyond any RK4 step that still integrates (|δ| = 1 rad per stage): a small error, not a wrong value
    s, c = sincos_shift(*sincos(x), jnp.ones_like(x))
    assert float(jnp.max(jnp.abs(s - jnp.sin(x + 1.0)))) < 1e-5


def test_trig_terms_equal_terms():
    p = CART2LINK.nominal
    q, qd = jnp.array([0.3, -1.2, 2.5]), jnp.array([0.5, -2.0, 1.0])
    for a, b in zip(CART2LINK.terms_fn(p, q, qd), CART2LINK.terms(p, q, qd, CART2LINK.trig(q)), strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="angles"):
        dataclasses.replace(CART2LINK, name="bad", trig_terms_fn=None, angles=(1,))


def test_closed_loop_angle_addition_matches_exact_path(short_spec, short_run):
    """The paper's scenario (2 s, float64, a perturbed plant too): metrics within 1e-10 relative of the
    path that evaluates sin/cos at every stage."""
    f, scenario, gains = short_run
    exact_system = dataclasses.replace(short_spec.system(), angle_addition=False)
    exact = jax.jit(lambda s, g: rollout(exact_system, s, g, record_every=10))
    heavy = dataclasses.replace(scenario.plant, params=dataclasses.replace(scenario.plant.params, m1=2.4, J2=0.024))
    for sc in (scenario, dataclasses.replace(scenario, plant=heavy)):
        fast, ref = f(sc, gains), exact(sc, gains)
        np.testing.assert_allclose(fast.trajectory["q"], ref.trajectory["q"], rtol=0, atol=1e-12)
        for k, v in ref.metrics.items():
            if k in ("status", "fail_time"):
                np.testing.assert_array_equal(fast.metrics[k], v)
            else:
                np.testing.assert_allclose(fast.metrics[k], v, rtol=1e-10, atol=0, err_msg=k)
    assert isinstance(CART2LINK, Model) and CART2LINK.angles == (1, 2)


def test_stage_disturbances_by_rotation_match_the_exact_sum():
    """d(t), d(t + dt/2), d(t + dt) from one sincos per mode equal the direct sum of sines and steps
    to a few ulp of the sine arguments (which alone round to ½ ulp of ω t + φ), over 100 s (ω t up to 3e3 rad),
    steps switching inside a step included."""
    rng = np.random.default_rng(3)
    n, k, dt = 3, 4, 1e-3
    dist = Disturbance(
        bias=jnp.asarray(rng.normal(size=n)),
        sine_amplitude=jnp.asarray(rng.uniform(0, 2, (n, k))),
        sine_frequency=jnp.asarray(rng.uniform(0.1, 30.0, (n, k))),
        sine_phase=jnp.asarray(rng.uniform(-3, 3, (n, k))),
        step_time=jnp.asarray([[0.5], [1.0 + dt / 2], [2.0 + dt]]),
        step_height=jnp.ones((n, 1)),
    )
    t = jnp.concatenate([jnp.arange(2500) * dt, 100.0 - jnp.arange(100) * dt])
    got = jax.jit(jax.vmap(lambda t: [x.array() for x in step_disturbance(rotations(dist, dt), t, dt)]))(t)
    for h, d in zip((0.0, dt / 2, dt), got, strict=True):
        want = jax.vmap(lambda t, h=h: disturbance_force(dist, t + h))(t)
        arg = dist.sine_frequency * (t[:, None, None] + h) + jnp.abs(dist.sine_phase) + 1.0
        tol = 8 * np.finfo(np.float64).eps * jnp.sum(dist.sine_amplitude * arg, -1)
        assert bool(jnp.all(jnp.abs(d - want) <= tol)), (h, float(jnp.max(jnp.abs(d - want) / tol)))
    # the steps switch at the stage whose time reaches them
    np.testing.assert_array_equal(got[1][1000, 1] - got[0][1000, 1] > 0.5, True)


def test_division_free_derivatives_match_jax_away_from_ties():
    """reciprocal, maximum and clip give jnp's values bit for bit (NaN included) and, where no tie makes
    the derivative ambiguous, jnp's derivatives, in both modes."""
    x = jnp.asarray(np.random.default_rng(0).normal(size=64) * 3)
    y = x[::-1] + 0.1
    t = jnp.cos(x)
    pairs = [
        (lambda x: reciprocal(x), lambda x: 1.0 / x),
        (lambda x: maximum(x, y), lambda x: jnp.maximum(x, y)),
        (lambda x: clip(x, -1.0, 2.0), lambda x: jnp.clip(x, -1.0, 2.0)),
        (lambda x: clip(2.0, -x, x * x), lambda x: jnp.clip(2.0, -x, x * x)),
    ]
    for ours, theirs in pairs:
        np.testing.assert_array_equal(ours(x), theirs(x))
        np.testing.assert_allclose(jax.jvp(ours, (x,), (t,))[1], jax.jvp(theirs, (x,), (t,))[1], rtol=1e-15)
        np.testing.assert_allclose(
            jax.grad(lambda x, f=ours: jnp.sum(f(x) * t))(x),
            jax.grad(lambda x, f=theirs: jnp.sum(f(x) * t))(x),
            rtol=1e-15,
        )
    nan = jnp.asarray([jnp.nan, 1.0])
    np.testing.assert_array_equal(maximum(nan, 0.5), jnp.maximum(nan, 0.5))
    np.testing.assert_array_equal(maximum(0.5, nan), jnp.maximum(0.5, nan))
    np.testing.assert_array_equal(clip(nan, 0.0, 0.8), jnp.clip(nan, 0.0, 0.8))
