"""Robots from descriptions (`mmjax.robot`, ``[model] description``): the CRBA/RNEA dynamics against MuJoCo's
C engine (`mj_fullM`, ``qfrc_bias``) and Pinocchio, finite differences and invariants; cart2link and
diffdrive2link written as MJCF against the built-in models; the config keys, the limits; every bad input.

The package's own robot (``mmjax/robots/arm3.urdf``: a wheeled base, a 3-joint arm, a rotated inertial
frame, meshes that are not shipped) is the test robot; the Panda, UR5 and TIAGo run where the
``robots`` extra (example-robot-data) is installed.
"""

import dataclasses
import functools
import glob
import os
import sysconfig
import textwrap
from importlib import resources

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mmjax
from mmjax import ConfigError
from mmjax.core.models import CART2LINK, DIFFDRIVE2LINK, DescriptionError, coriolis_matrix, robot_info

mujoco = pytest.importorskip("mujoco")
from mmjax.core.models.description import prepared_spec  # noqa: E402

ARM = str(resources.files("mmjax") / "robots" / "arm3.urdf")
DATA = os.path.join(os.path.dirname(__file__), "data", "robots")
ARM_JOINTS = ["shoulder_yaw", "shoulder_pitch", "elbow"]
STATES = 200
# SMC + NDO alone (the tests compare it; SMC without the observer would be one compile more per run)
SHORT = {"simulation": {"horizon": 0.5, "transient": 0.2}, "output": {"compare_without_observer": False}}


def _erd(rel):
    """A file of example-robot-data (the robots extra), or skip."""
    roots = glob.glob(os.path.join(sysconfig.get_paths()["purelib"], "cmeel.prefix", "share", "example-robot-data"))
    path = os.path.join(roots[0], "robots", rel) if roots else ""
    if not os.path.isfile(path):
        pytest.skip("example-robot-data (pip install mmjax[robots]) is not installed")
    return path


def mujoco_reference(path, model, base="fixed", repair_inertia=False):
    """(M, bias) of MuJoCo's C engine at (q, q̇) for `model`'s coordinates; a planar base gets MuJoCo joints
    slide x, slide y, hinge z on the root (world-aligned rates, as mmjax's)."""
    spec = prepared_spec(path, repair_inertia)[0]
    if base == "planar":
        root = spec.worldbody.first_body()
        for axis, kind in (
            ([1, 0, 0], mujoco.mjtJoint.mjJNT_SLIDE),
            ([0, 1, 0], mujoco.mjtJoint.mjJNT_SLIDE),
            ([0, 0, 1], mujoco.mjtJoint.mjJNT_HINGE),
        ):
            root.add_joint(name=f"base_{'xyz'[axis.index(1)]}", type=kind, axis=axis)
    m = mujoco.MjSpec.compile(spec)
    d = mujoco.MjData(m)
    names = ["base_x", "base_y", "base_z"] if base == "planar" else []
    names += [model.channels[i] for i in range(len(names), model.n)]
    qadr = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, nm)] for nm in names]
    vadr = [m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, nm)] for nm in names]
    locked = dict(robot_info(model).locked)

    def at(q, qd):
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        for nm, v in locked.items():
            d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, nm)]] = v
        d.qpos[qadr], d.qvel[vadr] = q, qd
        mujoco.mj_forward(m, d)
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        return full[np.ix_(vadr, vadr)], d.qfrc_bias[vadr].copy()

    return at


@functools.cache
def batched_terms(model):
    """jit(vmap(model.terms)), once per model (the compiled program shared by the tests)."""
    return jax.jit(jax.vmap(model.terms, in_axes=(None, 0, 0)))


def states(n, count=STATES, seed=0, scale=1.5):
    rng = np.random.default_rng(seed)
    return rng.uniform(-scale, scale, (count, n)), rng.uniform(-scale, scale, (count, n))


