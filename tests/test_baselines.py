"""The baseline laws of `mmjax.core.baselines` against hand computations, closed forms and their defaults,
on the SVec path the engine uses, and once each through the engine."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mmjax.core import baselines
from mmjax.core.control import SMC, NominalTerms, Reference, componentwise
from mmjax.core.law import CONTROLLERS, OBSERVERS, pair_params
from mmjax.core.models import CART2LINK
from mmjax.core.observer import NDO
from mmjax.core.svec import SVec
from mmjax.domain.params import LawContext, resolve_values

MODEL = CART2LINK
P = CART2LINK.nominal
N = CART2LINK.n
LAWS = (baselines.PD_GRAVITY, baselines.COMPUTED_TORQUE, baselines.SUPER_TWISTING)


def context(q0=None) -> LawContext:
    q0 = jnp.zeros(N) if q0 is None else q0
    return LawContext(N, np.asarray(MODEL.mass_matrix(P, q0)))


def defaults(law, given=None, ctx=None) -> dict:
    """The law's resolved default values (host arrays), `given` on top."""
    values = {p.name: None if p.derived else p.default for p in law.params}
    values.update(given or {})
    resolved = resolve_values(law.params, values, ctx or context())
    return {k: np.asarray(v, np.float64) for k, v in resolved.items()}


def traced(values: dict) -> dict:
    return {k: jnp.asarray(v) for k, v in values.items()}


@pytest.fixture(scope="module")
def state():
    """A random state, reference, estimate, law state and the model's terms there (NumPy and JAX)."""
    rng = np.random.default_rng(7)
    q, qd, q_r, qd_r, qdd_r, d_hat, w, z2, z3 = (rng.normal(size=N) for _ in range(9))
    M, cqd, G = (np.asarray(a) for a in MODEL.terms(P, jnp.asarray(q), jnp.asarray(qd)))
    gains = rng.uniform(0.5, 20.0, size=(4, N))
    return dict(
        q=q,
        qd=qd,
        q_r=q_r,
        qd_r=qd_r,
        qdd_r=qdd_r,
        d_hat=d_hat,
        w=w,
        z2=z2,
        z3=z3,
        M=M,
        cqd=cqd,
        G=G,
        gains=gains,
        z1=rng.normal(size=N),
    )


def terms_of(s) -> NominalTerms:
    return NominalTerms(jnp.asarray(s["M"]), jnp.asarray(s["cqd"]), jnp.asarray(s["G"]))


def ref_of(s) -> Reference:
    return Reference(jnp.asarray(s["q_r"]), jnp.asarray(s["qd_r"]), jnp.asarray(s["qdd_r"]))


def random_params(law, s) -> dict:
    """The law's defaults with its per-channel gains replaced by random ones (so no default hides a term)."""
    p = defaults(law)
    names = [q.name for q in law.params if q.per_channel]
    return traced({**p, **dict(zip(names, s["gains"], strict=False))})


def run(law, p, s, x=None):
    x = law.init(p, jnp.asarray(s["q"]), jnp.asarray(s["qd"])) if x is None else x
    args = (terms_of(s), jnp.asarray(s["q"]), jnp.asarray(s["qd"]), ref_of(s), jnp.asarray(s["d_hat"]))
    return law.control(p, x, *args)


# --- hand computations --------------------------------------------------------------------------------


def test_registered_and_no_clash():
    for law in LAWS:
        assert CONTROLLERS[law.name] is law
        pair_params(law, NDO)  # raises on a clash
        pair_params(law, baselines.ESO)
    assert OBSERVERS["eso"] is baselines.ESO and OBSERVERS["eso_velocity"] is baselines.ESO_VELOCITY
    pair_params(SMC, baselines.ESO)
    pair_params(SMC, baselines.ESO_VELOCITY)
    assert {p.name for p in baselines.ESO.params}.isdisjoint(p.name for law in CONTROLLERS.values() for p in law.params)


