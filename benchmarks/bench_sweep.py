"""Sweep throughput and compile time: a sweep of P points × N samples against one Monte Carlo run of P·N samples.

The paper's scenario with ±20 % mass and inertia, RK4 at dt = 1 ms, SMC + NDO.
The sweep is a Latin hypercube over c1, k (1–20 /s) and the parameter
uncertainty scale (0.5–1.5), so gains and scales differ on every row. Both
runs use the same chunk size and the same total number of sample-steps; the
rates count the chunk calls only (compile time apart, no file I/O), as
`mmjax mc` and `mmjax sweep` report them.

Checks (printed, and the exit status is 1 if one fails):
- sweep sample-steps/s within 20 % of the Monte Carlo run's;
- compile time does not grow with the number of points (P = 4 vs P = --points),
  and each sweep traces its chunk function once, whatever the number of chunks.

    python benchmarks/bench_sweep.py                                  # the issue's sizes: 64 × 1024 × 10,000 (slow)
    python benchmarks/bench_sweep.py --samples 64 --steps 1000        # a reduced run; prints the extrapolation
"""

from __future__ import annotations

import argparse
import json
import sys
import time

PARAMS = ("m0", "m1", "m2", "J1", "J2")


def raw_config(points: int, samples: int, steps: int, chunk: int, dtype: str) -> dict:
    return {
        "run": {"name": "bench-sweep", "seed": 0},
        "simulation": {"horizon": steps * 1e-3, "transient": steps * 0.5e-3, "dtype": dtype},
        "mc": {"samples": samples, "chunk_size": chunk, "observers": ["ndo"]},
        "uncertainty": {"params": {k: {"dist": "uniform", "rel": 0.2} for k in PARAMS}},
        "output": {"record_every": 1},
        "sweep": {
            "design": "lhs",
            "points": points,
            "axes": [
                {"name": "c1", "range": [1.0, 20.0]},
                {"name": "k", "range": [1.0, 20.0]},
                {"name": "params", "range": [0.5, 1.5]},
            ],
        },
    }


def sweep_runner(points: int, samples: int, steps: int, chunk: int, dtype: str):
    """Compile a fresh (uncached) sweep chunk function; returns (info, run) with run() -> seconds for all chunks."""
    import jax

    import mmjax
    from mmjax import RunSpec, validate

    # the CLI's runtime (float64, XLA CPU flags, a device per core) before JAX starts; mmjax 0.1.0
    # (a --variant tree) applied it on import and has no configure()
    getattr(mmjax, "configure", lambda: None)()
    from mmjax.engine.rows import row_function
    from mmjax.jobs.sweep import make_sweep_plan

    plan = make_sweep_plan(RunSpec.from_config(validate(raw_config(points, samples, steps, chunk, dtype))))
    traces = []
    fn = row_function(plan.spec, "ndo", plan.in_axes, on_trace=lambda: traces.append(1))
    layout = plan.layout
    t = time.perf_counter()
    calls = [layout.call(g) for g in layout.groups(range(layout.n_chunks))]
    fn.lower(*plan.arguments(calls[0])).compile()
    info = {
        "points": points,
        "samples": samples,
        "steps": steps,
        "chunk": layout.chunk_size,
        "chunks": layout.n_chunks,
        "compile_s": time.perf_counter() - t,
        "traces": traces,
    }
    args = [plan.arguments(rows) for rows in calls]
    jax.block_until_ready(fn(*args[0]))  # warm (the first call after compiling)

    def run():
        t = time.perf_counter()
        for a in args:
            jax.block_until_ready(fn(*a))
        return time.perf_counter() - t

    return info, run


