"""Fast trigonometry: the RK4 stages' sin/cos by angle addition, and the stages' disturbances by rotation, against
the exact forms, alone and in the closed loop."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mmjax.core.disturbance import Disturbance, disturbance_force, rotations, step_disturbance
from mmjax.core.fastmath import SHIFT_BOUND, clip, maximum, reciprocal, sincos, sincos_shift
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


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_angle_addition_past_its_bound_is_exact_trigonometry(dtype):
    """|δ| from just past SHIFT_BOUND to 100 rad (a diverging sample's angle in one stage): sin δ, cos δ come
    from sincos, so the result is within a few ulp of sincos(x + δ) at the scale of |x + δ| (the series alone
    is off by ~δ¹³/13!: 1e-6 at δ = 2 rad); inside the bound, the series to the last bit."""
    x = jnp.linspace(-20.0, 20.0, 4001, dtype=dtype)
    eps = float(jnp.finfo(dtype).eps)
    f = jax.jit(lambda x, d: sincos_shift(*sincos(x), d))
    for dmax in (SHIFT_BOUND * (1 + 1e-6), 1.0, 2.0, 10.0, 100.0):
        d = (dmax * jnp.sign(jnp.sin(7.3 * x)) * (0.5 + 0.5 * jnp.abs(jnp.cos(3.1 * x)))).astype(dtype)
        d = jnp.where(jnp.abs(d) > SHIFT_BOUND, d, dmax).astype(dtype)
        s, c = f(x, d)
        se, ce = sincos(x + d)
        scale = 12 * eps * max(1.0, float(jnp.max(jnp.abs(x + d))) / 20)
        assert float(jnp.max(jnp.abs(s - se))) <= scale, dmax
        assert float(jnp.max(jnp.abs(c - ce))) <= scale, dmax
    inside = jnp.full_like(x, SHIFT_BOUND) * jnp.sin(7.3 * x)  # up to the bound: the series, bit for bit
    for got, ref in zip(f(x, inside), jax.jit(lambda x, d: _series_shift(*sincos(x), d))(x, inside), strict=True):
        np.testing.assert_array_equal(got, ref)


def _series_shift(s0, c0, delta):
    """Angle addition with the Taylor series alone (no bound), written out: sin δ = δ + δ z P(z), cos δ = 1 + z Q(z),
    z = δ², to δ¹¹ and δ¹² in float64 (δ⁷, δ⁸ in float32), Horner from the highest term."""
    n_sin, n_cos = (5, 6) if delta.dtype == jnp.float64 else (3, 4)
    p = [(-1.0) ** (j + 1) / math.factorial(2 * j + 3) for j in range(n_sin)]
    q = [(-1.0) ** (j + 1) / math.factorial(2 * j + 2) for j in range(n_cos)]
    z = delta * delta
    acc_s, acc_c = p[-1], q[-1]
    for cf in reversed(p[:-1]):
        acc_s = cf + z * acc_s
    for cf in reversed(q[:-1]):
        acc_c = cf + z * acc_c
    sd, cd = delta + delta * z * acc_s, 1.0 + z * acc_c
    return s0 * cd + c0 * sd, c0 * cd - s0 * sd


def test_a_step_with_a_large_angle_increment_matches_exact_trigonometry(short_spec, short_run):
    """The paper's loop from q̇ = (0, 2000, −1500) rad/s: its angles move 1 to 2 rad within one RK4 step (past
    SHIFT_BOUND at every stage). Three steps with angle addition agree with the exact path to 1e-12 relative
    (the series alone: ~1e-6)."""
    _, scenario, gains = short_run
    fast = dataclasses.replace(short_spec.system(), n_steps=3, transient_steps=1)
    exact = dataclasses.replace(fast, angle_addition=False)
    sc = dataclasses.replace(scenario, qd0=jnp.array([0.0, 2000.0, -1500.0]))
    a, b = (jax.jit(lambda s, g, system=system: rollout(system, s, g).final)(sc, gains) for system in (fast, exact))
    for x, y in ((a.q, b.q), (a.qd, b.qd)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(y))))
    assert float(jnp.max(jnp.abs(b.qd))) > 100.0  # still fast: the steps did move the angles that much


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
