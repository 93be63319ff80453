"""The worst-case search against random sampling of the same box, at equal rollouts and at 10x them.

The box of issue 31: the paper's scenario (default gains, SMC + NDO) with the five masses and inertias
±20 % (uniform) and a one-mode multisine of amplitude 2 on every channel, frequency in [0.5, 50] rad/s and
a free phase: 11 coordinates (5 masses, 3 frequencies, 3 phases). The target is ``rms_total_late``. For this
box the Monte Carlo distribution is uniform over the box, so random sampling of the box is plain Monte Carlo.

The search (`mmjax.worst_case`, ``worst.baseline = false`` so that its result comes from its own
evaluations) spends ``screen`` forward rollouts, ``starts × (steps + polish_steps)`` gradient rollouts
(reverse mode: each about 3–4 forward ones) and ``2·starts`` re-evaluations; *equal rollouts* counts a
gradient rollout as one, which favours random sampling. Random sampling draws that many box points, and
10x as many, with seeds 0..--repeats−1, and keeps the largest target (the configured law, the same
horizon).

    python benchmarks/worst_vs_random.py                        # 10 s horizon (the paper's), 5 s transient
    python benchmarks/worst_vs_random.py --horizon 2 --repeats 5 --out results/worst_vs_random.json

Prints one line per row (and writes them as JSON with --out); the wall times are of this machine.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def config(horizon: float, transient: float, seed: int) -> dict:
    return {
        "run": {"name": "worst_vs_random", "seed": seed},
        "simulation": {"horizon": horizon, "transient": transient},
        "mc": {"samples": 1024, "chunk_size": 256, "observers": ["ndo"], "failure": "rms_total_late > 1e-3"},
        "uncertainty": {
            "params": {k: {"dist": "uniform", "rel": 0.2} for k in ("m0", "m1", "m2", "J1", "J2")},
            "disturbance": {"multisine": {"modes": 1, "amplitude": [2.0, 2.0], "frequency": [0.5, 50.0]}},
        },
        "worst": {
            "metric": "rms_total_late",
            "starts": 16,
            "corner_starts": 2,
            "sobol_starts": 2,
            "steps": 40,
            "steps_per_call": 10,
            "learning_rate": 0.05,
            "polish_steps": 10,
            "polish_learning_rate": 0.01,
            "baseline": False,
        },
    }


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=float, default=10.0, help="s (default 10, the paper's)")
    ap.add_argument("--transient", type=float, default=None, help="s (default: half the horizon)")
    ap.add_argument("--repeats", type=int, default=3, help="random-sampling seeds per budget (default 3)")
    ap.add_argument("--out", type=Path, default=None, help="write the rows as JSON")
    args = ap.parse_args(argv)

    import numpy as np

    import mmjax
    from mmjax import RunSpec, validate

    getattr(mmjax, "configure", lambda: None)()  # the CLI's runtime (float64, a device per core)
    from mmjax.engine.box import UncertaintyBox
    from mmjax.search.worst_case import evaluate_points

    transient = args.horizon / 2 if args.transient is None else args.transient
    cfg = validate(config(args.horizon, transient, 0))
    spec = RunSpec.from_config(cfg)
    box = UncertaintyBox.of(spec)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        result = mmjax.worst_case(cfg, out=tmp, report=False)
        wall = time.perf_counter() - t
    a, w = result.data.attrs, cfg["worst"]
    S, screen = int(a["starts"]), int(a["screen"])
    gradient, forward = S * (w["steps"] + w["polish_steps"]), screen + 2 * S
    rollouts = gradient + forward
    seconds = {k[8:]: float(v) for k, v in a.items() if k.startswith("seconds_")}
    rows.append(
        {
            "method": "search",
            "rollouts": rollouts,
            "gradient_rollouts": gradient,
            "value": result.value,
            "origin": result.origin,
            "seconds": seconds,
            "wall_s": wall,
            "d": box.d,
        }
    )
    print(f"box: {box.d} coordinates {list(box.names)}; horizon {args.horizon:g} s, transient {transient:g} s")
    print(
        f"search: worst {result.value:.6g} (from {result.origin}) in {rollouts} rollouts ({screen} screen, "
        f"{gradient} gradient, {2 * S} re-evaluations); search {seconds.get('search', 0):.1f} s + compile "
        f"{seconds.get('search_compile', 0):.1f} s, whole run {wall:.0f} s"
    )
    for factor in (1, 10):
        n = factor * rollouts
        best = []
        for seed in range(args.repeats):
            u = np.random.default_rng([seed, 31]).uniform(size=(n, box.d))
            t = time.perf_counter()
            v = np.asarray(evaluate_points(spec, box, box.to_physical(u))["rms_total_late"])
            best.append(float(np.nanmax(v)))
            rows.append(
                {
                    "method": f"random x{factor}",
                    "rollouts": n,
                    "seed": seed,
                    "value": best[-1],
                    "wall_s": time.perf_counter() - t,
                }
            )
        print(
            f"random sampling, {factor}x the rollouts ({n}): best {', '.join(f'{b:.6g}' for b in best)} "
            f"(seeds 0..{args.repeats - 1}); search / median = {result.value / float(np.median(best)):.4f}"
        )
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