def mc_runner(total: int, steps: int, chunk: int, dtype: str):
    """One Monte Carlo run of `total` samples with the same chunk size; returns (info, run)."""
    import jax

    import mmjax
    from mmjax import RunSpec, validate

    # the CLI's runtime (float64, XLA CPU flags, a device per core) before JAX starts; mmjax 0.1.0
    # (a --variant tree) applied it on import and has no configure()
    getattr(mmjax, "configure", lambda: None)()
    from mmjax.engine.chunks import layout_for
    from mmjax.engine.rows import mc_arguments, row_function

    raw = raw_config(1, total, steps, chunk, dtype)
    del raw["sweep"]
    spec = RunSpec.from_config(validate(raw))
    layout = layout_for(total, chunk)
    t = time.perf_counter()
    calls = [layout.call(g) for g in layout.groups(range(layout.n_chunks))]
    fn = row_function(spec, "ndo").lower(*mc_arguments(spec, calls[0])).compile()
    info = {
        "samples": total,
        "steps": steps,
        "chunk": layout.chunk_size,
        "chunks": layout.n_chunks,
        "compile_s": time.perf_counter() - t,
    }
    args = [mc_arguments(spec, rows) for rows in calls]
    jax.block_until_ready(fn(*args[0]))

    def run():
        t = time.perf_counter()
        for a in args:
            jax.block_until_ready(fn(*a))
        return time.perf_counter() - t

    return info, run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=64, help="design points (default 64)")
    ap.add_argument("--samples", type=int, default=1024, help="samples per point (default 1024)")
    ap.add_argument("--steps", type=int, default=10_000, help="RK4 steps of 1 ms (default 10,000 = 10 s)")
    ap.add_argument("--chunk", type=int, default=1024, help="(point, sample) rows per compiled call (default 1024)")
    ap.add_argument("--few-points", type=int, default=4, help="the small sweep of the compile-time check (default 4)")
    ap.add_argument("--dtype", default="float64", choices=("float64", "float32"))
    ap.add_argument("--repeat", type=int, default=2, help="timed runs of each, alternating; the best counts")
    ap.add_argument("--json", help="also write the results here")
    a = ap.parse_args(argv)

    import jax

    import mmjax

    getattr(mmjax, "configure", lambda: None)()  # the CLI's runtime before JAX starts (0.1.0: on import)

    print(
        f"devices: {jax.devices()}; {a.points} points × {a.samples} samples × {a.steps} steps, chunk {a.chunk}, "
        f"{a.dtype}",
        flush=True,
    )
    few, _ = sweep_runner(a.few_points, a.samples, a.steps, a.chunk, a.dtype)
    print(
        f"sweep, {few['points']:>4} points: compile {few['compile_s']:6.2f} s, traces {len(few['traces'])}", flush=True
    )
    big, run_sweep = sweep_runner(a.points, a.samples, a.steps, a.chunk, a.dtype)
    mc, run_mc = mc_runner(a.points * a.samples, a.steps, a.chunk, a.dtype)
    # alternate the two runs and keep the best of each: load from other processes hits both alike
    times = {"sweep": [], "mc": []}
    for r in range(a.repeat):
        times["sweep"].append(run_sweep())
        times["mc"].append(run_mc())
        print(
            f"  repeat {r + 1}/{a.repeat}: sweep {times['sweep'][-1]:.2f} s, Monte Carlo {times['mc'][-1]:.2f} s",
            flush=True,
        )
    work = big["chunks"] * big["chunk"] * a.steps
    big.update(run_s=min(times["sweep"]), rate=work / min(times["sweep"]), traces=len(big["traces"]))
    few["traces"] = len(few["traces"])
    mc.update(run_s=min(times["mc"]), rate=mc["chunks"] * mc["chunk"] * a.steps / min(times["mc"]))
    print(
        f"sweep, {big['points']:>4} points: compile {big['compile_s']:6.2f} s, traces {big['traces']} "
        f"over {big['chunks']} chunks; run {big['run_s']:.2f} s, {big['rate']:.4g} sample-steps/s",
        flush=True,
    )
    print(
        f"Monte Carlo, {mc['samples']} samples: compile {mc['compile_s']:6.2f} s; run {mc['run_s']:.2f} s, "
        f"{mc['rate']:.4g} sample-steps/s",
        flush=True,
    )

    ratio = big["rate"] / mc["rate"]
    growth = big["compile_s"] / few["compile_s"]
    full = 64 * 1024 * 10_000
    checks = {
        "rate within 20 % of Monte Carlo": ratio >= 0.8,
        "compile time does not grow with points (≤ 1.25×)": growth <= 1.25,
        "one trace per sweep": big["traces"] == 1 and few["traces"] == 1,
    }
    print(f"sweep / Monte Carlo rate: {ratio:.3f}; compile {a.points} vs {a.few_points} points: {growth:.2f}×")
    print(
        f"extrapolated to 64 × 1024 × 10,000 = {full:.3g} sample-steps at this rate: "
        f"{full / big['rate'] / 60:.1f} min (sweep), {full / mc['rate'] / 60:.1f} min (Monte Carlo)"
    )
    for name, ok in checks.items():
        print(f"  {'PASS' if ok else 'FAIL'}  {name}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(
                {
                    "args": vars(a),
                    "few": few,
                    "sweep": big,
                    "mc": mc,
                    "ratio": ratio,
                    "compile_growth": growth,
                    "checks": checks,
                },
                f,
                indent=2,
            )
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
