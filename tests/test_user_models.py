"""User models: `lagrangian_model` from a dict or a plain dataclass of parameters, the checks of its metadata,
`register_model`, configs naming a user model, and the CLI's ``--plugin``.

1-DOF pendulums over 0.3 s keep the compiles cheap. Every model name starts with ``utest_`` and is popped from
the registry after its test, so other test modules see the built-in models only.
"""

import dataclasses
import math
import sys

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import spec_of

import mmjax
from mmjax import ConfigError, Model, validate
from mmjax.cli import main
from mmjax.core.models import CART2LINK, MODELS, get_model

M, L, G = 1.2, 0.5, 9.81  # kg, m, m/s²
SHORT = {"horizon": 0.3, "transient": 0.1}  # s
BUILTIN = ("cart2link", "cart2link_autodiff", "diffdrive2link", "diffdrive2link_autodiff")


def kinetic(p, q, qd):
    return 0.5 * p.m * p.l**2 * qd[0] ** 2


def potential(p, q):
    return -p.m * p.g * p.l * jnp.cos(q[0])


def pendulum(name, nominal=None, **metadata):
    """A point-mass pendulum (1 DOF): M = m l², G = m g l sin q, no Coriolis term."""
    nominal = {"m": M, "l": L, "g": G} if nominal is None else nominal
    return mmjax.lagrangian_model(name, 1, nominal, kinetic, potential, **metadata)


def point_mass(name, **metadata):
    """A point mass in a vertical plane (2 DOF): construction only, for the metadata checks."""
    return mmjax.lagrangian_model(
        name, 2, {"m": M, "g": G}, lambda p, q, qd: 0.5 * p.m * qd @ qd, lambda p, q: p.m * p.g * q[1], **metadata
    )


@dataclasses.dataclass
class PendulumParams:
    """Plain dataclass (not registered as a pytree by its author)."""

    m: float = M
    l: float = L
    g: float = G


@pytest.fixture
def registry():
    """register(model, replace=False) for one test; the names it registered (and `register.names`) are popped after."""
    names = []

    def register(model, replace=False):
        names.append(model.name)
        return mmjax.register_model(model, replace=replace)

    register.names = names
    yield register
    for name in names:
        MODELS.pop(name, None)
    assert all(name in MODELS for name in BUILTIN)


def assert_tracks(metrics, tol=0.03):
    """Finite metrics, status OK, and |z1| late in the run small against the 1 rad reference sine."""
    for k in ("rms_z1", "rms_z1_late", "max_z1_late", "peak_tau", "rms_tau", "rms_obs_error_late"):
        assert np.all(np.isfinite(metrics[k])), k
    assert np.all(metrics["status"] == 0)
    assert np.all(metrics["rms_z1_late"] < tol), metrics["rms_z1_late"]


# --------------------------------------------------------------------------- 1. parameters from a dict


