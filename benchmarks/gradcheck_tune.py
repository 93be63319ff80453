"""Gradient check figure of the tuning loss: reverse and forward mode against central finite differences.

cart2link with the uncertainty of the ready config (±20 % mass and inertia, payload 0–1 kg, paper
disturbance + random multi-sine), the tanh law, float64, every gain tuned per channel (c1, k, h, η,
φ, L0: 18 scalars), an objective with every term on (late tracking, effort, chattering, observer
error, CVaR, the active peak-torque hinge), at a point θ away from the start. For each scalar the
relative error |g − g_FD| / |g_FD| of both modes, for central differences with several steps ε
(the error is smallest where truncation, O(ε²), meets round-off, O(1e-16/ε)).

    python benchmarks/gradcheck_tune.py [--horizon 1.0] [--samples 4] [--out results/gradcheck]

Writes gradcheck_tune.png and gradcheck_tune.json into --out.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HERE = Path(__file__).resolve().parent
CONFIG = HERE.parent / "sweeps" / "tune_paper_mass20_payload_multisine.toml"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=float, default=1.0)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--out", default="results/gradcheck")
    args = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from jax.flatten_util import ravel_pytree

    import mmjax
    from mmjax import RunSpec, validate

    # the CLI's runtime (float64, XLA CPU flags, a device per core) before JAX starts; mmjax 0.1.0
    # (a --variant tree) applied it on import and has no configure()
    getattr(mmjax, "configure", lambda: None)()
    from mmjax.config import apply_overrides, load_config
    from mmjax.engine.sampling import draw_samples
    from mmjax.search.tuning import loss_fn, make_problem, make_reference, value_and_grad

    H = args.horizon
    raw = apply_overrides(
        load_config(CONFIG),
        [
            "controller.switching=tanh",
            f"simulation.horizon={H}",
            f"simulation.transient={H / 2}",
            'tune.gains=["c1", "k", "h", "eta", "phi", "L0"]',
            f"tune.horizon={H}",
            f"tune.transient={H / 2}",
            "tune.rho=1e-6",
            "tune.chattering_weight=0.1",
            "tune.obs_error_weight=1e-3",
            "tune.peak_tau_limit=0.9",
            "tune.peak_tau_weight=10.0",
            "tune.cvar_level=0.5",
            "simulation.dtype=float64",
        ],
    )
    cfg = validate(raw)
    problem = make_problem(RunSpec.from_config(cfg))
    plan = RunSpec.from_config(cfg)
    scen, _ = draw_samples(plan, jnp.arange(args.samples, dtype=jnp.int32))
    g0 = plan.params
    ref = make_reference(problem, g0, scen)
    names = problem.param.names
    channels = plan.model.channels
    theta = {g: 0.1 * jnp.sin(jnp.arange(3.0) + i) for i, g in enumerate(names)}
    flat, unravel = ravel_pytree(theta)
    labels = [f"{g}[{c}]" for g in names for c in channels]
    f = jax.jit(jax.vmap(lambda x: loss_fn(problem, unravel(x), g0, scen, ref)[0]))
    grads = {}
    for mode in ("reverse", "forward"):
        _, g = jax.jit(value_and_grad(problem, mode))(theta, g0, scen, ref)
        grads[mode] = np.asarray(ravel_pytree(g)[0])
    eye = jnp.eye(flat.size)
    result = {"labels": labels, "grad": {m: v.tolist() for m, v in grads.items()}, "fd": {}, "rel_err": {}}
    eps_list = [1e-3, 1e-4, 1e-5, 1e-6]
    for eps in eps_list:
        v = np.asarray(f(jnp.concatenate([flat + eps * eye, flat - eps * eye])))
        fd = (v[: flat.size] - v[flat.size :]) / (2 * eps)
        result["fd"][str(eps)] = fd.tolist()
        result["rel_err"][str(eps)] = {m: (np.abs(g - fd) / np.abs(fd)).tolist() for m, g in grads.items()}
    best = {m: np.min([result["rel_err"][str(e)][m] for e in eps_list], axis=0) for m in grads}
    result["best_rel_err"] = {m: v.tolist() for m, v in best.items()}

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 4.2), gridspec_kw=dict(width_ratios=[2.2, 1]))
    x = np.arange(len(labels))
    for j, mode in enumerate(grads):
        ax.bar(x + (j - 0.5) * 0.4, best[mode], 0.4, label=f"{mode} mode", color=f"C{j}")
    ax.set_yscale("log")
    ax.set_xticks(x, labels, rotation=60, fontsize=8)
    ax.set_ylabel("relative error vs central FD (best ε)")
    ax.set_title(f"gradient of the tuning loss, cart2link, tanh law, float64, {args.samples} samples, {H} s")
    ax.axhline(1e-4, color="k", ls="--", lw=0.8, label="test tolerance 1e-4")
    ax.grid(True, axis="y", which="both", alpha=0.3)
    ax.legend(fontsize=8)
    for j, mode in enumerate(grads):
        med = [np.median(result["rel_err"][str(e)][mode]) for e in eps_list]
        mx = [np.max(result["rel_err"][str(e)][mode]) for e in eps_list]
        style = dict(color=f"C{j}", ms=10 - 5 * j, mfc="none" if j == 0 else f"C{j}")
        ax2.loglog(eps_list, med, "o-", label=f"{mode}: median", **style)
        ax2.loglog(eps_list, mx, "s--", label=f"{mode}: max", **style)
    ax2.set_title("both modes agree to round-off (markers overlap)", fontsize=9)
    ax2.set_xlabel("finite-difference step ε (in log-gain)")
    ax2.set_ylabel("relative error over the 18 gains")
    ax2.grid(True, which="both", alpha=0.3)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "gradcheck_tune.png", dpi=130)
    (out / "gradcheck_tune.json").write_text(json.dumps(result, indent=2))
    for lab, r, fw in zip(labels, best["reverse"], best["forward"], strict=True):
        print(f"{lab:>12}: reverse {r:.2e}  forward {fw:.2e}")
    print(f"wrote {out / 'gradcheck_tune.png'}")


if __name__ == "__main__":
    main()
