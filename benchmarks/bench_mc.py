"""Monte Carlo throughput: mmjax (JAX, vmap + scan) against a plain NumPy batched RK4.

The paper's scenario with ±20 % mass and inertia perturbations, RK4 at
dt = 1 ms. For each batch size and dtype: sample-steps per second (compile
time apart), compile time, peak memory of the compiled program (XLA's
memory analysis: arguments + outputs + temporaries), and, in the same run,
the NumPy baseline of `numpy_baseline.py` on the same samples, with the
ratio. ``--loop sampled`` or ``as-built`` times mmjax's sampled loop instead, ideal or as built
(`mmjax.core.implementation`; no NumPy rows: the baseline is the continuous loop).
mmjax runs N samples as the engine does, one chunk per device (BENCH_CHUNK samples, default 256)
in the runner's calls (`ChunkLayout.pieces` of 128 rows per device from 1,000 steps on; the compiled program and its
memory depend on the call, not on N or the number of steps); NumPy runs all N at
once, its fastest way.
Each configuration runs in its own process so peak RSS is its own.

Two NumPy baselines: one process on all N ("numpy"), and all cores
("numpy ×P": P processes, N/P samples each, wall time of the whole), so the
ratios say what mmjax gains per core and on the machine. Before/after in one
run: ``--variant before=/path/to/old/src`` runs the mmjax rows also with the
mmjax imported from there (e.g. a worktree of main), ``--rounds R`` repeats
everything R times interleaved and keeps each row's best (a shared machine's
load hits every row alike); the load average is printed.

    python benchmarks/bench_mc.py                    # the issue's sizes (slow: minutes)
    python benchmarks/bench_mc.py --steps 2000 --samples 1024 4096
    python benchmarks/bench_mc.py --devices 2        # one XLA CPU device per core
    python benchmarks/bench_mc.py --steps 2000 --samples 4096 --loop as-built --no-numpy
    git worktree add /tmp/mmjax-main main
    python benchmarks/bench_mc.py --samples 16384 --steps 2000 --rounds 2 --variant before=/tmp/mmjax-main/src
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
PARAMS = ("m0", "m1", "m2", "J1", "J2")


CHUNK = int(os.environ.get("BENCH_CHUNK", "256"))  # the engine's chunk: samples per device per call
# the loop (--loop): the paper's continuous one; sampled at Ts = 2 ms, ideal; or sampled as built
# (sweeps/mc_paper_as_built.toml: encoder 2π/4096, filtered difference, a one-period measurement delay,
# 50 Hz actuators)
LOOPS = {
    "continuous": {},
    "sampled": {"mode": "sampled", "control_period": 2},
    "as-built": {
        "mode": "sampled",
        "control_period": 2,
        "encoder_resolution": 0.0015339807878856412,
        "velocity": "filter",
        "velocity_cutoff": 200.0,
        "measurement_delay": 1,
        "actuator_bandwidth": 314.1592653589793,
    },
}
LOOP = os.environ.get("BENCH_LOOP", "continuous")


def config(samples: int, steps: int, dtype: str, model: str = "cart2link", chunk: int | None = None):
    raw = {
        "model": {"name": model},
        "simulation": {"horizon": steps * 1e-3, "transient": steps * 0.5e-3, "dtype": dtype, **LOOPS[LOOP]},
        "mc": {"samples": samples, "chunk_size": min(chunk or samples, samples), "observers": ["ndo"]},
        "uncertainty": {"params": {k: {"dist": "uniform", "rel": 0.2} for k in PARAMS}},
        "output": {"record_every": 1},
    }
    if model != "cart2link":
        raw["uncertainty"]["params"] = {
            k: {"dist": "uniform", "rel": 0.2} for k in ("m0", "m1", "m2", "J1", "J2", "I0")
        }
    return raw


def measure_jax(samples: int, steps: int, dtype: str, model: str) -> dict:
    import jax
    import numpy as np

    import mmjax
    from mmjax import RunSpec, validate

    # the CLI's runtime (float64, XLA CPU flags, a device per core) before JAX starts; mmjax 0.1.0
    # (a --variant tree) applied it on import and has no configure()
    getattr(mmjax, "configure", lambda: None)()
    try:
        from mmjax.engine.chunks import layout_for
        from mmjax.engine.rows import mc_arguments, row_function
    except ImportError:  # an older mmjax (--variant): the batch runner in one module
        from mmjax.engine.runner import layout_for, mc_arguments, row_function

    cfg = validate(config(samples, steps, dtype, model, CHUNK))
    spec = RunSpec.from_config(cfg)
    try:
        layout = layout_for(samples, cfg["mc"]["chunk_size"], steps)
    except TypeError:  # an older mmjax (--variant): no pieces
        layout = layout_for(samples, cfg["mc"]["chunk_size"])
    t = time.perf_counter()
    # as the runner: a group of one chunk per device, in `pieces` calls (older mmjax: one call per group)
    pieces = getattr(layout, "pieces", 1)
    groups = layout.groups(range(layout.n_chunks))
    calls = [layout.call(g, p) if pieces > 1 else layout.call(g) for g in groups for p in range(pieces)]
    compiled = row_function(spec, "ndo").lower(*mc_arguments(spec, calls[0])).compile()
    t_compile = time.perf_counter() - t
    mem = compiled.memory_analysis()
    peak = None
    if mem is not None:
        peak = mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes
    jax.block_until_ready(compiled(*mc_arguments(spec, calls[0])))  # warm
    t_run = float("inf")
    for _ in range(REPEAT):
        t = time.perf_counter()
        parts = [compiled(*mc_arguments(spec, rows)) for rows in calls]
        parts = jax.block_until_ready(parts)
        t_run = min(t_run, time.perf_counter() - t)
    first = np.unique(np.concatenate(calls), return_index=True)[1]  # each sample's row in the calls' order
    metrics, draws = jax.tree.map(lambda *x: np.concatenate(x)[first], *parts)
    out = {
        "impl": f"mmjax {dtype}" + ("" if LOOP == "continuous" else f" {LOOP}"),
        "samples": samples,
        "chunk": layout.chunk_size,
        "steps": steps,
        "compile_s": t_compile,
        "run_s": t_run,
        "rate": samples * steps / t_run,
        "xla_peak_MB": None if peak is None else peak / 2**20,
        "rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "devices": jax.local_device_count(),
    }
    if model == "cart2link" and LOOP == "continuous":
        np.save(HERE / f".rms_{samples}_{dtype}.npy", np.asarray(metrics["rms_z1"]))
        np.save(HERE / f".draws_{samples}.npy", np.stack([np.asarray(draws[f"param_{k}"]) for k in PARAMS], 1))
    return out


def _numpy_part(args):
    """One process's share of the NumPy baseline: rms_z1 of its slice of the samples."""
    import numpy as np
    import numpy_baseline

    true, nominal, gains, steps, dtype = args
    return numpy_baseline.run(true, nominal, gains, steps, dtype=np.dtype(dtype).type)