def assert_matches_mujoco(path, model, base="fixed", repair_inertia=False, tol=1e-10):
    q, qd = states(model.n)
    M, h, G = batched_terms(model)(model.nominal, jnp.asarray(q), jnp.asarray(qd))
    ref = mujoco_reference(path, model, base, repair_inertia)
    for i in range(len(q)):
        Mr, br = ref(q[i], qd[i])
        np.testing.assert_allclose(M[i], Mr, rtol=0, atol=tol * np.max(np.abs(Mr)))
        np.testing.assert_allclose(h[i] + G[i], br, rtol=0, atol=tol * np.max(np.abs(br)))


@pytest.fixture(scope="module")
def arm():
    return mmjax.robot(ARM, joints=ARM_JOINTS, payload_body="hand")


@pytest.fixture(scope="module")
def arm_planar():
    return mmjax.robot(ARM, base="planar", joints=ARM_JOINTS, payload_body="hand")


# --------------------------------------------------------------------------- 1. dynamics against MuJoCo


def test_arm_fixed_and_planar_match_mujoco(arm, arm_planar):
    assert arm.channels == tuple(ARM_JOINTS) and arm.units == ("rad",) * 3
    assert arm_planar.channels == ("base_x", "base_y", "base_yaw", *ARM_JOINTS)
    assert arm_planar.torque_units == ("N", "N", "N m", "N m", "N m", "N m")
    assert arm.angles == (0, 1, 2) and arm_planar.angles == (2, 3, 4, 5)
    assert_matches_mujoco(ARM, arm)
    assert_matches_mujoco(ARM, arm_planar, base="planar")


@pytest.mark.parametrize(
    "rel, base, joints, repair",
    [
        ("panda_description/urdf/panda.urdf", "fixed", [f"panda_joint{i}" for i in range(1, 8)], False),
        ("ur_description/urdf/ur5_robot.urdf", "fixed", None, False),
        (
            "tiago_description/robots/tiago.urdf",
            "planar",
            ["torso_lift_joint"] + [f"arm_{i}_joint" for i in range(1, 8)],
            True,
        ),
    ],
)
def test_real_robots_match_mujoco(rel, base, joints, repair):
    path = _erd(rel)
    model = mmjax.robot(path, base=base, joints=joints, repair_inertia=repair)
    assert_matches_mujoco(path, model, base, repair)


def test_panda_matches_pinocchio():
    """An independent parser and engine: Pinocchio's URDF reader, crba and nonLinearEffects."""
    pin = pytest.importorskip("pinocchio")
    path = _erd("panda_description/urdf/panda.urdf")
    model = mmjax.robot(path, joints=[f"panda_joint{i}" for i in range(1, 8)])
    pm = pin.buildModelFromUrdf(path)
    pd = pm.createData()
    idx = [pm.joints[pm.getJointId(f"panda_joint{i}")].idx_q for i in range(1, 8)]
    q, qd = states(7, count=50)
    M, h, G = batched_terms(model)(model.nominal, jnp.asarray(q), jnp.asarray(qd))
    for i in range(len(q)):
        qf, vf = np.zeros(pm.nq), np.zeros(pm.nv)
        qf[idx], vf[idx] = q[i], qd[i]
        Mp = pin.crba(pm, pd, qf)
        Mp = np.triu(Mp) + np.triu(Mp, 1).T
        nle = pin.nonLinearEffects(pm, pd, qf, vf)
        np.testing.assert_allclose(M[i], Mp[np.ix_(idx, idx)], rtol=0, atol=1e-10 * np.max(np.abs(Mp)))
        np.testing.assert_allclose(h[i] + G[i], nle[idx], rtol=0, atol=1e-10 * np.max(np.abs(nle)))


# --------------------------------------------------------------------------- 2. derivatives and invariants


