"""The online STL monitor's cost: rollout rate with and without it, and its per-sample memory.

The paper's scenario (cart2link, SMC + NDO, RK4 at dt = 1 ms) over `--horizon` s, B samples under vmap with
±20 % masses, jitted once per requirement, best of `--rounds` timed calls (compile apart). One row per
requirement: sample-steps per second, the ratio to the run without a monitor, and the monitor's floats per
sample (`mmjax.core.monitor.memory`).

    python benchmarks/bench_stl.py                          # 256 samples, 2 s
    python benchmarks/bench_stl.py --samples 1024 --horizon 4 --rounds 3
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import mmjax

mmjax.configure()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from mmjax import RunSpec, validate  # noqa: E402
from mmjax.core.monitor import make_monitor, memory  # noqa: E402
from mmjax.core.rollout import rollout  # noqa: E402

REQUIREMENTS = {
    "none": "",
    "G (fixed time)": "G[1,{T}](abs(z1[theta2]) < 1e-3)",
    "F(G) nested, 0.2 s window": "F[0,1](G[0,0.2](abs(z1) < 2e-3))",
    "G(F) nested, 0.5 s window": "G[0,1](F[0,0.5](abs(qd[theta1]) < 0.5))",
    "U nested, 0.1 s": "G[0,1](abs(z1[theta1]) < 1e-2 U[0,0.1] abs(s[theta1]) < 1e-2)",
    "the issue's four (cart2link)": "G[1,{T}](abs(z1[theta2]) < 1e-3) and G[0,{T}](abs(tau[theta1]) < 60) "
    "and F[0,1](G[0,0.5](abs(z1) < 2e-3)) and (abs(d_hat[theta1]) < 100 U[0,1] abs(s[theta1]) < 1e-2)",
}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--horizon", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=2)
    a = ap.parse_args()
    T = a.horizon
    spec = RunSpec.from_config(validate({"simulation": {"horizon": T, "transient": T / 2}}))
    base = spec.system()
    scen = spec.scenario()
    key = jax.random.key(0)
    scale = 1 + 0.2 * jax.random.uniform(key, (a.samples,), minval=-1, maxval=1)
    scens = jax.vmap(
        lambda f: dataclasses.replace(
            scen,
            plant=dataclasses.replace(
                scen.plant, params=dataclasses.replace(scen.plant.params, m1=scen.plant.params.m1 * f)
            ),
        )
    )(scale)
    print(
        f"# bench_stl: {a.samples} samples x {base.n_steps} steps, {os.cpu_count()} CPUs, "
        f"load {os.getloadavg()[0]:.1f}, {jax.devices()[0].platform}"
    )
    print(f"{'requirement':32s} {'floats/sample':>13s} {'compile s':>9s} {'sample-steps/s':>15s} {'vs none':>8s}")
    rate0 = None
    for label, text in REQUIREMENTS.items():
        text = text.format(T=f"{T - 2 * base.dt:g}")
        m = make_monitor(text, base.dt, base.n_steps, base.model.channels, False) if text else None
        system = dataclasses.replace(base, monitor=m)
        f = jax.jit(jax.vmap(lambda s, system=system: rollout(system, s, spec.params).metrics, in_axes=(0,)))
        t = time.perf_counter()
        out = jax.block_until_ready(f(scens))
        compile_s = time.perf_counter() - t
        best = min(_timed(f, scens) for _ in range(a.rounds))
        rate = a.samples * base.n_steps / best
        rate0 = rate0 or rate
        floats = memory(m) if m is not None else 0
        if m is not None:
            assert bool(jnp.all(jnp.isfinite(out["robustness"])))
        print(f"{label:32s} {floats:13d} {compile_s:9.1f} {rate:15.3g} {rate / rate0:8.2f}")


def _timed(f, x):
    t = time.perf_counter()
    jax.block_until_ready(f(x))
    return time.perf_counter() - t


if __name__ == "__main__":
    main()