def test_pd_gravity_formula(state):
    s, p = state, random_params(baselines.PD_GRAVITY, state)
    tau, sig, x = run(baselines.PD_GRAVITY, p, s)
    z1, z1d = s["q"] - s["q_r"], s["qd"] - s["qd_r"]
    want = s["G"] - np.asarray(p["kp"]) * z1 - np.asarray(p["kd"]) * z1d - s["d_hat"]
    np.testing.assert_allclose(tau, want, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(sig, np.zeros(N))
    assert x == ()


def test_computed_torque_formula(state):
    s, p = state, random_params(baselines.COMPUTED_TORQUE, state)
    tau, sig, x = run(baselines.COMPUTED_TORQUE, p, s)
    z1, z1d = s["q"] - s["q_r"], s["qd"] - s["qd_r"]
    v = s["qdd_r"] - np.asarray(p["kd"]) * z1d - np.asarray(p["kp"]) * z1
    want = s["M"] @ v + s["cqd"] + s["G"] - s["d_hat"]
    np.testing.assert_allclose(tau, want, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(sig, np.zeros(N))
    assert x == ()


def test_super_twisting_formula(state):
    s, p = state, random_params(baselines.SUPER_TWISTING, state)
    lam, k1, k2 = (np.asarray(p[k]) for k in ("lam", "k1", "k2"))
    tau, sig, w_rate = run(baselines.SUPER_TWISTING, p, s, x=jnp.asarray(s["w"]))
    z1, z1d = s["q"] - s["q_r"], s["qd"] - s["qd_r"]
    sigma = z1d + lam * z1

    def tau_of(root):
        v = -k1 * root + s["w"]
        return s["M"] @ (s["qdd_r"] - lam * z1d + v) + s["cqd"] + s["G"] - s["d_hat"]

    np.testing.assert_allclose(sig, sigma, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(tau, tau_of(sigma / np.sqrt(np.abs(sigma) + baselines.ST_EPS)), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(tau, tau_of(np.sqrt(np.abs(sigma)) * np.sign(sigma)), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(w_rate, -k2 * np.sign(sigma), rtol=1e-12, atol=0)
    np.testing.assert_allclose(baselines.st_surface(p, s["q"], s["qd"], ref_of(s)), sigma, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(baselines.SUPER_TWISTING.init(p, s["q"], s["qd"]), np.zeros(N))


def test_eso_velocity_formula(state):
    s = state
    p = traced({"omega_o": 37.0})
    xi = (jnp.asarray(s["z2"]), jnp.asarray(s["z3"]))
    tau = s["gains"][0]
    z2_rate, z3_rate = baselines.ESO_VELOCITY.rate(p, terms_of(s), xi, s["q"], s["qd"], jnp.asarray(tau))
    e = s["qd"] - s["z2"]
    want2 = np.linalg.solve(s["M"], tau - s["cqd"] - s["G"]) + s["z3"] + 2 * 37.0 * e
    np.testing.assert_allclose(z2_rate, want2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(z3_rate, 37.0**2 * e, rtol=1e-12, atol=1e-12)
    d_hat = baselines.ESO_VELOCITY.estimate(p, terms_of(s), xi, s["q"], s["qd"])
    np.testing.assert_allclose(d_hat, s["M"] @ s["z3"], rtol=1e-12, atol=1e-12)
    z2_0, z3_0 = baselines.ESO_VELOCITY.init(p, jnp.asarray(s["q"]), jnp.asarray(s["qd"]))
    np.testing.assert_array_equal(z2_0, s["qd"])
    d0 = baselines.ESO_VELOCITY.estimate(p, terms_of(s), (z2_0, z3_0), s["q"], s["qd"])
    np.testing.assert_array_equal(d0, np.zeros(N))


def test_eso_formula(state):
    s, w = state, 37.0
    p = traced({"omega_o": w})
    xi = tuple(jnp.asarray(s[k]) for k in ("z1", "z2", "z3"))
    tau = s["gains"][0]
    z1_rate, z2_rate, z3_rate = baselines.ESO.rate(p, terms_of(s), xi, s["q"], s["qd"], jnp.asarray(tau))
    e = s["q"] - s["z1"]
    np.testing.assert_allclose(z1_rate, s["z2"] + 3 * w * e, rtol=1e-12, atol=1e-12)
    want2 = s["z3"] + np.linalg.solve(s["M"], tau - s["cqd"] - s["G"]) + 3 * w**2 * e
    np.testing.assert_allclose(z2_rate, want2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(z3_rate, w**3 * e, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        baselines.ESO.estimate(p, terms_of(s), xi, s["q"], s["qd"]), s["M"] @ s["z3"], rtol=1e-12, atol=1e-12
    )
    x0 = baselines.ESO.init(p, jnp.asarray(s["q"]), jnp.asarray(s["qd"]))
    np.testing.assert_array_equal(x0[0], s["q"])
    np.testing.assert_array_equal(x0[1], s["qd"])
    np.testing.assert_array_equal(baselines.ESO.estimate(p, terms_of(s), x0, s["q"], s["qd"]), np.zeros(N))
    # position only: q̇ reaches the rates through Ĉq̇ alone (the terms are given, so not at all here)
    moved = baselines.ESO.rate(p, terms_of(s), xi, s["q"], s["qd"] + 1.0, jnp.asarray(tau))
    for a, b in zip(moved, (z1_rate, z2_rate, z3_rate), strict=True):
        np.testing.assert_array_equal(a, b)


def test_eso_error_dynamics(state):
    """Exact model, constant d, frozen state: ė = A e for e = (ẑ1 − q, ẑ2 − q̇, ẑ3 − M̂⁻¹ d), A =
    [[−β1, 1, 0], [−β2, 0, 1], [−β3, 0, 0]] with the triple eigenvalue −ω_o, q̈ from the forward dynamics."""
    s, w = state, 37.0
    p = traced({"omega_o": w})
    d = np.array([5.0, -2.0, 0.7])
    tau = jnp.asarray(s["gains"][1])
    xi = tuple(jnp.asarray(s[k]) for k in ("z1", "z2", "z3"))
    rates = baselines.ESO.rate(p, terms_of(s), xi, s["q"], s["qd"], tau)
    qdd = np.asarray(MODEL.forward_dynamics(P, jnp.asarray(s["q"]), jnp.asarray(s["qd"]), tau + d))
    e = np.stack([s["z1"] - s["q"], s["z2"] - s["qd"], s["z3"] - np.linalg.solve(s["M"], d)])
    a = np.array([[-3 * w, 1.0, 0.0], [-3 * w**2, 0.0, 1.0], [-(w**3), 0.0, 0.0]])
    got = np.stack([rates[0] - s["qd"], rates[1] - qdd, rates[2]])  # d is constant
    np.testing.assert_allclose(got, a @ e, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(np.linalg.eigvals(a), [-w] * 3, rtol=1e-4)  # a triple root: to ~ε^(1/3)


def test_svec_path_equals_arrays(state):
    """What the engine calls: per-channel values, q, q̇, d̂ and the law state as SVecs, M as rows of scalars."""
    s = state
    comp = componentwise(terms_of(s))
    q, qd, d_hat = (SVec.of(jnp.asarray(s[k])) for k in ("q", "qd", "d_hat"))
    for law in LAWS:
        p = random_params(law, s)
        ps = {k: SVec.of(v) if jnp.ndim(v) == 1 else v for k, v in p.items()}
        x = jnp.asarray(s["w"]) if law is baselines.SUPER_TWISTING else ()
        xs = SVec.of(x) if law is baselines.SUPER_TWISTING else ()
        want = run(law, p, s, x=x)
        got = law.control(ps, xs, comp, q, qd, ref_of(s), d_hat)
        for a, b in zip(got, want, strict=True):
            if a == ():
                assert b == ()
                continue
            assert isinstance(a, SVec), law.name
            np.testing.assert_allclose(a.array(), b, rtol=1e-12, atol=1e-12, err_msg=law.name)
        x0 = law.init(ps, q, qd)
        assert x0 == () or isinstance(x0, SVec)
    p = traced({"omega_o": 37.0})
    xi = (jnp.asarray(s["z2"]), jnp.asarray(s["z3"]))
    xis = tuple(SVec.of(v) for v in xi)
    tau = jnp.asarray(s["gains"][0])
    for a, b in zip(
        baselines.ESO_VELOCITY.rate(p, comp, xis, q, qd, SVec.of(tau)),
        baselines.ESO_VELOCITY.rate(p, terms_of(s), xi, s["q"], s["qd"], tau),
        strict=True,
    ):
        np.testing.assert_allclose(a.array(), b, rtol=1e-12, atol=1e-12)
    got = baselines.ESO_VELOCITY.estimate(p, comp, xis, q, qd)
    want = baselines.ESO_VELOCITY.estimate(p, terms_of(s), xi, s["q"], s["qd"])
    np.testing.assert_allclose(got.array(), want, rtol=1e-12)
    assert all(isinstance(v, SVec) for v in baselines.ESO_VELOCITY.init(p, q, qd))
    xi3 = tuple(jnp.asarray(s[k]) for k in ("z1", "z2", "z3"))
    for a, b in zip(
        baselines.ESO.rate(p, comp, tuple(SVec.of(v) for v in xi3), q, qd, SVec.of(tau)),
        baselines.ESO.rate(p, terms_of(s), xi3, s["q"], s["qd"], tau),
        strict=True,
    ):
        np.testing.assert_allclose(a.array(), b, rtol=1e-12, atol=1e-12)
    assert all(isinstance(v, SVec) for v in baselines.ESO.init(p, q, qd))


# --- closed forms -------------------------------------------------------------------------------------


def test_computed_torque_error_dynamics(state):
    """Exact model, no disturbance: z̈1 = −kd ż1 − kp z1."""
    s, p = state, random_params(baselines.COMPUTED_TORQUE, state)
    tau, _, _ = baselines.COMPUTED_TORQUE.control(
        p, (), terms_of(s), jnp.asarray(s["q"]), jnp.asarray(s["qd"]), ref_of(s), jnp.zeros(N)
    )
    qdd = MODEL.forward_dynamics(P, jnp.asarray(s["q"]), jnp.asarray(s["qd"]), tau)
    z1, z1d = s["q"] - s["q_r"], s["qd"] - s["qd_r"]
    np.testing.assert_allclose(qdd - s["qdd_r"], -np.asarray(p["kd"]) * z1d - np.asarray(p["kp"]) * z1, atol=1e-10)


def test_pd_gravity_on_the_reference(state):
    """q = q_d, q̇ = q̇_d, d̂ = 0: τ = Ĝ(q) exactly."""
    s, p = state, random_params(baselines.PD_GRAVITY, state)
    ref = Reference(jnp.asarray(s["q"]), jnp.asarray(s["qd"]), jnp.asarray(s["qdd_r"]))
    tau, _, _ = baselines.PD_GRAVITY.control(
        p, (), terms_of(s), jnp.asarray(s["q"]), jnp.asarray(s["qd"]), ref, jnp.zeros(N)
    )
    np.testing.assert_array_equal(tau, s["G"])


def test_super_twisting_on_the_surface(state):
    """σ = 0: v = w (no sqrt term) and ẇ = 0; near σ = 0 too, to the regularization; finite gradient at 0."""
    s, p = state, random_params(baselines.SUPER_TWISTING, state)
    law, lam = baselines.SUPER_TWISTING, np.asarray(p["lam"])
    w = jnp.asarray(s["w"])
    ref = Reference(jnp.asarray(s["q"]), jnp.asarray(s["qd"]), jnp.asarray(s["qdd_r"]))  # z1 = ż1 = 0
    args = (terms_of(s), jnp.asarray(s["q"]), jnp.asarray(s["qd"]), ref, jnp.asarray(s["d_hat"]))
    tau, sig, w_rate = law.control(p, w, *args)
    np.testing.assert_array_equal(sig, np.zeros(N))
    np.testing.assert_array_equal(w_rate, np.zeros(N))
    np.testing.assert_allclose(tau, s["M"] @ (s["qdd_r"] + s["w"]) + s["cqd"] + s["G"] - s["d_hat"], rtol=1e-12)
    # σ = 0 with z1 ≠ 0 (up to rounding): v = w, the error on the surface ż1 = −λ z1
    z1 = s["q"] - s["q_r"]
    ref = Reference(jnp.asarray(s["q_r"]), jnp.asarray(s["qd"] + lam * z1), jnp.asarray(s["qdd_r"]))
    tau, sig, _ = law.control(
        p, w, terms_of(s), jnp.asarray(s["q"]), jnp.asarray(s["qd"]), ref, jnp.asarray(s["d_hat"])
    )
    np.testing.assert_allclose(sig, 0.0, atol=1e-14)
    want = s["M"] @ (s["qdd_r"] + lam * lam * z1 + s["w"]) + s["cqd"] + s["G"] - s["d_hat"]
    np.testing.assert_allclose(tau, want, rtol=1e-6, atol=1e-6)
    # the derivative of the signed root at σ = 0 is finite (1/√ε), not infinite
    g = jax.grad(lambda x: baselines.signed_sqrt(x))(0.0)
    assert np.isfinite(g) and g == pytest.approx(baselines.ST_EPS**-0.5)
    dtau = jax.jacfwd(
        lambda q: law.control(
            p,
            w,
            terms_of(s),
            q,
            jnp.asarray(s["qd"]),
            Reference(jnp.asarray(s["q"]), jnp.asarray(s["qd"]), jnp.asarray(s["qdd_r"])),
            jnp.asarray(s["d_hat"]),
        )[0]
    )(jnp.asarray(s["q"]))
    assert np.all(np.isfinite(dtau))


def test_eso_velocity_error_dynamics(state):
    """Exact model, constant d, frozen state: (ė2, ė3) = A (e2, e3), A = [[−β1, 1], [−β2, 0]], for
    e2 = ẑ2 − q̇, e3 = ẑ3 − M̂⁻¹ d, with q̈ from the forward dynamics under τ + d."""
    s, w = state, 37.0
    p = traced({"omega_o": w})
    d = np.array([5.0, -2.0, 0.7])
    tau = jnp.asarray(s["gains"][1])
    xi = (jnp.asarray(s["z2"]), jnp.asarray(s["z3"]))
    z2_rate, z3_rate = baselines.ESO_VELOCITY.rate(p, terms_of(s), xi, s["q"], s["qd"], tau)
    qdd = np.asarray(MODEL.forward_dynamics(P, jnp.asarray(s["q"]), jnp.asarray(s["qd"]), tau + d))
    e2, e3 = s["z2"] - s["qd"], s["z3"] - np.linalg.solve(s["M"], d)
    b1, b2 = 2 * w, w * w
    np.testing.assert_allclose(z2_rate - qdd, -b1 * e2 + e3, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(z3_rate, -b2 * e2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.linalg.eigvals(np.array([[-b1, 1.0], [-b2, 0.0]])), [-w, -w], rtol=1e-6)


# --- defaults -----------------------------------------------------------------------------------------


def test_pd_gravity_defaults():
    q0 = jnp.array([0.3, 0.4, -0.5])
    ctx = context(q0)
    B = np.diag(np.asarray(MODEL.mass_matrix(P, q0)))
    v = defaults(baselines.PD_GRAVITY, ctx=ctx)
    np.testing.assert_allclose(v["kp"], B * 10.0**2, rtol=1e-14)
    np.testing.assert_allclose(v["kd"], 2 * 1.0 * B * 10.0, rtol=1e-14)
    np.testing.assert_allclose(v["kd"] ** 2, 4 * B * v["kp"], rtol=1e-14)  # B z̈ + kd ż + kp z critically damped
    v = defaults(baselines.PD_GRAVITY, {"omega_c": 7.0, "zeta": 0.6}, ctx)
    np.testing.assert_allclose(v["kp"], B * 49.0, rtol=1e-14)
    np.testing.assert_allclose(v["kd"], 2 * 0.6 * B * 7.0, rtol=1e-14)


def test_computed_torque_defaults():
    v = defaults(baselines.COMPUTED_TORQUE)
    np.testing.assert_allclose(v["kp"], np.full(N, 100.0))
    np.testing.assert_allclose(v["kd"], np.full(N, 20.0))
    np.testing.assert_allclose(v["kd"] ** 2, 4 * v["kp"])  # critically damped
    v = defaults(baselines.COMPUTED_TORQUE, {"omega_c": 7.0, "zeta": 0.6})
    np.testing.assert_allclose(v["kp"], np.full(N, 49.0))
    np.testing.assert_allclose(v["kd"], np.full(N, 8.4))
    # the same sliding-phase rate as the SMC's defaults: c1 + k
    smc = {p.name: p.default for p in SMC.params}
    assert float(v["omega_c"]) == 7.0 and baselines.OMEGA_C == smc["c1"] + smc["k"]


def test_super_twisting_defaults():
    v = defaults(baselines.SUPER_TWISTING)
    smc = {p.name: p.default for p in SMC.params}
    np.testing.assert_allclose(v["lam"], smc["c1"] + smc["k"])  # σ is the SMC's s
    np.testing.assert_allclose(v["k1"], np.full(N, 1.5 * np.sqrt(100.0)))
    np.testing.assert_allclose(v["k2"], np.full(N, 1.1 * 100.0))
    v = defaults(baselines.SUPER_TWISTING, {"lipschitz": [4.0, 9.0, 25.0]})
    np.testing.assert_allclose(v["k1"], [3.0, 4.5, 7.5])
    np.testing.assert_allclose(v["k2"], [4.4, 9.9, 27.5])


def test_eso_defaults():
    v = defaults(baselines.ESO)
    ndo = {p.name: p.default for p in NDO.params}
    assert float(v["omega_o"]) == ndo["bandwidth"] == baselines.ESO_BANDWIDTH


# --- through the engine -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("law", "observer", "mode"),
    [
        ("pd_gravity", "ndo", "continuous"),
        ("computed_torque", "eso", "continuous"),
        ("super_twisting", "ndo", "continuous"),
        ("super_twisting", "eso", "sampled"),
        ("smc", "eso", "continuous"),
        ("smc", "eso_velocity", "sampled"),
    ],
)
def test_closed_loop_smoke(law, observer, mode):
    """1 s of the paper's scenario: finite, and tracking (errors of a few 1e-2 rad at most; a wrong sign
    diverges)."""
    from mmjax.core.rollout import rollout
    from mmjax.engine.spec import RunSpec, validate

    raw = {
        "controller": {"law": law},
        "observer": {"kind": observer},
        "simulation": {"horizon": 1.0, "transient": 0.5, "mode": mode, "control_period": 2},
    }
    spec = RunSpec.from_config(validate(raw))
    out = rollout(spec.system(), spec.scenario(), spec.params)
    rms = np.asarray(out.metrics["rms_z1"])
    assert rms.shape == (N,) and np.all(np.isfinite(rms))
    assert np.max(rms) < 0.1, rms