def test_link_parameters_and_payload_against_mujoco_with_the_same_changes(arm):
    """A link's mass (its inertia follows), inertia factor and COM offset, and a payload at a welded link, as
    mmjax's parameters, equal MuJoCo's C engine on the description changed the same way (to 1e-10)."""
    p = dataclasses.replace(
        arm.nominal,
        mass_forearm_link=1.8,
        inertia_forearm_link=1.3,
        com_forearm_link_dx=0.02,
        com_forearm_link_dz=-0.01,
        payload_mass=0.7,
        payload_x=0.03,
        payload_y=0.01,
    )
    spec = prepared_spec(ARM)[0]
    b = spec.body("forearm_link")
    b.fullinertia = np.asarray(b.fullinertia) * 1.3 * 1.8 / b.mass
    b.mass, b.ipos = 1.8, np.asarray(b.ipos) + [0.02, 0.0, -0.01]
    point = spec.body("hand").add_body(name="payload", pos=[0.03, 0.01, 0.0])  # a point mass welded to the hand
    point.mass, point.ipos, point.inertia, point.explicitinertial = 0.7, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], True
    m = mujoco.MjSpec.compile(spec)
    d = mujoco.MjData(m)
    dofs = [m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, nm)] for nm in ARM_JOINTS]
    q, qd = states(3, count=20, seed=4)
    M, h, G = batched_terms(arm)(p, jnp.asarray(q), jnp.asarray(qd))
    M0 = batched_terms(arm)(arm.nominal, jnp.asarray(q), jnp.asarray(qd))[0]
    assert float(jnp.max(jnp.abs(M - M0))) > 1e-2  # the changes matter
    for i in range(len(q)):
        d.qpos[:], d.qvel[:] = 0.0, 0.0
        d.qpos[dofs], d.qvel[dofs] = q[i], qd[i]
        mujoco.mj_forward(m, d)
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        Mr, br = full[np.ix_(dofs, dofs)], d.qfrc_bias[dofs]
        np.testing.assert_allclose(M[i], Mr, rtol=0, atol=1e-10 * np.max(np.abs(Mr)))
        np.testing.assert_allclose(h[i] + G[i], br, rtol=0, atol=1e-10 * np.max(np.abs(br)))


def test_gradients_against_finite_differences(arm_planar):
    model, p = arm_planar, arm_planar.nominal
    q, qd = (jnp.asarray(x[0]) for x in states(model.n, count=1, seed=3))

    @jax.jit
    def n(q, qd, mass):
        h, G = model.terms(dataclasses.replace(p, mass_upper_arm_link=mass), q, qd)[1:]
        return h + G

    mass = p.mass_upper_arm_link
    fwd = jax.jit(jax.jacfwd(n, argnums=(0, 1, 2)))(q, qd, mass)
    rev = jax.jit(jax.jacrev(n, argnums=(0, 1, 2)))(q, qd, mass)
    eps = 1e-6
    for arg in range(3):
        x0 = (q, qd, jnp.asarray(mass))[arg]
        cols = []
        for k in range(x0.size):
            e = jnp.zeros(x0.size).at[k].set(eps).reshape(x0.shape)
            args_p = [q, qd, mass]
            args_m = [q, qd, mass]
            args_p[arg], args_m[arg] = x0 + e, x0 - e
            cols.append((n(*args_p) - n(*args_m)) / (2 * eps))
        fd = jnp.stack(cols, axis=-1).reshape(fwd[arg].shape)
        np.testing.assert_allclose(fwd[arg], fd, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(rev[arg], fwd[arg], rtol=1e-12, atol=1e-12)


def test_mass_matrix_spd_and_passivity(arm_planar):
    model, p = arm_planar, arm_planar.nominal
    q, qd = states(model.n, count=5, seed=4)

    @jax.jit
    def parts(qi, qdi):
        M, h, _ = model.terms(p, qi, qdi)
        Mdot = jax.jvp(lambda x: model.mass_matrix(p, x), (qi,), (qdi,))[1]
        return M, h, Mdot, coriolis_matrix(model.mass_matrix, p, qi, qdi)  # C from the Christoffel symbols of M

    for i in range(len(q)):
        qi, qdi = jnp.asarray(q[i]), jnp.asarray(qd[i])
        M, h, Mdot, C = parts(qi, qdi)
        np.testing.assert_allclose(M, M.T, atol=1e-14)
        assert np.linalg.eigvalsh(np.asarray(M))[0] > 1e-3
        np.testing.assert_allclose(C @ qdi, h, rtol=1e-10, atol=1e-10)  # RNEA's C q̇ is that C's
        skew = Mdot - 2 * C
        np.testing.assert_allclose(skew, -skew.T, atol=1e-10)
        x = jnp.asarray(np.random.default_rng(i).normal(size=model.n))
        assert abs(float(x @ skew @ x)) < 1e-10


def test_float32_and_batching(arm_planar):
    model, p = arm_planar, arm_planar.nominal
    q, qd = states(model.n, count=8, seed=5)
    M64, h64, G64 = batched_terms(model)(p, jnp.asarray(q), jnp.asarray(qd))
    p32 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), p)
    M32, h32, G32 = batched_terms(model)(p32, jnp.asarray(q, jnp.float32), jnp.asarray(qd, jnp.float32))
    assert M32.dtype == jnp.float32
    for a, b in ((M32, M64), (h32, h64), (G32, G64)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-5 * float(jnp.max(jnp.abs(b))))
    one = jax.jit(model.terms)(p, jnp.asarray(q[3]), jnp.asarray(qd[3]))
    for a, b in zip(one, (M64[3], h64[3], G64[3]), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-14)