def measure_numpy(samples: int, steps: int, dtype: str, procs: int = 1) -> dict:
    import multiprocessing

    import numpy as np

    sys.path.insert(0, str(HERE))

    import mmjax
    from mmjax import RunSpec, validate

    # the CLI's runtime (float64, XLA CPU flags, a device per core) before JAX starts; mmjax 0.1.0
    # (a --variant tree) applied it on import and has no configure()
    getattr(mmjax, "configure", lambda: None)()
    from mmjax.core.models import CART2LINK

    draws = np.load(HERE / f".draws_{samples}.npy")  # the same samples mmjax drew
    nominal = {
        f: float(getattr(CART2LINK.nominal, f)) for f in ("m0", "m1", "m2", "l1", "l2", "lc1", "lc2", "J1", "J2", "g")
    }
    true = {k: np.full(samples, v) for k, v in nominal.items()}
    true.update({k: draws[:, i] for i, k in enumerate(PARAMS)})
    g = RunSpec.from_config(validate()).params
    gains = {k: float(np.asarray(g[k])[0]) for k in ("c1", "k", "h", "eta", "phi")}
    gains["L0"] = np.asarray(g["L0"]).tolist()
    bounds = np.linspace(0, samples, procs + 1).astype(int)
    parts = [
        ({k: v[a:b] for k, v in true.items()}, nominal, gains, steps, dtype)
        for a, b in zip(bounds[:-1], bounds[1:], strict=True)
    ]
    if procs == 1:
        t = time.perf_counter()
        rms = _numpy_part(parts[0])
        t_run = time.perf_counter() - t
    else:
        with multiprocessing.get_context("fork").Pool(procs) as pool:
            pool.map(abs, range(procs))  # workers started before the clock
            t = time.perf_counter()
            rms = np.concatenate(pool.map(_numpy_part, parts))
            t_run = time.perf_counter() - t
    ref = np.load(HERE / f".rms_{samples}_{dtype}.npy")
    return {
        "impl": f"numpy {dtype}" + (f" ×{procs}" if procs > 1 else ""),
        "samples": samples,
        "steps": steps,
        "compile_s": 0.0,
        "run_s": t_run,
        "rate": samples * steps / t_run,
        "xla_peak_MB": None,
        "rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "max_rel_diff_vs_mmjax": float(np.max(np.abs(rms - ref) / np.abs(ref))),
        "devices": procs,
    }


REPEAT = int(os.environ.get("BENCH_REPEAT", "2"))  # timed passes per mmjax child (best kept)