def test_pendulum_from_dict_closed_form_and_simulation(registry):
    model = pendulum("utest_pend_dict")
    assert model.channels == ("q1",) and model.units == ("SI",) and model.torque_units == ("SI",)
    assert model.param_names() == ("m", "l", "g")
    p = model.nominal
    assert jax.tree_util.tree_leaves(p) == [M, L, G]  # every parameter is a traced leaf
    for angle in (0.0, 0.7, -2.3):
        q = jnp.array([angle])
        np.testing.assert_allclose(model.mass_matrix(p, q), [[M * L**2]], rtol=1e-14)
        np.testing.assert_allclose(model.gravity(p, q), [M * G * L * math.sin(angle)], rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(model.coriolis_force(p, q, jnp.array([1.3])), [0.0], atol=1e-14)

    registry(model)
    assert get_model("utest_pend_dict") is model
    res = mmjax.simulate({"model": {"name": model.name}, "simulation": SHORT}, write=False, figures=False)
    assert res.channels.names == ("q1",) and res.units("rms_z1_late") == "SI"
    assert_tracks(res.metrics["ndo"])


def test_config_params_of_a_user_model(registry):
    model = registry(pendulum("utest_pend_params"))
    base = spec_of({"model": {"name": model.name}})
    spec = spec_of({"model": {"name": model.name, "params": {"m": 2.0, "l": 0.25}}})
    assert (spec.nominal.m, spec.nominal.l, spec.nominal.g) == (2.0, 0.25, G)
    assert model.nominal.m == M  # the registered nominal is untouched
    # the overrides reach the dynamics the controller and observer use: L0 = bandwidth · M̂(q0)
    np.testing.assert_allclose(spec.model.mass_matrix(spec.nominal, jnp.zeros(1)), [[2.0 * 0.25**2]])
    np.testing.assert_allclose(spec.params["L0"] / base.params["L0"], 2.0 * 0.25**2 / (M * L**2), rtol=1e-12)
    with pytest.raises(ConfigError, match=r"model\.params\.mass: unknown parameter.*\['m', 'l', 'g'\]"):
        validate({"model": {"name": model.name, "params": {"mass": 2.0}}})
    with pytest.raises(ConfigError, match=r"model\.params\.l"):
        validate({"model": {"name": model.name, "params": {"l": -0.5}}})
    with pytest.raises(ConfigError, match=r"uncertainty\.params\.mass"):
        validate({"model": {"name": model.name}, "uncertainty": {"params": {"mass": {"rel": 0.1}}}})


# --------------------------------------------------------------------------- 2. a plain dataclass


def test_pendulum_from_plain_dataclass_is_traced(registry, tmp_path):
    nominal = PendulumParams()
    model = pendulum("utest_pend_dataclass", nominal)
    assert model.nominal is nominal and model.param_names() == ("m", "l", "g")
    assert jax.tree_util.tree_leaves(nominal) == [M, L, G]  # its fields became leaves
    pendulum("utest_pend_dataclass_2", PendulumParams(m=2.0))  # a second instance: the class is registered once

    q, qd = jnp.array([0.4]), jnp.array([1.5])
    dE_dm = jax.grad(lambda m: model.energy(dataclasses.replace(nominal, m=m), q, qd))(M)
    np.testing.assert_allclose(dE_dm, 0.5 * L**2 * 1.5**2 - G * L * math.cos(0.4), rtol=1e-12)
    grads = jax.grad(model.energy)(nominal, q, qd)  # the gradient is a PendulumParams too
    assert isinstance(grads, PendulumParams)
    assert all(np.isfinite(x) for x in jax.tree_util.tree_leaves(grads))
    np.testing.assert_allclose(grads.l, M * L * 1.5**2 - M * G * math.cos(0.4), rtol=1e-12)
    batch = PendulumParams(m=jnp.array([1.0, 2.0]), l=jnp.array([0.5, 1.0]), g=jnp.array([G, G]))
    np.testing.assert_allclose(jax.vmap(model.mass_matrix, in_axes=(0, None))(batch, q)[:, 0, 0], [0.25, 2.0])

    # Monte Carlo over its parameters: vmapped draws go through dataclasses.replace on the plain dataclass
    registry(model)
    cfg = {
        "model": {"name": model.name},
        "simulation": SHORT,
        "uncertainty": {"params": {"m": {"rel": 0.2}}},
        "mc": {"samples": 8, "chunk_size": 8, "observers": ["ndo"], "failure": "rms_total_late > 0.03"},
    }
    mc = mmjax.monte_carlo(cfg, out=tmp_path, report=False, progress=False)
    masses = np.asarray(mc.draws["param_m"])
    assert masses.shape == (8,) and np.all(np.abs(masses / M - 1) <= 0.2 + 1e-12) and np.ptp(masses) > 0
    assert (mc.failure["ndo"].n, mc.failure["ndo"].k) == (8, 0)
    assert_tracks(mc.metrics["ndo"])


# --------------------------------------------------------------------------- 3. metadata and registry checks


@pytest.mark.parametrize(
    "metadata, message",
    [
        ({"channels": ("x",)}, r"Model\.channels must be 2 non-empty strings"),
        ({"channels": ("x", "y", "z")}, r"Model\.channels must be 2 non-empty strings"),
        ({"channels": "xy"}, r"Model\.channels must be a tuple"),  # a string is not two names
        ({"channels": ("x", "x")}, r"Model\.channels must be distinct"),
        ({"units": ("m",)}, r"Model\.units must be 2"),
        ({"units": ("m", "")}, r"Model\.units must be 2 non-empty strings"),
        ({"torque_units": ("N", "N", "N")}, r"Model\.torque_units must be 2"),
        ({"n_pose": -1}, r"Model\.n_pose must be an integer >= 0"),
        ({"n_pose": 2, "pose_names": ("x",)}, r"Model\.pose_names must be 2"),
        ({"initial_pose": (0.0,)}, r"Model\.initial_pose must be n_pose = 0 numbers"),
        ({"with_payload": 3.0}, r"Model\.with_payload must be a function or None"),
    ],
)
def test_metadata_that_does_not_fit_is_refused(metadata, message):
    with pytest.raises(ValueError, match=r"model utest_bad: " + message):
        point_mass("utest_bad", **metadata)
    assert "utest_bad" not in MODELS


def test_metadata_defaults_fit_n():
    model = point_mass("utest_defaults", n_pose=2)
    assert model.channels == ("q1", "q2") and model.units == ("SI", "SI") and model.torque_units == ("SI", "SI")
    assert model.pose_names == ("pose1", "pose2") and model.initial_pose == (0.0, 0.0)
    named = point_mass("utest_named", channels=["x", "z"], units=("m", "m"))  # any sequence, stored as a tuple
    assert named.channels == ("x", "z") and named.units == ("m", "m") and named.torque_units == ("SI", "SI")


@pytest.mark.parametrize(
    "nominal, message",
    [
        ([M, L, G], r"Model\.nominal must be a non-empty dict of numbers or a dataclass instance, got \[1\.2"),
        ((M, L, G), r"Model\.nominal must be a non-empty dict"),
        ({}, r"Model\.nominal must be a non-empty dict"),
        (PendulumParams, r"Model\.nominal must be .* got the class PendulumParams \(pass an instance\)"),
        ({"m": "heavy", "l": L, "g": G}, r"Model\.nominal: parameter 'm' must be a number, got 'heavy'"),
        ({"m": True, "l": L, "g": G}, r"Model\.nominal: parameter 'm' must be a number"),
        ({"m": [M], "l": L, "g": G}, r"Model\.nominal: parameter 'm' must be a number"),
        ({"m": M, "lambda": L, "g": G}, r"Model\.nominal: parameter names must be identifiers, got 'lambda'"),
        ({"m": M, "l-1": L, "g": G}, r"Model\.nominal: parameter names must be identifiers, got 'l-1'"),
    ],
)
def test_nominal_that_is_not_parameters_is_refused(nominal, message):
    with pytest.raises(ValueError, match=r"model utest_bad: " + message):
        pendulum("utest_bad", nominal)


def test_model_fields_are_checked_directly():
    ok = dict(
        name="utest_direct",
        n=1,
        nominal={"m": M},
        mass_matrix=lambda p, q: p.m * jnp.eye(1),
        coriolis_force=lambda p, q, qd: jnp.zeros(1),
        gravity=lambda p, q: jnp.zeros(1),
    )
    model = Model(**ok)  # a dict nominal is made a parameter pytree by Model itself
    assert model.param_names() == ("m",) and model.nominal.m == M and model.n == 1
    assert Model(**{**ok, "n": np.int64(1)}).n == 1 and type(Model(**{**ok, "n": np.int64(1)}).n) is int
    for change, message in [
        ({"name": ""}, r"Model\.name: expected a non-empty string"),
        ({"n": 0}, r"Model\.n must be an integer >= 1, got 0"),
        ({"n": True}, r"Model\.n must be an integer >= 1, got True"),
        ({"n": 1.0}, r"Model\.n must be an integer >= 1, got 1\.0"),
        ({"nominal": 1.0}, r"Model\.nominal must be a non-empty dict"),
        ({"mass_matrix": None}, r"Model\.mass_matrix must be a function, got None"),
        ({"gravity": "G"}, r"Model\.gravity must be a function"),
    ]:
        with pytest.raises(ValueError, match=message):
            Model(**{**ok, **change})


def test_register_model_refuses_a_taken_name(registry):
    first = registry(pendulum("utest_pend_reg"))
    assert registry(first) is first  # the same model again is fine
    other = pendulum("utest_pend_reg", {"m": 2.0, "l": L, "g": G})
    assert other != first and hash(other) != hash(first)  # identity: a different model never shares a compile
    with pytest.raises(ValueError, match=r"'utest_pend_reg' is already registered.*replace=True"):
        mmjax.register_model(other)
    assert get_model("utest_pend_reg") is first
    with pytest.raises(ValueError, match=r"'cart2link' is already registered"):
        mmjax.register_model(pendulum("cart2link"))  # a built-in is protected too
    assert get_model("cart2link") is CART2LINK
    with pytest.raises(ValueError, match="expected a mmjax Model"):
        mmjax.register_model("utest_pend_reg")

    before = spec_of({"model": {"name": "utest_pend_reg"}})
    assert registry(other, replace=True) is other
    assert get_model("utest_pend_reg") is other
    after = spec_of({"model": {"name": "utest_pend_reg"}})
    assert after.model is other and after.nominal.m == 2.0
    assert before.system() != after.system()  # the jit static structure tells the two models apart


# --------------------------------------------------------------------------- 4. the CLI's --plugin

PLUGIN = '''"""A plugin module: registers a pendulum when imported."""
import jax.numpy as jnp

import mmjax

mmjax.register_model(mmjax.lagrangian_model(
    "utest_plugin_pend", 1, {"m": 1.0, "l": 0.5, "g": 9.81},
    kinetic_energy=lambda p, q, qd: 0.5 * p.m * p.l**2 * qd[0] ** 2,
    potential_energy=lambda p, q: -p.m * p.g * p.l * jnp.cos(q[0]),
    channels=("theta",), units=("rad",), torque_units=("N m",),
))
'''


@pytest.fixture
def plugin_dir(tmp_path, monkeypatch):
    """tmp_path on sys.path; the modules a test imports from there are forgotten afterwards."""
    monkeypatch.syspath_prepend(str(tmp_path))
    before = set(sys.modules)
    yield tmp_path
    for name in set(sys.modules) - before:
        if name.startswith("utest_"):
            del sys.modules[name]


def test_cli_plugin_registers_a_model(plugin_dir, capsys, registry):
    (plugin_dir / "utest_plugin_models.py").write_text(PLUGIN)
    registry.names.append("utest_plugin_pend")
    assert "utest_plugin_pend" not in MODELS
    out = plugin_dir / "out"
    argv = [
        "--plugin",
        "utest_plugin_models",
        "simulate",
        "--set",
        "model=utest_plugin_pend",
        "--set",
        "simulation.horizon=0.3",
        "--set",
        "simulation.transient=0.1",
        "--out",
        str(out),
    ]
    rc = main(argv)
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert get_model("utest_plugin_pend").channels == ("theta",)
    with h5py.File(out / "simulate.h5", "r") as f:
        assert [str(c) for c in f.attrs["channels"]] == ["theta"]
        assert [str(u) for u in f.attrs["channel_units"]] == ["rad"]
    res = mmjax.load(out / "simulate.h5")
    assert res.config.model.name == "utest_plugin_pend" and res.units("rms_z1_late") == "rad"
    assert_tracks(res.metrics["ndo"])


def test_cli_plugin_errors_are_one_line(plugin_dir, capsys, registry):
    assert main(["--plugin", "no_such_module_xyz", "simulate"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no_such_module_xyz" in err and "Traceback" not in err, err

    # a plugin that registers over a built-in is refused the same way, and the built-in stays
    (plugin_dir / "utest_plugin_clash.py").write_text(PLUGIN.replace('"utest_plugin_pend"', '"cart2link"'))
    assert main(["--plugin", "utest_plugin_clash", "simulate"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'cart2link' is already registered" in err, err
    assert get_model("cart2link") is CART2LINK


# --------------------------------------------------------------------------- 5. named before it is registered


def test_model_named_before_it_is_registered(registry):
    raw = {"model": {"name": "utest_pend_late"}, "simulation": SHORT}
    with pytest.raises(ConfigError, match=r"model\.name: 'utest_pend_late' is not allowed; allowed: \[") as e:
        mmjax.simulate(raw, write=False, figures=False)
    assert all(name in str(e.value) for name in BUILTIN)
    registry(pendulum("utest_pend_late"))
    assert validate(raw)["model"]["name"] == "utest_pend_late"
    with pytest.raises(ConfigError, match=r"'utest_nope' is not allowed; allowed: \[.*'utest_pend_late'"):
        validate({"model": {"name": "utest_nope"}})  # a registered model is listed among the allowed ones
    MODELS.pop("utest_pend_late")  # unregistered: refused again
    with pytest.raises(ConfigError, match=r"model\.name: 'utest_pend_late' is not allowed"):
        validate(raw)