# --------------------------------------------------------------------------- 3. the built-in models as descriptions


def test_cart2link_as_mjcf_equals_the_builtin_model(cart_mjcf):
    model = cart_mjcf
    assert model.channels == ("x", "theta1", "theta2")
    q, qd = states(3)
    M, h, G = batched_terms(model)(model.nominal, jnp.asarray(q), jnp.asarray(qd))
    Mb, hb, Gb = batched_terms(CART2LINK)(CART2LINK.nominal, jnp.asarray(q), jnp.asarray(qd))
    for a, b in ((M, Mb), (h, hb), (G, Gb)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * float(jnp.max(jnp.abs(b))))
    # the same closed loop (SMC + NDO, the paper's disturbance) over 0.5 s
    mine = mmjax.simulate({"model": {"name": model.name}, **SHORT}, write=False, figures=False)
    theirs = mmjax.simulate(SHORT, write=False, figures=False)
    for k in ("rms_z1", "peak_tau", "rms_tau", "rms_obs_error_late"):
        np.testing.assert_allclose(mine.metrics["ndo"][k], theirs.metrics["ndo"][k], rtol=1e-8, err_msg=k)


def test_diffdrive2link_as_mjcf_equals_the_builtin_model():
    model = mmjax.robot(
        os.path.join(DATA, "diffdrive2link.xml"), base="diffdrive", wheels=["wheel_r", "wheel_l"], wheel_radius=0.1
    )
    assert model.n == 4 and model.n_pose == 3 and model.channels == ("wheel_r", "wheel_l", "theta1", "theta2")
    assert model.config_defaults["reference"] == {"kind": "path"}
    q, qd = states(4, count=50)
    M, h, G = batched_terms(model)(model.nominal, jnp.asarray(q), jnp.asarray(qd))
    Mb, hb, Gb = batched_terms(DIFFDRIVE2LINK)(DIFFDRIVE2LINK.nominal, jnp.asarray(q), jnp.asarray(qd))
    # the MJCF's rods have 1e-12 kg m² about their own axis (MuJoCo needs some); the built-in model none
    for a, b in ((M, Mb), (h, hb), (G, Gb)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-11 * float(jnp.max(jnp.abs(b))))
    pose = jnp.asarray([0.3, -0.2, 0.7])
    for i in range(3):
        qi, qdi = jnp.asarray(q[i]), jnp.asarray(qd[i])
        np.testing.assert_allclose(
            model.pose_rate(model.nominal, qi, qdi, pose),
            DIFFDRIVE2LINK.pose_rate(DIFFDRIVE2LINK.nominal, qi, qdi, pose),
            atol=1e-15,
        )
    np.testing.assert_allclose(
        model.base_map(model.nominal), DIFFDRIVE2LINK.base_map(DIFFDRIVE2LINK.nominal), atol=1e-15
    )


