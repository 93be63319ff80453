"""STL requirements (`mmjax.domain.stl`) and their online monitor (`mmjax.core.monitor`).

Checked against RTAMT (an independent STL monitor) and a brute-force NumPy evaluation of the semantics on
random signals, against hand-computed values per operator, and inside real rollouts against the offline
evaluation of their recorded (record_every = 1) trajectories.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

try:
    import rtamt
except ImportError:  # RTAMT's antlr4 runtime imports typing.io, which Python 3.13 removed
    rtamt = None
from conftest import spec_of

from mmjax.core.monitor import make_monitor, memory, online
from mmjax.core.rollout import rollout
from mmjax.core.svec import SVec
from mmjax.domain.stl import Always, And, Eventually, Not, Or, Predicate, Until, parse_requirement

CH = ["a", "b"]


# ----------------------------------------------------------------------------- an offline reference
def offline(f, sig, dt):
    """Brute-force robustness at every sample t (N,) of formula f on recorded signals (name -> (N,) or (N, n))."""
    if isinstance(f, Predicate):
        x = np.asarray(sig[f.signal], float)
        x = x[:, None] if x.ndim == 1 else (x[:, [f.channel]] if f.channel is not None else x)
        x = np.abs(x) if f.absolute else x
        return (f.threshold - x if f.op in ("<", "<=") else x - f.threshold).min(axis=1)
    if isinstance(f, Not):
        return -offline(f.child, sig, dt)
    if isinstance(f, (And, Or)):
        return (np.min if isinstance(f, And) else np.max)([offline(c, sig, dt) for c in f.children], axis=0)
    a, b = round(f.a / dt), round(f.b / dt)
    if isinstance(f, (Always, Eventually)):
        c = offline(f.child, sig, dt)
        red, empty = (np.min, np.inf) if isinstance(f, Always) else (np.max, -np.inf)
        return np.array([red(c[t + a : t + b + 1], initial=empty) for t in range(len(c))])
    left, right = offline(f.left, sig, dt), offline(f.right, sig, dt)
    n = len(left)
    return np.array(
        [
            max(
                (min(right[u], np.min(left[t:u], initial=np.inf)) for u in range(t + a, min(t + b, n - 1) + 1)),
                default=-np.inf,
            )
            for t in range(n)
        ]
    )


def rtamt_robustness(f, sig, n_channels):
    """ρ(f, 0) by RTAMT's discrete-time offline monitor (time in steps; a channel-less predicate: the `and` over
    the channels)."""

    def go(f):
        if isinstance(f, Predicate):
            if np.ndim(sig[f.signal]) == 1:
                names = [f.signal]
            else:
                names = [f"{f.signal}_{k}" for k in ([f.channel] if f.channel is not None else range(n_channels))]
            terms = [f"abs({v})" if f.absolute else v for v in names]
            return "(" + " and ".join(f"({v} {f.op} {f.threshold!r})" for v in terms) + ")"
        if isinstance(f, Not):
            return f"(not {go(f.child)})"
        if isinstance(f, (And, Or)):
            return "(" + (" and " if isinstance(f, And) else " or ").join(go(c) for c in f.children) + ")"
        a, b = round(f.a / DT), round(f.b / DT)
        if isinstance(f, Until):
            return f"({go(f.left)} until[{a},{b}] {go(f.right)})"
        return f"({'always' if isinstance(f, Always) else 'eventually'}[{a},{b}] {go(f.child)})"

    spec = rtamt.StlDiscreteTimeSpecification()
    data = {}
    for name, x in sig.items():
        x = np.asarray(x, float)
        cols = {name: x} if x.ndim == 1 else {f"{name}_{k}": x[:, k] for k in range(x.shape[1])}
        for v, col in cols.items():
            spec.declare_var(v, "float")
            data[v] = [float(c) for c in col]
    spec.spec = go(f)
    spec.parse()
    data["time"] = list(range(len(next(iter(data.values())))))
    return float(spec.evaluate(data)[0][1])


DT, N = 0.1, 40
RNG = np.random.default_rng(35)
SIG = {"z1": RNG.normal(size=(N, 2)), "tau": RNG.normal(size=(N, 2)), "base_error": RNG.random(N)}

FORMULAS = [
    "z1[0] < 0.5",
    "abs(tau[b]) >= 0.2",
    "not z1[1] > 0",
    "z1[0] < 1 and tau[1] > -1",
    "z1[0] > 1 or base_error <= 0.4",
    "z1[0] > 0 -> tau[0] > 0",
    "G[0.3,1.2](z1[1] > -1)",
    "F[0,2](abs(z1[0]) < 0.3)",
    "z1[0] > 0 U[0.2,1] tau[1] > 0.5",
    "G[1,1](z1[0] < 0)",
    "G[0,2](abs(z1) < 2)",
    "G[0,1](F[0.2,0.7](z1[0] > 0.2))",
    "F[0,1](G[0,1](z1 < 1) and tau[0] > 0)",
    "not G[0,0.5](z1[1] > -1) or base_error < 0.3",
    "G[0,1](z1[0] > -0.5 U[0,0.4] tau[0] > 0)",
    "(z1[0] > -1 -> F[0,0.3](tau[1] < 0)) and G[0.1,0.1](z1[1] < 0)",
    "F[0,1](G[0,0.2](z1[0] > -1) U[0.1,0.5] F[0,0.3](tau[0] > 0.5))",
    "G[0,1.5](F[0,0.4](z1[a] > 0) or G[0.2,0.6](not tau[0] < -0.5))",
]


def monitored(text, sig=SIG, temperature=0.0):
    """ρ(requirement, 0) by the online monitor scanned over the signals (jitted), and the monitor."""
    m = make_monitor(text, DT, len(sig["z1"]), CH, True, temperature)
    on = online(m, jnp.float64)

    def run(sig):
        def body(s, x):
            i, z, tau, be = x
            return on.update(s, i, {"z1": SVec.of(z), "tau": SVec.of(tau), "base_error": be}), None

        idx = jnp.arange(len(sig["z1"]), dtype=jnp.int32)
        s, _ = jax.lax.scan(body, on.init(), (idx, sig["z1"], sig["tau"], sig["base_error"]))
        return on.result(s)

    return run, m


@pytest.mark.parametrize("text", FORMULAS)
def test_robustness_equals_rtamt_and_brute_force(text):
    f = parse_requirement(text, CH).formula
    run, _ = monitored(text)
    value = float(jax.jit(run)(SIG))
    assert value == pytest.approx(offline(f, SIG, DT)[0], abs=1e-12)
    if rtamt is None:
        pytest.skip("RTAMT does not import on this Python (its antlr4 runtime needs typing.io, gone in 3.13)")
    assert value == pytest.approx(rtamt_robustness(f, SIG, 2), abs=1e-12)


def test_hand_computed_cases():
    """Each operator on a signal small enough to do by hand (dt = 0.1 s, z1[0] = x below)."""
    x = np.array([0.0, 1.0, 3.0, 2.0, -1.0, 0.5, 0.0, 0.0])
    y = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 2.0, 0.0, 0.0])
    sig = {"z1": np.stack([x, -x], 1), "tau": np.stack([y, y], 1), "base_error": np.zeros(8)}
    cases = {
        "z1[0] < 0.5": 0.5,  # 0.5 − x(0)
        "z1 < 0.5": 0.5,  # every channel: min(0.5 − 0, 0.5 + 0)
        "G[0.1,0.3](z1[0] > 0)": 1.0,  # min x(1..3) = 1
        "F[0.1,0.4](z1[0] > 0)": 3.0,  # max x(1..4) = 3
        "G[0.1,0.4](abs(z1[1]) < 2.5)": -0.5,  # 2.5 − max |x(1..4)|
        "not F[0,0.7](z1[0] > 2)": -1.0,  # −(3 − 2)
        "z1[0] > -2 U[0.2,0.5] tau[0] > 0.5": 1.0,  # t' = 3: min(0.5, 2), t' = 5: min(2 − 0.5, min x(0..4) + 2 = 1)
        "z1[0] > 0.5 U[0,0.5] tau[0] > 0.5": -0.5,  # t' = 0: −0.5; t' = 3, 5: x(0) − 0.5 = −0.5
        "G[0,0.3](F[0,0.1](z1[0] > 1))": 0.0,  # F at 0..3: max(x(t), x(t + 1)) − 1 = 0, 2, 2, 1
        "z1[0] > -1 -> G[0.4,0.4](z1[0] > 0)": -1.0,  # max(−(0 + 1), x(4) = −1)
    }
    for text, want in cases.items():
        run, _ = monitored(text, sig)
        assert float(run(sig)) == pytest.approx(want, abs=1e-12), text


def test_memory_and_refusals():
    """Per-sample floats: none past O(1) at fixed times, 2W + 1 per sliding window, 2(b + 1) per nested until."""
    assert memory(make_monitor("G[1,10](abs(z1[theta2]) < 1e-3)", 1e-3, 20_000, ["theta1", "theta2"])) == 1
    assert memory(make_monitor("G[0,1](F[0.2,0.7](z1[0] > 0.2))", DT, N)) == 2 * 6 + 1 + 1
    assert memory(make_monitor("G[0,1](z1[0] > 0 U[0,0.4] z1[1] > 0)", DT, N)) == 2 * 5 + 1
    assert memory(make_monitor("G[0,1](z1[0] > 0)", DT, N, temperature=1e-3)) == 2  # exact and smooth
    assert memory(make_monitor("F[0,1](z1[0] > 0 and G[0,0.2](z1[1] > 0))", DT, N)) == 2 * 3 + 1 + 2 + 1
    with pytest.raises(ValueError, match=r"reach t = 4 s, past the last sample at 3\.9 s"):
        make_monitor("G[0,2](F[0,2](z1[0] > 0))", DT, N)
    with pytest.raises(ValueError, match=r"bound 0\.05 s is not a multiple of the step dt = 0\.1 s"):
        make_monitor("G[0,0.05](z1[0] > 0)", DT, N)
    with pytest.raises(ValueError, match=r"channel names need the model's channels"):
        make_monitor("z1[theta2] > 0", DT, N)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("G(z1 < 1)", r"expected '\[a,b\]' after 'G' at column 2, got '\(': an unbounded operator cannot be decided"),
        ("F[2,1](z1 < 1)", r"window \[2,1\] of 'F' at column 1: expected 0 ≤ a ≤ b"),
        ("G[0,inf](z1 < 1)", r"unbounded"),
        ("z1[c] < 1", r"expected a channel: a, b or 0\.\.1 at column 4, got 'c'"),
        ("z1[2] < 1", r"expected a channel: a, b or 0\.\.1 at column 4, got '2'"),
        ("z1 <", r"expected a number \(the threshold\) at column 5, got the end"),
        ("z2 < 1", r"expected a signal: one of q, qd, z1, .* at column 1, got 'z2'"),
        ("(z1 < 1", r"expected '\)' \(for the '\(' at column 1\) at column 8, got the end"),
        ("z1 < 1 and", r"expected a signal .* at column 11, got the end"),
        ("z1 = 1", r"expected a comparison \(< <= > >=\) after 'z1' at column 4, got '='"),
        ("base_error < 1", r"'base_error' at column 1 needs a model with a pose"),
        ("z1 < 1 z1 < 2", r"expected 'and', 'or', '->', 'U\[a,b\]' or the end at column 8, got 'z1'"),
        ("z1 < 1 $", r"unexpected character '\$' at column 8"),
        ("", r"expected a formula at column 1, got the end"),
    ],
)
def test_parser_errors_name_the_column(text, message):
    with pytest.raises(ValueError, match=message):
        parse_requirement(text, CH, has_pose=False)


def test_parse_round_trip():
    r = parse_requirement("G[1,10](abs(z1[theta2]) < 1e-3) and F[0,2](G[0,1](base_error < 0.05))", ["theta1", "theta2"])
    assert r.formula == And(
        (
            Always(1.0, 10.0, Predicate("z1", "<", 1e-3, 1, True)),
            Eventually(0.0, 2.0, Always(0.0, 1.0, Predicate("base_error", "<", 0.05))),
        )
    )
    assert r.horizon == 10.0 and r.signals == ("base_error", "z1")
    assert parse_requirement(r.formula.text).formula == r.formula  # the canonical text parses back
    # precedence: not / G / F bind tighter than U, U tighter than and, and than or, or than ->
    f = parse_requirement("not q[0] > 0 U[0,1] qd[0] > 0 and s[0] < 1 or tau[0] < 0 -> d_hat[0] > 0").formula
    assert isinstance(f, Or) and isinstance(f.children[0], Not)
    inner = f.children[0].child
    assert isinstance(inner, Or) and isinstance(inner.children[0], And)
    assert isinstance(inner.children[0].children[0], Until) and isinstance(inner.children[0].children[0].left, Not)


def test_smooth_derivatives_exact_values():
    """temperature > 0: the value stays exact; the derivative is the smooth (log-sum-exp) one, finite, and close
    to the exact sub-gradient when the minimum is well separated."""
    text = "G[0,1](F[0,0.3](z1[0] > 0.2)) and z1[1] < 3"
    exact, _ = monitored(text)
    smooth, _ = monitored(text, temperature=1e-3)
    assert float(smooth(SIG)) == float(exact(SIG))
    g_exact = jax.jit(jax.grad(lambda z: exact({**SIG, "z1": z})))(jnp.asarray(SIG["z1"]))
    g_smooth = jax.jit(jax.grad(lambda z: smooth({**SIG, "z1": z})))(jnp.asarray(SIG["z1"]))
    assert np.all(np.isfinite(g_smooth)) and float(jnp.sum(g_smooth)) == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(g_smooth, g_exact, atol=1e-6)
    soft, _ = monitored(text, temperature=10.0)
    g_soft = jax.jit(jax.grad(lambda z: soft({**SIG, "z1": z})))(jnp.asarray(SIG["z1"]))
    assert np.count_nonzero(np.abs(np.asarray(g_soft)) > 1e-6) > 1  # a warm soft-min spreads the derivative


# ----------------------------------------------------------------------------- inside real rollouts
REQ = "G[0.3,0.9](abs(z1[theta2]) < 0.05) and F[0,0.3](G[0,0.05](abs(qd) < 5)) or not (tau[0] > 0 U[0,0.2] s[1] < 0)"


@pytest.mark.parametrize(
    ("raw", "text"),
    [
        ({"simulation": {"horizon": 1.0, "transient": 0.5}}, REQ),
        (
            {
                "model": {"name": "diffdrive2link"},
                "reference": {"kind": "path"},
                "simulation": {"horizon": 0.5, "transient": 0.25, "mode": "sampled", "control_period": 2},
            },
            "F[0,0.2](G[0,0.1](base_error < 0.05)) and G[0,0.3](abs(tau_cmd) < 500 and d_hat[0] > -1e3)"
            " and (abs(s[theta1]) < 1) U[0,0.3] (abs(obs_error[theta1]) < 10)",
        ),
    ],
)
def test_online_monitor_equals_offline_on_the_recorded_trajectory(raw, text):
    spec = spec_of(raw)
    system = spec.system()
    model = system.model
    m = make_monitor(text, system.dt, system.n_steps, model.channels, bool(model.n_pose))
    watched = jax.jit(lambda s, g: rollout(system.__class__(**{**system.__dict__, "monitor": m}), s, g, 1))
    out = watched(spec.scenario(), spec.params)
    tr = {k: np.asarray(v) for k, v in out.trajectory.items()}
    sig = {k: tr[k] for k in ("q", "qd", "tau", "tau_cmd", "d_hat", "s")}
    sig["z1"] = tr["q"] - tr["q_d"]
    sig["obs_error"] = tr["d_lumped"] - tr["d_hat"]
    if model.n_pose:
        sig["base_error"] = np.hypot(*(tr["pose"][:, :2] - tr["pose_d"][:, :2]).T)
    want = offline(parse_requirement(text, model.channels).formula, sig, system.dt)[0]
    assert float(out.metrics["robustness"]) == pytest.approx(want, rel=1e-12, abs=1e-15)
    if model.n_pose:
        return
    plain = jax.jit(lambda s, g: rollout(system, s, g, 1))(spec.scenario(), spec.params)
    assert "robustness" not in plain.metrics
    for k, v in plain.metrics.items():  # the monitor changes nothing else
        np.testing.assert_array_equal(np.asarray(out.metrics[k]), np.asarray(v))


# ----------------------------------------------------------------------------- the config
def test_config_requirement_validated_at_load():
    from mmjax import validate
    from mmjax.config import ConfigError

    short = {"simulation": {"horizon": 1.0, "transient": 0.5}}
    cfg = validate({**short, "mc": {"requirement": "G[0.5,0.9](abs(z1[theta2]) < 1e-3)"}})
    assert cfg["mc"]["failure"] == "robustness < 0"  # the requirement is the failure spec ...
    given = {"requirement": "G[0,0.5](z1 < 1)", "failure": "robustness < 0.002 or peak_tau[theta1] > 60"}
    assert validate({**short, "mc": given})["mc"]["failure"] == given["failure"]  # ... unless one is given
    assert validate(short)["mc"]["requirement"] == ""
    refused = [
        ({"requirement": "G[0,1](z1[elbow] < 1)"}, r"mc\.requirement: .*expected a channel: x, theta1, theta2"),
        ({"requirement": "F[0,1](base_error < 1)"}, r"mc\.requirement: .*'base_error' at column 8 needs a model"),
        ({"requirement": "G[0.5,1](z1 < 1)"}, r"mc\.requirement: .*past the last sample at 0\.999 s"),
        ({"failure": "robustness < 0"}, r"mc\.failure: 'robustness' is the robustness of mc\.requirement"),
    ]
    for mc, message in refused:
        with pytest.raises(ConfigError, match=message):
            validate({**short, "mc": mc})
    with pytest.raises(ConfigError, match=r"worst\.horizon: .*past the last sample at 0\.499 s"):
        validate(
            {
                **short,
                "mc": {"requirement": "G[0,0.6](z1 < 1)"},
                "uncertainty": {"payload": [0, 1]},
                "worst": {"horizon": 0.5, "transient": 0.2},
            }
        )


def test_program_cache_keys_tell_requirements_apart():
    """The compiled Monte Carlo, sweep and rare-event chunks compute the robustness of mc.requirement inside
    them, so their program-cache keys must differ between requirements (once they did not: a run with a new
    requirement loaded the program of the last one and reported its robustness)."""
    from mmjax import RunSpec, validate
    from mmjax.engine.compiled import structure_key
    from mmjax.engine.programs import fingerprint

    def key(requirement):
        sim = {"horizon": 1.0, "transient": 0.5}
        cfg = {"model": {"name": "diffdrive2link"}, "simulation": sim, "mc": {"requirement": requirement}}
        return fingerprint(structure_key(RunSpec.from_config(validate(cfg)), "ndo"))

    keys = [key(r) for r in ("G[0,0.9](abs(tau[theta1]) < 22)", "F[0,0.5](G[0,0.4](base_error < 0.05))", "")]
    assert len(set(keys)) == 3
