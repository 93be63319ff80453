"""Gradient-step cost of `mmjax tune`: reverse vs forward mode, against a forward rollout of the same batch.

On the ready config (sweeps/tune_paper_mass20_payload_multisine.toml: cart2link, ±20 % mass and
inertia, payload 0–1 kg, paper disturbance + random multi-sine) and its training batch and horizon:

- seconds (wall and CPU) of one forward loss evaluation (the rollouts of the batch), of one
  reverse-mode value-and-gradient (the checkpointed adjoint at the config's `checkpoint_every`, "auto":
  every carry kept within 4 MiB per sample, and at segments of 100 steps) and of
  one forward-mode one (``jax.jacfwd``: one tangent per tuned scalar), for the ready config's tuned
  gains per channel (9 scalars), shared across channels (3) and with c1 added (12); the ratio
  gradient / forward rollout;
- memory of a gradient over a 10,000-step rollout (the full 10 s at dt = 1 ms): XLA's compiled
  memory analysis (temporaries) for reverse mode without and with checkpointing, and forward mode.

    python benchmarks/bench_tune.py                     # the ready config's batch and horizon
    python benchmarks/bench_tune.py --samples 8 --horizon 2 --repeat 3
    python benchmarks/bench_tune.py --skip-memory

Writes results/bench_tune.json and prints a table. Timings are the best of --repeat runs
after compilation; on a shared machine, rerun for stable numbers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
CONFIG = HERE.parent / "sweeps" / "tune_paper_mass20_payload_multisine.toml"


def _time(f, repeat):
    """Best wall and CPU (process) seconds of `repeat` calls after a warm-up call. CPU time is the
    honest measure on a shared machine: other processes inflate the wall time, not this one's CPU time."""
    import jax

    jax.block_until_ready(f())
    wall = cpu = float("inf")
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        jax.block_until_ready(f())
        wall, cpu = min(wall, time.perf_counter() - t), min(cpu, time.process_time() - c)
    return wall, cpu