# --------------------------------------------------------------------------- 4. configs, limits, payload


@pytest.fixture(scope="module")
def cart_mjcf():
    return mmjax.robot(os.path.join(DATA, "cart2link.xml"), payload_body="tip")


def test_config_description_relative_to_the_file(tmp_path, cart_mjcf):
    """``[model] description`` relative to the config file gives the same model as `mmjax.robot`."""
    path = tmp_path / "cart.toml"
    rel = os.path.relpath(os.path.join(DATA, "cart2link.xml"), tmp_path).replace(os.sep, "/")
    path.write_text(
        f'[model]\ndescription = "{rel}"\npayload_body = "tip"\n[simulation]\nhorizon = 0.5\ntransient = 0.2\n'
    )
    res = mmjax.simulate(str(path), write=False, figures=False)
    assert res.config.model.name == cart_mjcf.name
    cfg = mmjax.engine.spec.resolve_config(str(path))
    assert cfg["model"]["description"] == os.path.join(DATA, "cart2link.xml") and cfg["model"]["base"] == "fixed"
    assert np.all(res.metrics["ndo"]["status"] == 0)


def test_effort_limits_and_position_limits_from_the_description():
    joints = {"model": {"description": ARM, "joints": ARM_JOINTS}, "reference": {"amplitude": 0.5}}
    cfg = mmjax.validate(joints)
    assert cfg["simulation"]["tau_max"] == [60.0, 80.0, 40.0]  # the <limit effort>s
    # COM offsets are signed, the payload mass may be 0
    signed = {**joints["model"], "params": {"com_forearm_link_dx": -0.02, "payload_mass": 0.0}}
    assert mmjax.validate({**joints, "model": signed})["model"]["params"]["com_forearm_link_dx"] == -0.02
    with pytest.raises(ConfigError, match=r"model\.params\.mass_forearm_link"):
        mmjax.validate({**joints, "model": {**joints["model"], "params": {"mass_forearm_link": -1.0}}})
    # 1.5 + 0.5 sin(ωt), ω = 1 rad/s, passes 1.8 at t = asin(0.6) = 0.6435 s (the first step after: 0.644 s)
    with pytest.raises(
        ConfigError,
        match=r"reference: joint 'shoulder_pitch' leaves its position limits "
        r"\[-1\.8, 1\.8\] at t = 0\.644 s",
    ):
        mmjax.validate({**joints, "reference": {"amplitude": 0.5, "offset": [0.0, 1.5, 0.0]}})


def test_a_file_reference_is_checked_against_the_position_limits(tmp_path):
    """A planner's samples that stay inside the limits while the spline through them overshoots are refused at
    the first step it leaves them, naming the joint and the time."""
    t = np.linspace(0.0, 0.5, 6)
    q = np.zeros((6, 3))
    q[:, 1] = [0.0, 0.5, 1.79, 1.79, 0.5, 0.0]  # inside [-1.8, 1.8]; the cubic between 0.2 and 0.3 s is not
    path = tmp_path / "plan.csv"
    np.savetxt(path, np.c_[t, q], delimiter=",", header="time," + ",".join(ARM_JOINTS), comments="")
    cfg = {
        "model": {"description": ARM, "joints": ARM_JOINTS},
        "reference": {"kind": "file", "file": str(path)},
        "simulation": {"horizon": 0.5, "transient": 0.2},
    }
    from mmjax.core.spline import cubic_spline, spline_values

    grid = np.arange(501) * 1e-3
    first = grid[np.argmax(spline_values(*cubic_spline(t, q), grid)[0][:, 1] > 1.8 + 1e-12)]
    assert 0.2 < first < 0.25
    with pytest.raises(
        ConfigError,
        match=rf"^reference: joint 'shoulder_pitch' leaves its position limits "
        rf"\[-1\.8, 1\.8\] at t = {first:g} s \(q_d = 1\.8\d*\); change the "
        rf"samples of {path} for it$",
    ):
        mmjax.validate(cfg)
    q[2:4, 1] = 1.6  # now the spline stays inside
    np.savetxt(path, np.c_[t, q], delimiter=",")
    os.utime(path, (1, 2))  # another version of the file: fitted again
    assert mmjax.validate(cfg)["reference"]["file"] == str(path)


