"""Elementwise operations per sample-step of the Monte Carlo chunk, counted in XLA's optimized HLO.

Compiles the engine's chunk function (`mmjax.engine.rows.row_function`, the paper's scenario
with ±20 % mass and inertia as in `bench_mc.py`) for one device, finds the time-step loop (the
`while` whose trip count is the number of steps) and counts every arithmetic instruction its
body executes, fusions and nested computations included, weighted by the number of elements it
produces, divided by the chunk size: the operations one sample costs per time step. Ops on
shared values (the reference, the time) cost 1/chunk each. Transcendentals (sin, cos, tanh,
exp, log, ...) are listed apart; the float64 sin/cos of `mmjax.core.fastmath` are polynomials,
so they appear as arithmetic (count `round-nearest-even`: one per float64 sincos).

    python benchmarks/hlo_ops.py                        # float64 and float32, cart2link
    python benchmarks/hlo_ops.py --dtypes float64 --model diffdrive2link --top 30
    python benchmarks/hlo_ops.py --json results/hlo_ops.json
    python benchmarks/hlo_ops.py --tune                 # the tuning loss and its gradients instead

``--tune`` counts the loops of the ready tuning config (sweeps/tune_paper_mass20_payload_multisine.toml,
its training batch, a 97-step horizon): the forward rollout of the loss, and the time-step loops of
a reverse-mode gradient (the adjoint's forward pass and its backward pass, one step's VJP each) and of
a forward-mode one (one tangent per tuned scalar), per sample-step, with the number of fused kernels
each step runs. Their sum over the forward rollout's count is what the gradient costs in operations.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

# instructions that move, view or package data without arithmetic
NON_ARITHMETIC = {
    "parameter",
    "constant",
    "get-tuple-element",
    "tuple",
    "bitcast",
    "broadcast",
    "copy",
    "fusion",
    "slice",
    "dynamic-slice",
    "dynamic-update-slice",
    "concatenate",
    "reshape",
    "transpose",
    "iota",
    "while",
    "call",
    "conditional",
    "custom-call",
    "after-all",
    "pad",
    "gather",
    "scatter",
    "reverse",
    "copy-start",
    "copy-done",
    "bitcast-convert",
    "partition-id",
    "replica-id",
    "opt-barrier",
}
TRANSCENDENTAL = {
    "sine",
    "cosine",
    "tanh",
    "exponential",
    "exponential-minus-one",
    "log",
    "log-plus-one",
    "sqrt",
    "rsqrt",
    "cbrt",
    "power",
    "atan2",
    "logistic",
    "erf",
    "tan",
}

_COMP = re.compile(r"^(?:ENTRY )?%(\S+) \(.*\{$")
_INSTR = re.compile(r"^\s*(?:ROOT )?%\S+ = (\(.*?\)|\S+) ([a-z][a-z0-9\-]*)\(")
_SHAPE = re.compile(r"[a-z]+\d*\[([0-9,]*)\]")
_CALLS = re.compile(r"(?:calls|to_apply|body|condition|branch_computations)=\{?%([\w.\-]+)")
_TRIP = re.compile(r'"known_trip_count":\{"n":"(\d+)"\}')


def computations(text: str) -> dict[str, list[str]]:
    """{name: instruction lines} of an HLO module's text."""
    comps, cur = {}, None
    for line in text.splitlines():
        m = _COMP.match(line)
        if m:
            cur = comps.setdefault(m.group(1), [])
        elif line.startswith("}"):
            cur = None
        elif cur is not None and " = " in line:
            cur.append(line)
    return comps


def _elements(shape: str) -> int:
    """Elements an instruction produces (a tuple: all of its parts)."""
    total = 0
    for dims in _SHAPE.findall(shape):
        n = 1
        for d in dims.split(","):
            if d:
                n *= int(d)
        total += n
    return total


def count_ops(comps: dict, name: str, counts: collections.Counter, weight: int = 1) -> None:
    """Add the element-weighted arithmetic of computation `name` (and what it calls) to `counts`."""
    for line in comps[name]:
        m = _INSTR.match(line)
        if not m:
            continue
        shape, op = m.groups()
        if op not in NON_ARITHMETIC:
            counts[op] += weight * _elements(shape)
        trip = _TRIP.search(line)
        for callee in _CALLS.findall(line):
            if callee in comps:
                # a nested loop's body runs trip-count times; a fusion's computation once per call
                count_ops(comps, callee, counts, weight * (int(trip.group(1)) if op == "while" and trip else 1))


def step_loop(text: str, comps: dict, n_steps: int) -> str:
    """The body of the time-step `while` (trip count n_steps)."""
    for line in text.splitlines():
        if " while(" in line:
            trip = _TRIP.search(line)
            if trip and int(trip.group(1)) == n_steps:
                return re.search(r"body=%([\w.\-]+)", line).group(1)
    raise RuntimeError(f"no while loop with trip count {n_steps} in the HLO")


