"""Validation of `mmjax rare`: subset simulation and importance sampling against closed forms and plain Monte Carlo.

Prints a Markdown table (run by hand, not a test; docs/guide/rare-events.md carries its output):

- closed forms in standard normal space, a `LimitState` of numpy (no rollout), over ``--seeds`` seeds each:
  (a) two failure regions, |a·z| > 3.5 in 10 dimensions (‖a‖ = 1): P = 2·Φ(−3.5) = 4.65e-4 (a·z ~ N(0, 1));
  (b) a linear limit state at 1e-6, a·z > 4.7534 in 10 dimensions: P = Φ(−4.7534) = 1.00e-6;
  (d) a shell, |z|² > χ²_10 quantile 1 − 1e-5 in 10 dimensions: P = 1e-5, a failure domain no few Gaussians
  cover, where importance sampling must say "not converged" rather than give a wrong interval.
  Per method: the mean estimate over the seeds, its spread (std / mean) against the mean stated CoV, seed 0's
  estimate and interval, the mean rollouts, and how often the interval covers the truth (of the seeds that
  report one; "no estimate": importance sampling said "not converged");
- the ready config ``sweeps/rare_paper_mass20_payload.toml`` at two thresholds (P ≈ 1e-3 and ≈ 1e-4) with
  ``mmjax rare`` (method = both, seed 0) against plain Monte Carlo of the same config (``--mc-samples``
  samples, Clopper–Pearson interval; both thresholds counted from the one run).

Methods, as ``mmjax rare`` runs them: "subset" (1000 samples per level, p0 = 0.1), "IS alone" (cross-entropy
from N(0, I), 1000 samples per iteration, then 10^4 final samples), "IS after subset" (the mixture fitted to
subset simulation's failure samples, method = "both"; its rollouts exclude subset simulation's).

    python benchmarks/validate_rare.py                          # 40 seeds, 2·10^5 plain Monte Carlo samples
    python benchmarks/validate_rare.py --seeds 60 --mc-samples 1000000
    python benchmarks/validate_rare.py --no-loop                # the closed forms only (a few minutes)
    python benchmarks/validate_rare.py --no-closed --mc-samples 100000   # the ready config only
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
from scipy import stats

D = 10
A = np.ones(D) / math.sqrt(D)  # ‖a‖ = 1
BETA_1E6 = 4.7534
SHELL = stats.chi2(D).isf(1e-5)  # |z|² > SHELL: P = 1e-5
READY = Path(__file__).resolve().parents[1] / "sweeps" / "rare_paper_mass20_payload.toml"
THRESHOLDS = (6.39e-3, 6.56e-3)  # P ≈ 1.1e-3 and 1.1e-4 on the ready config (docs/guide/rare-events.md)


def limit_state(case: str):
    from mmjax.search.rare_event import LimitState

    def two_regions(z):
        y = np.abs(z @ A) / 3.5
        return {"y": y, "fail": y > 1}

    def linear(z):
        y = (z @ A) / BETA_1E6
        return {"y": y, "fail": y > 1}

    def shell(z):
        y = np.sum(z**2, 1) / SHELL
        return {"y": y, "fail": y > 1}

    return LimitState({"two": two_regions, "linear": linear, "shell": shell}[case], D)


TRUTH = {"two": 2 * stats.norm.sf(3.5), "linear": stats.norm.sf(BETA_1E6), "shell": 1e-5}
CASE_LABEL = {
    "two": "(a) two regions, \\|a·z\\| > 3.5, 10-d",
    "linear": "(b) linear, a·z > 4.7534, 10-d",
    "shell": "(d) shell, \\|z\\|² > χ²₁₀ quantile, 10-d",
}


def run_methods(case: str, seed: int) -> dict:
    """{method: {estimate, cov, ci_low, ci_high, rollouts, status}} of one seed (the `mmjax rare` defaults)."""
    from mmjax.search import rare_event as re

    out = {}
    g = limit_state(case)
    s = re.subset_simulation(g, 1000, 0.1, 12, seed)
    out["subset simulation"] = {**s, "rollouts": g.rollouts}
    for name, init in (("IS alone", None), ("IS after subset", "subset")):
        if init:
            zf = re.failure_samples(s["levels"])
            init = re.fit_mixture(zf, np.ones(len(zf)), 4, False, re.level_rng(seed, re.CLUSTER, re.START_LEVEL))
        g = limit_state(case)
        ce = re.cross_entropy(g, D, 1000, 0.1, 12, seed, init)
        r = re.importance_estimate(g, ce, 10000, seed, 0.95, ce["converged"], ce["reason"])
        out[name] = {**r, "rollouts": g.rollouts, "components": len(ce["pi"])}
    return out


def fmt(x: float, f: str = ".3e") -> str:
    return "–" if not np.isfinite(x) else format(x, f)


def closed_form_rows(seeds: int) -> list[str]:
    rows = []
    for case in ("two", "linear", "shell"):
        p = TRUTH[case]
        runs = [run_methods(case, s) for s in range(seeds)]
        for j, m in enumerate(runs[0]):
            rs = [r[m] for r in runs]
            est = np.array([float(r["estimate"]) for r in rs])
            ok = np.isfinite(est)
            cov = np.array([float(r["cov"]) for r in rs])[ok]
            cover = sum(float(r["ci_low"]) <= p <= float(r["ci_high"]) for r, o in zip(rs, ok, strict=True) if o)
            r0 = rs[0]
            spread = float(np.std(est[ok]) / np.mean(est[ok])) if ok.sum() > 1 else float("nan")
            label = f"{CASE_LABEL[case]}, P = {p:.3e}" if j == 0 else ""
            comp = f" ({np.mean([r['components'] for r in rs]):.1f} comp.)" if "components" in r0 else ""
            rows.append(
                f"| {label} | {m}{comp} | {fmt(np.mean(est[ok]) if ok.any() else np.nan)} "
                f"({fmt(spread, '.2f')} / {fmt(np.mean(cov) if len(cov) else np.nan, '.2f')}) | "
                f"{fmt(float(r0['estimate']))} [{fmt(float(r0['ci_low']))}, {fmt(float(r0['ci_high']))}] | "
                f"{np.mean([r['rollouts'] for r in rs]):,.0f} | {cover} of {int(ok.sum())}"
                f"{'' if ok.all() else f' ({int((~ok).sum())} no estimate)'} |"
            )
    return rows


def loop_rows(mc_samples: int, out: Path) -> list[str]:
    import mmjax
    from mmjax.analysis.failure import failure_probability

    rows = []
    t = time.perf_counter()
    mc = mmjax.monte_carlo(READY, samples=mc_samples, out=out / "mc", report=False, overwrite=True)
    mc_seconds = time.perf_counter() - t
    metrics = mc.metrics["ndo"]
    for thr in THRESHOLDS:
        spec = f"rms_total_late > {thr:g}"
        f = failure_probability(metrics, spec, 0.95, list(mc.channels.names))
        rows.append(
            f"| ready config, `{spec}` | plain Monte Carlo ({mc_seconds:.0f} s) | {f.p_hat:.3e} "
            f"({f.k} failures) | [{f.lo:.3e}, {f.hi:.3e}] | {f.n:,} | – |"
        )
        t = time.perf_counter()
        res = mmjax.rare_event(
            READY, out=out / f"rare_{thr:g}", overrides=[f"mc.failure={spec}"], report=False, overwrite=True
        )
        sec = time.perf_counter() - t
        for m, r in res.estimates.items():
            label = {"subset": "subset simulation", "importance": "IS after subset"}[m]
            overlap = "overlaps" if r["ci_low"] <= f.hi and f.lo <= r["ci_high"] else "is disjoint from"
            hit = "" if not np.isfinite(r["estimate"]) else f"; {overlap} plain MC's interval"
            rows.append(
                f"| | {label} | {fmt(r['estimate'])} (CoV {fmt(r['cov'], '.2f')}) | "
                f"[{fmt(r['ci_low'])}, {fmt(r['ci_high'])}] | {r['rollouts']:,} | "
                f"{r['status'][:90]}{hit} |"
            )
        rows.append(f"| | (both: {res.agreement}, {sec:.0f} s) | | | | |")
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=40, help="seeds of each closed-form case (default 40)")
    ap.add_argument("--mc-samples", type=int, default=200_000, help="plain Monte Carlo samples of the ready config")
    ap.add_argument("--no-loop", action="store_true", help="the closed forms only")
    ap.add_argument("--no-closed", action="store_true", help="the ready config only")
    ap.add_argument("--out", default="results/validate_rare", help="folder of the ready config's runs")
    args = ap.parse_args()
    import mmjax

    mmjax.configure()
    if not args.no_closed:
        t = time.perf_counter()
        print(
            "| case | method | estimate (mean over seeds: spread / mean CoV) | seed 0: estimate [95 % interval] | "
            "rollouts (mean) | intervals covering the truth |"
        )
        print("|---|---|---:|---:|---:|---:|")
        for row in closed_form_rows(args.seeds):
            print(row, flush=True)
        print(f"\nclosed forms: {args.seeds} seeds each, {time.perf_counter() - t:.0f} s\n")
    if not args.no_loop:
        print("| case | method | estimate | 95 % interval | rollouts | status |")
        print("|---|---|---:|---:|---:|---|")
        for row in loop_rows(args.mc_samples, Path(args.out)):
            print(row, flush=True)


if __name__ == "__main__":
    main()