def test_payload_at_a_welded_link_and_drawn_masses(tmp_path, cart_mjcf):
    """A payload at the MJCF's ``tip`` (a massless link welded to link 2) is the built-in cart2link's payload;
    a Monte Carlo draws it and a link mass."""
    q, qd = (jnp.asarray(x[0]) for x in states(3, count=1, seed=7))
    mine = jax.jit(lambda m: cart_mjcf.terms(cart_mjcf.with_payload(cart_mjcf.nominal, m), q, qd))(1.3)
    theirs = CART2LINK.terms(CART2LINK.with_payload(CART2LINK.nominal, 1.3), q, qd)
    for a, b in zip(mine, theirs, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * float(jnp.max(jnp.abs(b))))
    cfg = {
        "model": {"name": cart_mjcf.name},
        **SHORT,
        "mc": {"observers": ["ndo"]},
        "uncertainty": {"payload": [0.0, 2.0], "params": {"mass_link2": {"rel": 0.15}}},
    }
    res = mmjax.monte_carlo(cfg, samples=4, out=tmp_path / "mc", progress=False, report=False)
    assert res.draws["payload"].shape == (4,) and np.all(np.isfinite(res.metrics["ndo"]["rms_z1"]))
    assert np.all(np.abs(res.draws["param_mass_link2"] / 1.5 - 1) <= 0.15)


def test_a_robot_runs_through_the_jobs(tmp_path, cart_mjcf):
    """A description's model where a built-in one goes: a Monte Carlo of two laws, their comparison (McNemar),
    one sample replayed (its stored metrics recomputed) and the report."""
    cfg = {
        "model": {"name": cart_mjcf.name},
        **SHORT,
        "output": {"record_every": 50},
        "mc": {
            "samples": 4,
            "chunk_size": 4,
            "failure": "rms_total_late > 1e-3",
            "variants": [{"name": "smc_ndo"}, {"name": "ct", "controller": {"law": "computed_torque"}}],
        },
        "uncertainty": {"payload": [0.0, 2.0], "params": {"mass_link2": {"rel": 0.15}}},
    }
    mc = mmjax.monte_carlo(cfg, out=tmp_path / "mc", progress=False, report=False)
    cmp = mmjax.compare(mc.path, out=tmp_path / "cmp", formats="md")
    md = next(f for f in cmp.files if f.name == "compare.md").read_text()
    assert len(cmp.comparison.samples) == 4 and "McNemar" in md
    rep = mmjax.replay(mc.path, 2, variant="ct", figures=False)
    np.testing.assert_allclose(rep.metrics["rms_z1"], rep.stored["rms_z1"], rtol=1e-12)
    assert any(p.suffix == ".png" for p in mmjax.report(mc.path, formats="md"))


# --------------------------------------------------------------------------- 5. bad input


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return str(path)


LINK = (
    '<link name="{0}"><inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/>'
    "</inertial></link>"
)


def _urdf(*body):
    return '<robot name="r">' + "".join(body) + "</robot>"


def _joint(name, parent, child, kind="revolute"):
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        '<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="5" velocity="1"/></joint>'
    )


