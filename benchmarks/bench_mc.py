"""Monte Carlo throughput: mmjax (JAX, vmap + scan) against a plain NumPy batched RK4.

The paper's scenario with ±20 % mass and inertia perturbations, RK4 at
dt = 1 ms. For each batch size and dtype: sample-steps per second (compile
time apart), compile time, peak memory of the compiled program (XLA's
memory analysis: arguments + outputs + temporaries), and, in the same run,
the NumPy baseline of `numpy_baseline.py` on the same samples, with the
ratio. mmjax runs N samples as the engine does, one chunk per device per
call (BENCH_CHUNK samples, default 256; the compiled program and its memory
depend on the chunk, not on N or the number of steps); NumPy runs all N at
once, its fastest way.
Each configuration runs in its own process so peak RSS is its own.

    python benchmarks/bench_mc.py                    # the issue's sizes (slow: minutes)
    python benchmarks/bench_mc.py --steps 2000 --samples 1024 4096
    python benchmarks/bench_mc.py --devices 2        # one XLA CPU device per core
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


def config(samples: int, steps: int, dtype: str, model: str = "cart2link", chunk: int | None = None):
    raw = {
        "model": {"name": model},
        "simulation": {"horizon": steps * 1e-3, "transient": steps * 0.5e-3, "dtype": dtype},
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

    from mmjax import RunSpec, validate
    from mmjax.engine.runner import layout_for, mc_arguments, row_function

    spec = RunSpec.from_config(validate(config(samples, steps, dtype, model, CHUNK)))
    layout = layout_for(samples, spec.config["mc"]["chunk_size"])
    t = time.perf_counter()
    calls = [layout.call(g) for g in layout.groups(range(layout.n_chunks))]  # one chunk per device, as the runner
    compiled = row_function(spec, "ndo").lower(*mc_arguments(spec, calls[0])).compile()
    t_compile = time.perf_counter() - t
    mem = compiled.memory_analysis()
    peak = None
    if mem is not None:
        peak = mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes
    jax.block_until_ready(compiled(*mc_arguments(spec, calls[0])))  # warm
    t = time.perf_counter()
    parts = [compiled(*mc_arguments(spec, rows)) for rows in calls]
    parts = jax.block_until_ready(parts)
    t_run = time.perf_counter() - t
    metrics, draws = jax.tree.map(lambda *x: np.concatenate(x)[:samples], *parts)
    out = {
        "impl": f"mmjax {dtype}",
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
    if model == "cart2link":
        np.save(HERE / f".rms_{samples}_{dtype}.npy", np.asarray(metrics["rms_z1"]))
        np.save(HERE / f".draws_{samples}.npy", np.stack([np.asarray(draws[f"param_{k}"]) for k in PARAMS], 1))
    return out


def measure_numpy(samples: int, steps: int, dtype: str) -> dict:
    import numpy as np

    sys.path.insert(0, str(HERE))
    import numpy_baseline

    from mmjax import RunSpec, validate
    from mmjax.core.models import CART2LINK

    draws = np.load(HERE / f".draws_{samples}.npy")  # the same samples mmjax drew
    nominal = {
        f: float(getattr(CART2LINK.nominal, f)) for f in ("m0", "m1", "m2", "l1", "l2", "lc1", "lc2", "J1", "J2", "g")
    }
    true = {k: np.full(samples, v) for k, v in nominal.items()}
    true.update({k: draws[:, i] for i, k in enumerate(PARAMS)})
    g = RunSpec.from_config(validate()).gains
    gains = {k: float(np.asarray(getattr(g, k))[0]) for k in ("c1", "k", "h", "eta", "phi")}
    gains["L0"] = np.asarray(g.L0).tolist()
    t = time.perf_counter()
    rms = numpy_baseline.run(true, nominal, gains, steps, dtype=np.dtype(dtype).type)
    t_run = time.perf_counter() - t
    ref = np.load(HERE / f".rms_{samples}_{dtype}.npy")
    return {
        "impl": f"numpy {dtype}",
        "samples": samples,
        "steps": steps,
        "compile_s": 0.0,
        "run_s": t_run,
        "rate": samples * steps / t_run,
        "xla_peak_MB": None,
        "rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "max_rel_diff_vs_mmjax": float(np.max(np.abs(rms - ref) / np.abs(ref))),
        "devices": 1,
    }


def child(kind, samples, steps, dtype, model, devices):
    env = dict(os.environ)
    if devices > 1:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    cmd = [sys.executable, __file__, "--child", kind, str(samples), str(steps), dtype, model]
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
    ap.add_argument("--child", nargs=5, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        kind, samples, steps, dtype, model = args.child
        fn = measure_jax if kind == "jax" else measure_numpy
        res = fn(int(samples), int(steps), dtype, model) if kind == "jax" else fn(int(samples), int(steps), dtype)
        print(json.dumps(res))
        return
    rows = []
    for model in args.models:
        for n in args.samples:
            for dtype in args.dtypes:
                r = child("jax", n, args.steps, dtype, model, args.devices)
                r["model"] = model
                rows.append(r)
                if model == "cart2link" and not args.no_numpy:
                    b = child("numpy", n, args.steps, dtype, model, 1)
                    b["model"] = model
                    r["vs_numpy"] = r["rate"] / b["rate"]
                    rows.append(b)
                print_row(rows[-1] if args.no_numpy or model != "cart2link" else r)
                if model == "cart2link" and not args.no_numpy:
                    print_row(rows[-1])
    print()
    head = "| model | impl | samples | steps | devices | compile s | run s | sample-steps/s | × NumPy | XLA peak MB |"
    print(head + " RSS MB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        xla = "" if r["xla_peak_MB"] is None else f"{r['xla_peak_MB']:.1f}"
        ratio = f"{r['vs_numpy']:.2f}" if "vs_numpy" in r else ""
        print(f"| {r['model']} | {r['impl']} | {r['samples']} | {r['steps']} | {r['devices']} | {r['compile_s']:.1f} | "
              f"{r['run_s']:.2f} | {r['rate']:.3g} | {ratio} | {xla} | {r['rss_MB']:.0f} |")  # fmt: skip
    for r in rows:
        if "max_rel_diff_vs_mmjax" in r:
            print(f"check {r['impl']} N={r['samples']}: max relative difference of rms_z1 vs mmjax "
                  f"{r['max_rel_diff_vs_mmjax']:.2e}")  # fmt: skip


def print_row(r):
    print(json.dumps(r), flush=True)


if __name__ == "__main__":
    main()
