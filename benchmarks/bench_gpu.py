"""Monte Carlo throughput on one accelerator: sample-steps per second of the engine's chunk at large N.

The paper's scenario with ±20 % mass and inertia (as `bench_mc.py`), the whole batch as one
chunk on the first device (on a GPU every sample is a thread; no sharding), float32 and
float64. For each size and dtype: compile seconds, the best of --repeat timed calls, the rate
and the device. Prepared for a GPU machine (the issue's aim: ≥ 1e9 sample-steps/s on one H100);
on a CPU it runs too, at a tiny size, as a check that nothing in the hot path assumes a CPU.

    python benchmarks/bench_gpu.py                              # N = 1e5 and 1e6, 1000 steps
    python benchmarks/bench_gpu.py --samples 64 --steps 20      # a CPU smoke run
    python benchmarks/bench_gpu.py --out results/bench_gpu.json

Writes a JSON with the rows when --out is given.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def measure(samples: int, steps: int, dtype: str, repeat: int) -> dict:
    import jax
    import numpy as np

    sys.path.insert(0, str(HERE))
    from bench_mc import config

    import mmjax
    from mmjax import RunSpec, validate

    # the CLI's runtime (float64, XLA CPU flags, a device per core) before JAX starts; mmjax 0.1.0
    # (a --variant tree) applied it on import and has no configure()
    getattr(mmjax, "configure", lambda: None)()
    from mmjax.engine.rows import mc_arguments, row_function

    spec = RunSpec.from_config(validate(config(samples, steps, dtype, "cart2link", samples)))
    device = jax.devices()[0]
    args = mc_arguments(spec, np.arange(samples))
    t = time.perf_counter()
    compiled = row_function(spec, "ndo").lower(*args).compile()  # sharded over the local devices, if several
    t_compile = time.perf_counter() - t
    metrics, _ = jax.block_until_ready(compiled(*args))  # warm
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t)
    rms = np.asarray(metrics["rms_z1"])
    return {
        "samples": samples,
        "steps": steps,
        "dtype": dtype,
        "device": str(device),
        "devices": jax.local_device_count(),
        "platform": device.platform,
        "compile_s": t_compile,
        "run_s": best,
        "rate": samples * steps / best,
        "finite_fraction": float(np.mean(np.isfinite(rms))),
        "median_rms_z1": float(np.nanmedian(rms)),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", help="write the rows as JSON here")
    args = ap.parse_args(argv)
    os.environ.setdefault("MMJAX_CPU_DEVICES", "1")  # on a CPU: one device, like one accelerator
    import mmjax

    getattr(mmjax, "configure", lambda: None)()  # the CLI's runtime before JAX starts (0.1.0: on import)

    rows = []
    for n in args.samples:
        for dtype in args.dtypes:
            r = measure(n, args.steps, dtype, args.repeat)
            rows.append(r)
            print(json.dumps(r), flush=True)
    print("\n| device | dtype | samples | steps | compile s | run s | sample-steps/s |\n|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['device']} | {r['dtype']} | {r['samples']} | {r['steps']} | {r['compile_s']:.1f} | "
            f"{r['run_s']:.3f} | {r['rate']:.3g} |"
        )
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