def test_bad_descriptions_one_clear_line_each(tmp_path):
    cases = {
        "broken.urdf": ("<robot name='r'><link name='a'>", r"broken\.urdf: MuJoCo could not parse"),
        "free.xml": (
            "<mujoco><worldbody><body name='b'><freejoint name='float'/><inertial pos='0 0 0' mass='1' "
            "diaginertia='1 1 1'/></body></worldbody></mujoco>",
            r"joint 'float' of link 'b' is a free joint",
        ),
        "ball.xml": (
            "<mujoco><worldbody><body name='b'><joint name='ball' type='ball'/><inertial pos='0 0 0' "
            "mass='1' diaginertia='1 1 1'/></body></worldbody></mujoco>",
            r"joint 'ball' .* ball joint",
        ),
        "tendon.xml": (
            "<mujoco><worldbody><body name='b'><joint name='j' axis='0 0 1'/><inertial pos='0 0 0' "
            "mass='1' diaginertia='1 1 1'/></body></worldbody><tendon><fixed name='tie'><joint "
            "joint='j' coef='1'/></fixed></tendon></mujoco>",
            r"tendon 'tie': not supported",
        ),
        "loop.xml": (
            "<mujoco><worldbody><body name='a'><joint name='j1' axis='0 0 1'/><inertial pos='0 0 0' "
            "mass='1' diaginertia='1 1 1'/></body><body name='b' pos='1 0 0'><joint name='j2' "
            "axis='0 0 1'/><inertial pos='0 0 0' mass='1' diaginertia='1 1 1'/></body></worldbody>"
            "<equality><connect name='loop' body1='a' body2='b' anchor='0.5 0 0'/></equality></mujoco>",
            r"equality constraint 'loop' \(mjEQ_CONNECT\): not supported .*closed chains",
        ),
        "massless.urdf": (
            _urdf(LINK.format("base"), '<link name="arm"/>', _joint("j", "base", "arm")),
            r"link 'arm' moves \(joint 'j'\) but has no mass .*<inertial>",
        ),
        "indefinite.urdf": (
            _urdf(
                LINK.format("base"),
                LINK.format("arm"),
                '<link name="antenna"><inertial><mass '
                'value="1e-6"/><inertia ixx="2.4e-8" iyy="2.8e-8" izz="3.8e-8" ixy="6.1e-8" '
                'ixz="1.2e-8" iyz="7.7e-9"/></inertial></link>',
                _joint("j", "base", "arm"),
                _joint("fix", "arm", "antenna", "fixed"),
            ),
            r"link 'antenna': inertia tensor .* not physically possible .*repair_inertia",
        ),
    }
    for name, (text, message) in cases.items():
        path = _write(tmp_path, name, text)
        with pytest.raises(DescriptionError, match=message) as e:
            mmjax.robot(path)
        assert "\n" not in str(e.value) and name in str(e.value), str(e.value)  # one line, naming the file
    with pytest.raises(DescriptionError, match="robot description not found"):
        mmjax.robot(tmp_path / "absent.urdf")
    # the repair: off-diagonal terms zeroed, recorded in the config (and so in every results file)
    path = _write(tmp_path, "indefinite.urdf", cases["indefinite.urdf"][0])
    model = mmjax.robot(path, repair_inertia=True)
    assert robot_info(model).description.repaired == ("antenna",)
    cfg = mmjax.validate({"model": {"description": path, "repair_inertia": True}})
    assert cfg["model"]["repair_inertia"] is True and cfg["model"]["name"] == model.name


def test_unknown_names_list_the_names(arm):
    with pytest.raises(
        DescriptionError,
        match=r"joint 'wrist' does not exist; the joints: \['wheel_right_joint', "
        r"'wheel_left_joint', 'shoulder_yaw', 'shoulder_pitch', 'elbow'\]",
    ):
        mmjax.robot(ARM, joints=["shoulder_yaw", "wrist"])
    with pytest.raises(DescriptionError, match=r"link 'gripper' does not exist; the links: \['base_link', .*'hand'\]"):
        mmjax.robot(ARM, payload_body="gripper")
    with pytest.raises(ConfigError, match=r"model.description: .*joint 'wrist' does not exist"):
        mmjax.validate({"model": {"description": ARM, "joints": ["wrist"]}})
    with pytest.raises(ConfigError, match=r"model.base: 'floating' is not allowed"):
        mmjax.validate({"model": {"description": ARM, "base": "floating"}})
    with pytest.raises(ConfigError, match=r"model.wheels: base = 'diffdrive' needs wheels"):
        mmjax.validate({"model": {"description": ARM, "base": "diffdrive"}})


