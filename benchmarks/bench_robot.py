"""Batched M(q) + n(q, q̇) of a robot description: mmjax (generated CRBA/RNEA) against Pinocchio and MJX.

One process, float64, N random states (default 4096), the same states for every row:

- mmjax: ``jit(vmap(model.terms))`` (M, C q̇, G), compile time apart, best of R calls;
- Pinocchio (`pin`): ``crba`` + ``nonLinearEffects`` per state in a Python loop on one core (the loop's
  Python overhead included: a C++ loop is faster by that);
- MJX (`mujoco-mjx`) on the same compiled MjModel (geometry stripped, as mmjax compiles it):
  ``jit(vmap(kinematics -> com_pos -> crb -> factor_m/full M -> com_vel -> rne))`` with the Data made once
  and only qpos / qvel replaced per state (``--mjx-forward`` times ``mjx.forward`` instead).

The load average is printed: on a shared machine every row is slowed alike.

    python benchmarks/bench_robot.py                      # the Panda (needs mmjax[robots])
    python benchmarks/bench_robot.py --robot src/mmjax/robots/arm3.urdf --states 1024
"""

from __future__ import annotations

import argparse
import glob
import os
import sysconfig
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

import mmjax  # noqa: E402
from mmjax.core.models import robot_info  # noqa: E402
from mmjax.core.models.description import compile_description  # noqa: E402


def panda() -> str:
    roots = glob.glob(os.path.join(sysconfig.get_paths()["purelib"], "cmeel.prefix", "share", "example-robot-data"))
    if not roots:
        raise SystemExit("example-robot-data is not installed (pip install mmjax[robots])")
    return os.path.join(roots[0], "robots", "panda_description", "urdf", "panda.urdf")


def best(fn, rounds):
    times = []
    for _ in range(rounds):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return min(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robot", default=None, help="URDF or MJCF (default: the Panda of example-robot-data)")
    ap.add_argument("--joints", nargs="*", default=None)
    ap.add_argument("--states", type=int, default=4096)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--no-mjx", action="store_true")
    ap.add_argument("--mjx-forward", action="store_true", help="time mjx.forward (the general path) as well")
    args = ap.parse_args()
    path = args.robot or panda()
    joints = args.joints
    if joints is None and args.robot is None:
        joints = [f"panda_joint{i}" for i in range(1, 8)]
    model = mmjax.robot(path, joints=joints)
    info = robot_info(model)
    n, N = model.n, args.states
    rng = np.random.default_rng(0)
    q, qd = rng.uniform(-1.5, 1.5, (N, n)), rng.uniform(-1.5, 1.5, (N, n))
    print(f"{os.path.basename(path)}: n = {n}, {N} states, float64, load average {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} cores")  # fmt: skip
    print(f"{'':72s} {'µs/state':>9s} {'compile s':>9s}")

    class Rows(list):
        def append(self, row):
            name, sec, cs = row
            print(f"{name:72s} {sec / N * 1e6:9.2f} {cs:9.1f}", flush=True)

    rows = Rows()

    f = jax.jit(jax.vmap(model.terms, in_axes=(None, 0, 0)))
    qj, qdj = jnp.asarray(q), jnp.asarray(qd)
    t = time.perf_counter()
    c = f.lower(model.nominal, qj, qdj).compile()
    compile_s = time.perf_counter() - t
    M, h, G = c(model.nominal, qj, qdj)
    rows.append(("mmjax CRBA + RNEA (jit, vmap)", best(lambda: c(model.nominal, qj, qdj), args.rounds), compile_s))

    m, _ = compile_description(path)
    dofs = [int(m.jnt_dofadr[j]) for j in info.kept]
    qadr = [int(m.jnt_qposadr[j]) for j in info.kept]
    try:
        import pinocchio as pin

        pm = pin.buildModelFromUrdf(path) if path.endswith(".urdf") else pin.buildModelFromMJCF(path)
        pdata = pm.createData()
        idx = [pm.joints[pm.getJointId(m.joint(j).name)].idx_q for j in info.kept]
        Q, V = np.zeros((N, pm.nq)), np.zeros((N, pm.nv))
        Q[:, idx], V[:, idx] = q, qd

        def pin_loop():
            err = 0.0
            for i in range(N):
                Mp = pin.crba(pm, pdata, Q[i])
                nle = pin.nonLinearEffects(pm, pdata, Q[i], V[i])
                if i < 8:
                    err = max(err, float(np.max(np.abs(nle[idx] - np.asarray(h[i] + G[i])))))
                    err = max(err, float(np.max(np.abs(np.triu(Mp)[np.ix_(idx, idx)] - np.triu(np.asarray(M[i]))))))
            return jnp.asarray(err)

        err = float(pin_loop())
        rows.append((f"Pinocchio crba + nonLinearEffects (Python loop, 1 core; |Δ| {err:.1e})",
                     best(pin_loop, max(1, args.rounds // 2)), 0.0))  # fmt: skip
    except ImportError:
        print("pinocchio not installed: pip install pin")

    if not args.no_mjx:
        import mujoco
        from mujoco import mjx

        mx = mjx.put_model(m)
        d0 = mjx.make_data(mx)
        qpos0 = np.zeros((N, m.nq))
        qvel0 = np.zeros((N, m.nv))
        qpos0[:, qadr], qvel0[:, dofs] = q, qd
        del mujoco

        def smooth(qpos, qvel):
            d = d0.replace(qpos=qpos, qvel=qvel)
            d = mjx.kinematics(mx, d)
            d = mjx.com_pos(mx, d)
            d = mjx.crb(mx, d)
            d = mjx.com_vel(mx, d)
            d = mjx.rne(mx, d)
            return mjx.full_m(mx, d), d.qfrc_bias

        g = jax.jit(jax.vmap(smooth))
        a, b = jnp.asarray(qpos0), jnp.asarray(qvel0)
        t = time.perf_counter()
        gc = g.lower(a, b).compile()
        cs = time.perf_counter() - t
        Mx, bx = gc(a, b)
        err = max(float(jnp.max(jnp.abs(Mx[:, dofs][:, :, dofs] - M))), float(jnp.max(jnp.abs(bx[:, dofs] - h - G))))
        rows.append((f"MJX kinematics..rne + full_m (jit, vmap; |Δ| {err:.1e})", best(lambda: gc(a, b), args.rounds),
                     cs))  # fmt: skip
        if args.mjx_forward:
            fw = jax.jit(jax.vmap(lambda qp, qv: mjx.forward(mx, d0.replace(qpos=qp, qvel=qv)).qfrc_bias))
            t = time.perf_counter()
            fc = fw.lower(a, b).compile()
            cs = time.perf_counter() - t
            rows.append(("MJX forward (the general path)", best(lambda: fc(a, b), args.rounds), cs))


if __name__ == "__main__":
    main()