def hlo_of_chunk(dtype: str, model: str, chunk: int, steps: int) -> str:
    sys.path.insert(0, str(HERE))
    from bench_mc import config

    import mmjax
    from mmjax import RunSpec, validate

    # the CLI's runtime (float64, XLA CPU flags, a device per core) before JAX starts; mmjax 0.1.0
    # (a --variant tree) applied it on import and has no configure()
    getattr(mmjax, "configure", lambda: None)()
    from mmjax.engine.rows import mc_arguments, row_function

    spec = RunSpec.from_config(validate(config(chunk, steps, dtype, model, chunk)))
    rows = __import__("numpy").arange(chunk)
    return row_function(spec, "ndo").lower(*mc_arguments(spec, rows)).compile().as_text()


def ops_per_sample_step(dtype: str, model: str = "cart2link", chunk: int = 256, steps: int = 97) -> dict:
    """{"total", "arithmetic", "transcendental", "sincos64", "by_op"} per sample-step."""
    text = hlo_of_chunk(dtype, model, chunk, steps)
    comps = computations(text)
    counts: collections.Counter = collections.Counter()
    count_ops(comps, step_loop(text, comps, steps), counts)
    per = {op: n / chunk for op, n in counts.most_common()}
    trans = sum(v for op, v in per.items() if op in TRANSCENDENTAL)
    return {
        "dtype": dtype,
        "model": model,
        "total": sum(per.values()),
        "transcendental": trans,
        "arithmetic": sum(per.values()) - trans,
        "sincos64": per.get("round-nearest-even", 0.0),
        "by_op": per,
    }


def _fusions(comps: dict, name: str) -> int:
    """Kernels one iteration of loop body `name` runs (its top-level fusions)."""
    return sum(1 for line in comps[name] if (m := _INSTR.match(line)) and m.group(2) == "fusion")


def tuning_loops(steps: int = 97) -> list[dict]:
    """[{"program", "loop", "ops", "fusions"}] per sample-step for the time-step loops (trip count `steps`)
    of the ready tuning config's forward loss, reverse-mode and forward-mode value-and-gradient."""
    import dataclasses

    import jax

    sys.path.insert(0, str(HERE))
    from bench_tune import tuning_batch

    from mmjax.search.tuning import loss_fn, value_and_grad

    b = tuning_batch(sets=[f"tune.horizon={steps / 1000}", f"tune.transient={steps / 2000}", "simulation.dt=0.001"])
    base, batch = b.problem, b.cfg["tune"]["train_samples"]
    args = (b.theta0, b.gains0, b.scenarios, b.ref)
    programs = {  # the batch as arguments, as `mmjax tune` passes it
        "forward rollout": (lambda *a: loss_fn(dataclasses.replace(base, mode="forward"), *a)[0]),
        "reverse mode": value_and_grad(base, "reverse"),
        "forward mode": value_and_grad(base, "forward"),
    }
    rows = []
    for program, f in programs.items():
        text = jax.jit(f).lower(*args).compile().as_text()
        comps = computations(text)
        bodies = [
            re.search(r"body=%([\w.\-]+)", line).group(1)
            for line in text.splitlines()
            if " while(" in line and (t := _TRIP.search(line)) and int(t.group(1)) == steps
        ]
        loops = []
        for body in bodies:
            counts: collections.Counter = collections.Counter()
            count_ops(comps, body, counts)
            loops.append(
                {
                    "program": program,
                    "loop": "",
                    "ops": sum(counts.values()) / batch,
                    "fusions": _fusions(comps, body),
                    "samples": batch,
                }
            )
        if program == "reverse mode":  # the adjoint's two passes: the backward one does more
            loops.sort(key=lambda r: r["ops"])
            for r, name in zip(loops, ("adjoint forward pass", "adjoint backward pass"), strict=True):
                r["loop"] = name
        rows += loops
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dtypes", nargs="+", default=["float64", "float32"])
    ap.add_argument("--model", default="cart2link")
    ap.add_argument("--chunk", type=int, default=256)
    ap.add_argument("--top", type=int, default=12, help="list the most frequent ops")
    ap.add_argument("--json", help="write the counts here")
    ap.add_argument("--tune", action="store_true", help="count the tuning loss and its gradients instead")
    args = ap.parse_args(argv)
    os.environ.setdefault("MMJAX_CPU_DEVICES", "1")
    import mmjax

    getattr(mmjax, "configure", lambda: None)()  # the CLI's runtime before JAX starts (0.1.0: on import)

    if args.tune:
        rows = tuning_loops()
        fwd = rows[0]["ops"]
        for r in rows:
            print(
                f"{r['program']:>15} {r['loop']:>22}: {r['ops']:5.0f} ops per sample-step "
                f"({r['ops'] / fwd:.2f}x the forward rollout's), {r['fusions']} kernels per step"
            )
        for program in ("reverse mode", "forward mode"):
            total = sum(r["ops"] for r in rows if r["program"] == program)
            print(f"{program}: {total:.0f} ops per sample-step in all, {total / fwd:.2f}x the forward rollout's")
        if args.json:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps(rows, indent=2))
        return

    rows = [ops_per_sample_step(d, args.model, args.chunk) for d in args.dtypes]
    for r in rows:
        top = ", ".join(f"{op} {v:.0f}" for op, v in list(r["by_op"].items())[: args.top])
        print(
            f"{r['model']} {r['dtype']}: {r['total']:.0f} elementwise ops per sample-step "
            f"({r['transcendental']:.0f} transcendental, {r['sincos64']:.0f} float64 sincos polynomials)\n"
            f"  {top}"
        )
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