def test_absent_meshes_still_load(arm):
    """arm3.urdf names meshes that are not shipped; the dynamics need none."""
    text = open(ARM).read()
    assert "upper_arm_collision.stl" in text and not glob.glob(os.path.join(os.path.dirname(ARM), "**", "*.stl"))
    assert arm.n == 3


def test_float32_refused_on_an_ill_conditioned_robot(tmp_path):
    # a 100 kg base on a slide carrying a 1 g, 1 mm arm: cond(M) ~ 1e9
    text = (
        "<mujoco><worldbody><body name='cart'><joint name='x' type='slide' axis='1 0 0'/><inertial pos='0 0 0' "
        "mass='100' diaginertia='1 1 1'/><body name='arm'><joint name='t' axis='0 -1 0'/><inertial "
        "pos='0.001 0 0' mass='0.001' diaginertia='1e-10 1e-10 1e-10'/></body></body></worldbody></mujoco>"
    )
    path = _write(tmp_path, "stiff.xml", text)
    with pytest.raises(
        ConfigError, match=r"simulation.dtype: float32 is refused .* condition number [\d.e+]+ > 1e\+06"
    ):
        mmjax.validate({"model": {"description": path}, "simulation": {"dtype": "float32"}})
    mmjax.validate({"model": {"description": path}})  # float64 is fine


def test_an_rk4_unstable_observer_is_refused_naming_its_modes():
    """Continuous mode integrates the NDO by RK4 (stable for dt·λ < 2.785): the paper's modes are 262–523 /s at
    bandwidth 80 and scale with it, so 5000 passes the bound; the Panda's derived L0 = 80·diag M̂(q0) does too."""
    with pytest.raises(
        ConfigError,
        match=r"^observer\.bandwidth: the observer 'ndo' of 'SMC \+ NDO', integrated by "
        r"RK4 with dt = 1 ms, is unstable on the reference: its fastest error mode "
        r"is 1\.637e\+04 to 3\.268e\+04 /s there",
    ) as e:
        mmjax.RunSpec.from_config(mmjax.validate({"observer": {"bandwidth": 5000.0}}))
    assert "\n" not in str(e.value)
    allowed = {"observer": {"bandwidth": 5000.0}, "controller": {"allow_unstable": True}}
    assert mmjax.RunSpec.from_config(mmjax.validate(allowed)).observer_error_rates()["ndo"][1] > 3e4
    _erd("panda_description/urdf/panda.urdf")
    import tomllib

    from mmjax.config import config_path

    raw = tomllib.loads(open(config_path("mc_panda_payload_masses")).read())
    raw["model"]["description"] = mmjax.config.robot.description_path(raw["model"]["description"])
    raw.pop("observer")  # the derived L0
    with pytest.raises(ConfigError, match=r"fastest error mode is 1922 to 5168 /s"):
        mmjax.RunSpec.from_config(mmjax.validate(raw))


@pytest.mark.parametrize(
    "name",
    [
        "mc_panda_payload_masses",
        "worst_panda_payload_friction",
        "compare_tiago_smc_ctc",
        "mc_ur5_base_wrist_disturbances",
    ],
)
def test_ready_robot_configs_validate(name):
    _erd("panda_description/urdf/panda.urdf")
    cfg = mmjax.engine.spec.resolve_config(name)
    spec = mmjax.RunSpec.from_config(cfg)
    assert robot_info(spec.model) is not None and cfg["model"]["description"].endswith(".urdf")
    joints = cfg["simulation"]["tau_max"][3 if cfg["model"]["base"] == "planar" else 0 :]
    assert all(np.isfinite(joints))  # the URDF's effort limits (a planar base's x, y, yaw have none)