def tuning_batch(config=CONFIG, sets=(), samples: int | None = None):
    """The tuning config with overrides `sets`, batched as `mmjax tune` batches its training samples:
    a namespace of cfg, problem, gains0, scenarios (`SharedBatch` of the first
    `samples`, default tune.train_samples), ref (the loss normalizers) and theta0."""
    import types

    import jax
    import jax.numpy as jnp

    import mmjax
    from mmjax import RunSpec, validate

    # the CLI's runtime (float64, XLA CPU flags, a device per core) before JAX starts; mmjax 0.1.0
    # (a --variant tree) applied it on import and has no configure()
    getattr(mmjax, "configure", lambda: None)()
    from mmjax.config import apply_overrides, load_config
    from mmjax.engine.sampling import SharedBatch, draw_samples
    from mmjax.search.tuning import make_problem, make_reference

    cfg = validate(apply_overrides(load_config(config), list(sets)))
    plan = RunSpec.from_config(cfg)
    idx = jnp.arange(samples or cfg["tune"]["train_samples"], dtype=jnp.int32)
    scen = SharedBatch.of(jax.jit(lambda i: draw_samples(plan, i))(idx)[0])
    problem = make_problem(plan)
    g0 = plan.params
    return types.SimpleNamespace(
        cfg=cfg,
        problem=problem,
        gains0=g0,
        scenarios=scen,
        ref=make_reference(problem, g0, scen),
        theta0=problem.param.init(g0),
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(CONFIG))
    ap.add_argument("--samples", type=int, help="training batch (default: the config's tune.train_samples)")
    ap.add_argument("--horizon", type=float, help="training horizon in s (default: the config's tune.horizon)")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--skip-memory", action="store_true")
    ap.add_argument("--out", default="results/bench_tune.json")
    args = ap.parse_args(argv)

    import jax

    from mmjax.search.tuning import loss_fn, make_reference, value_and_grad

    overrides = []
    if args.samples:
        overrides.append(f"tune.train_samples={args.samples}")
    if args.horizon:
        overrides += [f"tune.horizon={args.horizon}", f"tune.transient={args.horizon / 2}"]
    batch = tuning_batch(args.config, overrides)
    cfg, base, g0, scen, ref, th = batch.cfg, batch.problem, batch.gains0, batch.scenarios, batch.ref, batch.theta0
    spec = cfg["tune"]
    report = {
        "config": args.config,
        "samples": spec["train_samples"],
        "horizon_s": spec["horizon"],
        "steps": round(spec["horizon"] / cfg["simulation"]["dt"]),
        "tuned": spec["gains"],
        "checkpoint_every": spec["checkpoint_every"],
        "device": str(jax.devices()[0]),
        "timing": {},
    }

    t = time.perf_counter()
    fwd = jax.jit(lambda th: loss_fn(dataclasses.replace(base, mode="forward"), th, g0, scen, ref)[0])
    fwd(th).block_until_ready()
    c_fwd = time.perf_counter() - t
    # tuned sets: the ready config's (per channel), fewer (shared across channels), more (+ c1)
    sets = [(tuple(spec["gains"]), True), (tuple(spec["gains"]), False), (("c1", *spec["gains"]), True)]
    fns = {}
    for names, per_channel in sets:
        prob = dataclasses.replace(base, param=dataclasses.replace(base.param, names=names, per_channel=per_channel))
        th_p = prob.param.init(g0)
        n_par = sum(x.size for x in jax.tree_util.tree_leaves(th_p))
        # reverse mode at the config's checkpoint_every ("auto": every carry within its memory budget),
        # at segments of 100 steps, and forward mode
        variants = [
            ("reverse", prob),
            ("reverse_segments_100", dataclasses.replace(prob, checkpoint_every=100)),
            ("forward", prob),
        ]
        for mode, p in variants:
            t = time.perf_counter()
            vg = jax.jit(value_and_grad(p, mode.split("_")[0]))
            jax.block_until_ready(vg(th_p, g0, scen, ref))
            fns[(mode, n_par)] = (
                lambda vg=vg, th=th_p: vg(th, g0, scen, ref),
                time.perf_counter() - t,
                names,
                per_channel,
            )
            print(f"compiled {mode} mode, {n_par} scalars ({time.perf_counter() - t:.1f} s)", flush=True)
    # interleaved rounds, so that a load change on a shared machine hits every variant alike
    best = {k: (float("inf"), float("inf")) for k in [("forward_rollout", 0), *fns]}
    for _ in range(args.repeat):
        for key in best:
            f = (lambda: fwd(th)) if key[0] == "forward_rollout" else fns[key][0]
            w, c = _time(f, 1)
            best[key] = (min(best[key][0], w), min(best[key][1], c))
    w0, c0 = best[("forward_rollout", 0)]
    report["timing"]["forward_rollout"] = {"wall_s": w0, "cpu_s": c0, "compile_s": c_fwd}
    print(f"forward rollout of the batch: {w0:.3f} s wall, {c0:.3f} s CPU (compile {c_fwd:.1f} s)")
    for (mode, n_par), (_, comp, names, per_channel) in fns.items():
        w, c = best[(mode, n_par)]
        report["timing"][f"{mode}_{n_par}_params"] = {
            "wall_s": w,
            "cpu_s": c,
            "ratio_wall": w / w0,
            "ratio_cpu": c / c0,
            "compile_s": comp,
            "n_params": n_par,
            "gains": list(names),
            "per_channel": per_channel,
        }
        print(
            f"{mode:>20} mode, {n_par:2d} tuned scalars: {w:.3f} s wall, {c:.3f} s CPU per gradient = "
            f"{c / c0:.2f}x the forward rollout's CPU time ({w / w0:.2f}x wall)"
        )

    if not args.skip_memory:
        # a gradient over the full 10 s (10,000 steps) for one sample: compiled temporaries
        long = dataclasses.replace(base, system=dataclasses.replace(base.system, n_steps=10_000, transient_steps=5_000))
        one = tuning_batch(args.config, overrides, samples=1).scenarios
        ref1 = make_reference(long, g0, one)
        th = long.param.init(g0)
        mem = {}
        for name, mode, ck in [
            ("reverse_one_segment", "reverse", 0),
            ("reverse_checkpoint_100", "reverse", 100),
            ("reverse_every_carry", "reverse", 1),
            ("reverse_auto", "reverse", "auto"),
            ("forward", "forward", 0),
        ]:
            prob = dataclasses.replace(long, mode=mode, checkpoint_every=ck)
            t = time.perf_counter()
            compiled = jax.jit(value_and_grad(prob)).lower(th, g0, one, ref1).compile()
            ma = compiled.memory_analysis()
            mem[name] = {"temp_bytes": int(ma.temp_size_in_bytes), "compile_s": time.perf_counter() - t}
            print(
                f"memory of a 10,000-step gradient, {name}: {ma.temp_size_in_bytes / 2**20:.2f} MiB temporaries",
                flush=True,
            )
        report["memory_10000_steps_one_sample"] = mem

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