def child(kind, samples, steps, dtype, model, devices, src=None, procs=1):
    env = dict(os.environ)
    if devices > 1:  # one device per core, set the same way for every variant
        env["MMJAX_CPU_DEVICES"] = str(devices)
    if src:
        env["PYTHONPATH"] = os.pathsep.join([str(src), *filter(None, [env.get("PYTHONPATH")])])
    cmd = [sys.executable, __file__, "--child", kind, str(samples), str(steps), dtype, model, str(procs)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(out.stderr[-4000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, nargs="+", default=[1024, 16384])
    ap.add_argument("--steps", type=int, default=10_000)
    ap.add_argument("--dtypes", nargs="+", default=["float64", "float32"])
    ap.add_argument(
        "--devices",
        type=int,
        default=os.cpu_count() or 1,
        help="XLA CPU devices (samples sharded over them; default one per core, as the CLI)",
    )
    ap.add_argument("--models", nargs="+", default=["cart2link"], help="also: diffdrive2link (no NumPy baseline)")
    ap.add_argument("--no-numpy", action="store_true")
    ap.add_argument(
        "--numpy-procs",
        type=int,
        default=os.cpu_count() or 1,
        help="processes of the all-cores NumPy baseline (1: only the one-process baseline)",
    )
    ap.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="NAME=SRC",
        help="also run mmjax imported from SRC (a src folder), labelled NAME",
    )
    ap.add_argument("--rounds", type=int, default=1, help="interleaved repetitions; each row keeps its best")
    ap.add_argument(
        "--loop",
        choices=list(LOOPS),
        default="continuous",
        help="the mmjax rows' loop: continuous (the paper's, beside NumPy), sampled (Ts = 2 ms, "
        "ideal) or as-built (sampled, with an encoder, a delay and actuator lag); no NumPy rows "
        "for a sampled loop",
    )
    ap.add_argument("--child", nargs=6, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        kind, samples, steps, dtype, model, procs = args.child
        if kind == "jax":
            res = measure_jax(int(samples), int(steps), dtype, model)
        else:
            res = measure_numpy(int(samples), int(steps), dtype, int(procs))
        print(json.dumps(res))
        return
    variants = [("", None)] + [tuple(v.split("=", 1)) for v in args.variant]
    os.environ["BENCH_LOOP"] = args.loop  # the children's loop
    args.no_numpy = args.no_numpy or args.loop != "continuous"  # the NumPy baseline is the continuous loop
    load0 = os.getloadavg()
    best: dict = {}

    def keep(key, r):
        if key not in best or r["rate"] > best[key]["rate"]:
            best[key] = r
        print_row(r)

    for _ in range(args.rounds):
        for model in args.models:
            for n in args.samples:
                for dtype in args.dtypes:
                    for name, src in variants:
                        r = child("jax", n, args.steps, dtype, model, args.devices, src)
                        r.update(model=model, impl=f"{r['impl']} {name}".strip())
                        keep((model, n, dtype, r["impl"]), r)
                    if model == "cart2link" and not args.no_numpy:
                        for procs in sorted({1, args.numpy_procs}):
                            b = child("numpy", n, args.steps, dtype, model, 1, procs=procs)
                            b["model"] = model
                            keep((model, n, dtype, b["impl"]), b)
    load1 = os.getloadavg()
    rows = list(best.values())
    for r in rows:  # ratios of the best rates, per (model, samples, dtype)
        same = [
            b
            for b in rows
            if (b["model"], b["samples"], b["steps"]) == (r["model"], r["samples"], r["steps"])
            and b["impl"].startswith("numpy")
            and b["impl"].split()[1] == r["impl"].split()[1]
        ]
        for b in same:
            r["vs_" + b["impl"].replace(" ", "_")] = r["rate"] / b["rate"]
    print()
    print(
        f"load average (1 min) at start {load0[0]:.1f}, at end {load1[0]:.1f} on {os.cpu_count()} cores; "
        f"best of {args.rounds} round(s), {REPEAT} timed pass(es) per mmjax row"
    )
    head = (
        "| model | impl | samples | steps | devices | compile s | run s | sample-steps/s | × NumPy "
        "| × NumPy all cores |"
    )
    print(head + " XLA peak MB | RSS MB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        xla = "" if r["xla_peak_MB"] is None else f"{r['xla_peak_MB']:.1f}"
        one = next((v for k, v in r.items() if k.startswith("vs_numpy") and "×" not in k), None)
        many = next((v for k, v in r.items() if k.startswith("vs_numpy") and "×" in k), None)
        numpy_row = r["impl"].startswith("numpy")
        fmt = lambda v, skip=numpy_row: "" if v is None or skip else f"{v:.2f}"  # noqa: E731
        print(
            f"| {r['model']} | {r['impl']} | {r['samples']} | {r['steps']} | {r['devices']} | "
            f"{r['compile_s']:.1f} | {r['run_s']:.2f} | {r['rate']:.3g} | {fmt(one)} | {fmt(many)} | {xla} | "
            f"{r['rss_MB']:.0f} |"
        )
    for r in rows:
        if "max_rel_diff_vs_mmjax" in r:
            print(
                f"check {r['impl']} N={r['samples']}: max relative difference of rms_z1 vs mmjax "
                f"{r['max_rel_diff_vs_mmjax']:.2e}"
            )


def print_row(r):
    print(json.dumps(r), flush=True)


if __name__ == "__main__":
    main()
