"""Batched M(q) + n(q, q̇) of a robot description: mmjax (generated CRBA/RNEA) against Pinocchio and MJX.

One process, float64, N random states (default 4096), the same states for every row:

- mmjax: ``jit(vmap(model.terms))`` (M, C q̇, G), compile time apart, best of R calls;
- Pinocchio (`pin`): ``crba`` + ``nonLinearEffects`` per state in a Python loop on one core (the loop's
  Python overhead included: a C++ loop is faster by that);
- MJX (`mujoco-mjx`) on the same compiled MjModel (geometry stripped, as mmjax compiles it):
  ``jit(vmap(kinematics -> com_pos -> crb -> factor_m/full M -> com_vel -> rne))`` with the Data made once
  and only qpos / qvel replaced per state (``--mjx-forward`` times ``mjx.forward`` instead).

Then (the Panda only, ``--no-mc`` skips it) the closed loop: the engine's Monte Carlo chunk
(`mmjax.engine.rows.row_function`) of ``sweeps/mc_panda_payload_masses.toml`` (SMC + NDO, continuous
mode: the law in every RK4 stage) and of the paper's cart2link with ±20 % masses and inertias, both on one
CPU device (one core), ``--mc-samples`` samples of ``--mc-steps`` steps, in sample-steps/s, with the
elementwise operations per sample-step counted in XLA's optimized HLO (`hlo_ops.py`); beside them a
Python loop that integrates the Panda with RK4 calling Pinocchio at each stage (``crba`` +
``nonLinearEffects`` + ``numpy.linalg.solve``: four M + n per step, the plant's only, no law), on one core.

The engine's XLA CPU flags are on (`mmjax.configure`: multi-output fusion, as the CLI runs); the mmjax rows
run again in a process of their own without multi-output fusion (``MMJAX_XLA_MOF=0``), but for the Panda's
Monte Carlo chunk, which XLA does not compile in reasonable time and memory that way; MJX runs there only
(XLA 0.10's CPU compiler aborts on it with multi-output fusion). The compilation cache
is on: a compile time of a second or two is a cache hit. The load average is printed: on a shared machine
every row is slowed alike.

    python benchmarks/bench_robot.py                      # the Panda (needs mmjax[robots])
    python benchmarks/bench_robot.py --robot src/mmjax/robots/arm3.urdf --states 1024
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import sysconfig
import time
from pathlib import Path

os.environ.setdefault("MMJAX_CPU_DEVICES", "1")  # one XLA CPU device: the rates below are per core
import mmjax  # noqa: E402

mmjax.configure()  # the CLI's runtime (float64, XLA CPU flags) before JAX starts
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from mmjax.core.models import robot_info  # noqa: E402
from mmjax.core.models.description import compile_description  # noqa: E402

HERE = Path(__file__).resolve().parent
# the engine's XLA CPU flags (`mmjax.runtime`): multi-output fusion on unless MMJAX_XLA_MOF=0
MOF = "xla_cpu_use_multi_output_fusion" in os.environ.get("XLA_FLAGS", "")
TAG = "" if MOF else ", no multi-output fusion"
PANDA_MC = HERE.parent / "src" / "mmjax" / "sweeps" / "mc_panda_payload_masses.toml"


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
    ap.add_argument("--no-mc", action="store_true", help="skip the Monte Carlo rows")
    ap.add_argument("--mc-samples", type=int, default=128)
    ap.add_argument("--mc-steps", type=int, default=200)
    ap.add_argument("--mmjax-only", action="store_true", help="only the mmjax rows (the run without MOF)")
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
    print(
        f"{os.path.basename(path)}: n = {n}, {N} states, float64, load average {os.getloadavg()[0]:.1f} "
        f"on {os.cpu_count()} cores"
    )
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
    rows.append(
        (f"mmjax CRBA + RNEA (jit, vmap{TAG})", best(lambda: c(model.nominal, qj, qdj), args.rounds), compile_s)
    )
    m, _ = compile_description(path)
    dofs = [int(m.jnt_dofadr[j]) for j in info.kept]
    qadr = [int(m.jnt_qposadr[j]) for j in info.kept]
    if args.mmjax_only or not MOF:
        if not args.no_mjx:
            mjx_rows(m, q, qd, dofs, qadr, M, h, G, rows, args, N)
        if args.mmjax_only:
            if not args.no_mc and args.robot is None:
                monte_carlo(args.mc_samples, args.mc_steps, path, joints, pinocchio=False)
            return
    if MOF:  # the same rows without multi-output fusion, in a process of their own (the flags are per process)
        env = {
            **os.environ,
            "MMJAX_XLA_MOF": "0",
            "XLA_FLAGS": os.environ["XLA_FLAGS"].replace("xla_cpu_use_multi_output_fusion,", ""),
        }
        __import__("subprocess").run([sys.executable, __file__, "--mmjax-only", *sys.argv[1:]], env=env, check=False)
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
        rows.append(
            (
                f"Pinocchio crba + nonLinearEffects (Python loop, 1 core; |Δ| {err:.1e})",
                best(pin_loop, max(1, args.rounds // 2)),
                0.0,
            )
        )
    except ImportError:
        print("pinocchio not installed: pip install pin")

    if not args.no_mc and args.robot is None:
        monte_carlo(args.mc_samples, args.mc_steps, path, joints)


def mjx_rows(m, q, qd, dofs, qadr, M, h, G, rows, args, N):
    """The MJX rows on the same states (in the process without multi-output fusion: XLA's CPU emitter aborts
    on MJX's programs with it, a failed check in its symbolic indexing maps)."""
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
    rows.append((f"MJX kinematics..rne + full_m (jit, vmap; |Δ| {err:.1e})", best(lambda: gc(a, b), args.rounds), cs))
    if args.mjx_forward:
        fw = jax.jit(jax.vmap(lambda qp, qv: mjx.forward(mx, d0.replace(qpos=qp, qvel=qv)).qfrc_bias))
        t = time.perf_counter()
        fc = fw.lower(a, b).compile()
        cs = time.perf_counter() - t
        rows.append(("MJX forward (the general path)", best(lambda: fc(a, b), args.rounds), cs))


def mc_rate(raw, samples: int, steps: int, name: str) -> float:
    """Time the engine's chunk of `raw` (a config) on one device; print and return sample-steps/s."""
    sys.path.insert(0, str(HERE))
    from hlo_ops import computations, count_ops, step_loop

    from mmjax import RunSpec
    from mmjax.engine.rows import mc_arguments, row_function
    from mmjax.engine.spec import resolve_config

    over = [
        f"mc.samples={samples}",
        f"mc.chunk_size={samples}",
        f"simulation.horizon={steps * 1e-3}",
        f"simulation.transient={steps * 0.5e-3}",
        "simulation.dt=0.001",
        'mc.observers=["ndo"]',
    ]
    spec = RunSpec.from_config(resolve_config(raw, over))
    rows = mc_arguments(spec, np.arange(samples))
    t = time.perf_counter()
    c = row_function(spec, "ndo").lower(*rows).compile()
    compile_s = time.perf_counter() - t
    text = c.as_text()
    comps = computations(text)
    counts = __import__("collections").Counter()
    count_ops(comps, step_loop(text, comps, steps), counts)
    ops = sum(counts.values()) / samples
    metrics, _ = jax.block_until_ready(c(*rows))
    run_s = best(lambda: c(*rows), 2)
    rate = samples * steps / run_s
    finite = float(np.mean(np.isfinite(np.asarray(metrics["rms_total_late"]))))
    print(f"{name:52s} {rate:12.4g} {ops:10.0f} {compile_s:9.1f}   (finite {finite:.0%})", flush=True)
    return rate


def monte_carlo(samples: int, steps: int, path: str, joints, pinocchio: bool = True) -> None:
    """The closed-loop rows (see the module): mmjax's Monte Carlo chunk and a Pinocchio RK4 loop."""
    print(
        f"\nMonte Carlo, SMC + NDO, {samples} samples x {steps} steps of 1 ms, float64, one device "
        f"(load average {os.getloadavg()[0]:.1f})"
    )
    print(f"{'':52s} {'sample-steps/s':>12s} {'ops/step':>10s} {'compile s':>9s}")
    params = {k: {"dist": "uniform", "rel": 0.2} for k in ("m0", "m1", "m2", "J1", "J2")}
    cart = {"model": {"name": "cart2link"}, "uncertainty": {"params": params}}
    mc_rate(cart, samples, steps, f"mmjax cart2link (n = 3), ±20 % masses{TAG}")
    if MOF:
        mc_rate(str(PANDA_MC), samples, steps, "mmjax Panda (n = 7), mc_panda_payload_masses")
    else:  # XLA recomputes each shared intermediate in every consumer: > 10 GB and > 8 min of compiling here
        print(f"{'mmjax Panda, no multi-output fusion':52s} not run (its compile does not end in reasonable time)")
    if not pinocchio:
        return
    try:
        import pinocchio as pin
    except ImportError:
        print("pinocchio not installed: pip install pin")
        return
    pm = pin.buildModelFromUrdf(path)
    pdata = pm.createData()
    idx = [pm.joints[pm.getJointId(j)].idx_q for j in joints]
    q = pin.neutral(pm)
    q[idx] = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]
    v = np.zeros(pm.nv)
    h = 1e-3

    def accel(q, v):
        M = pin.crba(pm, pdata, q)
        M = np.triu(M) + np.triu(M, 1).T
        nle = pin.nonLinearEffects(pm, pdata, q, v)
        return np.linalg.solve(M, -nle)  # free motion: τ = 0 (the law's cost not counted)

    n_steps = min(steps, 1000)
    t = time.perf_counter()
    for _ in range(n_steps):
        a1 = accel(q, v)
        a2 = accel(q + h / 2 * v, v + h / 2 * a1)
        a3 = accel(q + h / 2 * (v + h / 2 * a1), v + h / 2 * a2)
        a4 = accel(q + h * (v + h / 2 * a2), v + h * a3)
        q, v = q + h * v + h * h / 6 * (a1 + a2 + a3), v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    rate = n_steps / (time.perf_counter() - t)
    print(
        f"{'Pinocchio RK4 loop, 4 x (crba + nle + solve) per step':52s} {rate:12.4g} {'':>10s} {0.0:9.1f}   "
        f"(Python loop, 1 core)",
        flush=True,
    )


if __name__ == "__main__":
    main()
