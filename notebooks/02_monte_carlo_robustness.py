# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 2. Monte Carlo robustness: how often does the controller miss its spec?
#
# One nominal run says nothing about the plant you will actually get. Here the paper's
# scenario is run over many perturbed plants (`sweeps/mc_paper_mass20_payload_multisine.toml`):
# every mass and inertia ±20 % (uniform), a 0–1 kg payload at the end effector, and a random
# three-mode multi-sine disturbance (0–0.5 per channel, 0.5–5 rad/s) on top of
# 5 + 0.15 sin t. The controller always keeps the nominal model. A sample **fails** when
# `rms_total_late > 1e-3`: the RMS of the tracking-error norm after the transient exceeds
# 1 mm-or-mrad.
#
# We estimate P(failure) with a Clopper–Pearson interval, read percentiles, look at the
# histograms, find what drives the failures, and replay the worst sample with full
# trajectories. `MMJAX_NOTEBOOK_SIZE=smallest` runs 32 samples over 2 s; outputs go to
# `results/notebooks/02_monte_carlo_robustness/` (or under `$MMJAX_NOTEBOOK_OUT`).

# %%

import matplotlib.pyplot as plt
import numpy as np

import mmjax

PRESETS = {
    # smallest: SMC + NDO only (one compilation fewer); default: both variants over the paper's 10 s
    "smallest": {"samples": 32, "horizon": 2.0, "transient": 1.0, "chunk_size": 16, "observers": ["ndo"]},
    "default": {"samples": 1024, "horizon": 10.0, "transient": 5.0, "chunk_size": 256, "observers": ["ndo", "none"]},
}
nb = mmjax.notebook.setup("02_monte_carlo_robustness", PRESETS)  # MMJAX_NOTEBOOK_SIZE picks the preset
SIZE, P, ROOT, OUT = nb.size, nb.preset, nb.root, nb.out
show, run_label = mmjax.notebook.show, mmjax.notebook.label  # inline figures; 'SMC + NDO', ...
CONFIG = ROOT / "sweeps" / "mc_paper_mass20_payload_multisine.toml"


# %% [markdown]
# ## Run the batch
#
# `mmjax.monte_carlo` takes the TOML config and overrides (a dict of Python values, or
# `--set`-style strings). It runs SMC + NDO (`"ndo"`) and SMC alone (`"none"`) on the *same*
# samples, writes `mc.h5` (resumable: rerun this cell after an interruption and it continues),
# draws the histograms and returns the result read back from the file; a bar shows its progress.

# %%
mc = mmjax.monte_carlo(
    CONFIG,
    samples=P["samples"],
    out=OUT / "mc",
    overrides={
        "simulation.horizon": P["horizon"],
        "simulation.transient": P["transient"],
        "mc.chunk_size": P["chunk_size"],
        "mc.observers": P["observers"],
    },
)
print(mc.summary())
print(mc.times.text())

# %% [markdown]
# ## P(failure), with an honest interval
#
# `mc.failure[variant]` is a `FailureEstimate`: k failures out of n samples, the point
# estimate k/n and the exact (Clopper–Pearson) 95 % interval. With n samples and no failure
# the upper bound is still ≈ 3.7/n: "0 failures in 32" means P(failure) < 11 %, not 0.

# %%
print(f"failure spec: {mc.failure_spec}")
for variant in mc.variants:
    est = mc.failure[variant]
    ci = f"[{est.lo:6.1%}, {est.hi:6.1%}]"
    print(f"  {run_label(variant):<9}: P(failure) = {est.p_hat:6.1%}  95 % CI {ci}  ({est.k}/{est.n})")

# %% [markdown]
# ## Percentiles
#
# `mc.statistics[variant][metric]` holds mean, std, p50, p90, p95, p99 and max over the
# finished samples (per channel where the metric is per channel); `mc.units(metric)` the units.

# %%
for metric in ("rms_total_late", "rms_z1_late", "peak_tau", "chattering"):
    print(f"{metric} ({mc.units(metric)}):")
    for variant in mc.variants:
        st = mc.statistics[variant][metric]
        row = "   ".join(f"{s} " + " ".join(f"{x:.3e}" for x in np.atleast_1d(st[s])) for s in ("p50", "p95", "max"))
        print(f"  {variant:>4}: {row}")

# %% [markdown]
# ## Histograms
#
# The API's own histograms (one per metric, both variants overlaid, the failure threshold
# marked, the percentile table beside):

# %%
show([p for p in mc.figures if "rms_total_late" in p.name or "rms_z1_late" in p.name])

# %% [markdown]
# The same data by hand, to see the spec: the late tracking RMS of every sample on a log axis.

# %%
threshold = float(mc.failure_spec.split(">")[1])
fig, ax = plt.subplots(figsize=(7, 3.5))
x = {v: np.asarray(mc.metrics[v]["rms_total_late"])[mc.samples_done] for v in mc.variants}
lo, hi = min(np.nanmin(a) for a in x.values()), max(np.nanmax(a) for a in x.values())
bins = np.geomspace(lo * 0.9, hi * 1.1, 40)
for v, color in zip(mc.variants, ("tab:blue", "tab:gray"), strict=False):
    est, label = mc.failure[v], run_label(v)
    ax.hist(
        x[v], bins=bins, alpha=0.6, color=color, label=f"{label}: P(fail) {est.p_hat:.0%} [{est.lo:.0%}, {est.hi:.0%}]"
    )
ax.axvline(threshold, color="k", ls="--", label=f"spec {threshold:g}")
ax.set_xscale("log")
ax.set_xlabel(f"rms_total_late ({mc.units('rms_total_late')})")
ax.set_ylabel("samples")
ax.set_title(f"{len(x['ndo'])} samples, ±20 % masses/inertias, 0–1 kg payload, multi-sine d")
ax.legend(fontsize=8)
fig.tight_layout()
fig.savefig(OUT / "hist_rms_total_late_by_hand.png", dpi=120)
plt.show()
plt.close(fig)

# %% [markdown]
# ## What drives the failures?
#
# `mc.draws` holds what every sample drew (true parameters `param_<name>`, the payload, the
# multi-sine amplitudes, ...). A rank correlation of each draw with the metric ranks the
# uncertainties; scatter the strongest one. (Multi-sine draws are indexed [channel, mode].)

# %%
y = x["ndo"]
done = mc.samples_done


def rank(a):
    return np.argsort(np.argsort(a)).astype(float)


scores = {}
for name, d in mc.draws.items():
    d = np.asarray(d, float)[done]
    shape = d.shape[1:]  # () for a scalar draw, (channels,) or (modes, channels) ...
    d = d.reshape(len(d), -1)
    for j in range(d.shape[1]):
        col = d[:, j]
        if np.ptp(col) > 0 and np.all(np.isfinite(col)) and np.all(np.isfinite(y)):
            label = name if not shape else f"{name}[{','.join(str(int(i)) for i in np.unravel_index(j, shape))}]"
            scores[label] = (np.corrcoef(rank(col), rank(y))[0, 1], col, name)
top = sorted(scores.items(), key=lambda kv: -abs(kv[1][0]))[:6]
print("Spearman rank correlation with rms_total_late (SMC + NDO):")
for label, (r, _, _) in top:
    print(f"  {label:<28} {r:+.2f}")

best_label, (r_best, col, best_name) = top[0]
fig, ax = plt.subplots(figsize=(6, 3.5))
fail = y > threshold
ax.scatter(col[~fail], y[~fail], s=8, color="tab:blue", label="meets spec")
ax.scatter(col[fail], y[fail], s=8, color="tab:orange", label="fails")
ax.axhline(threshold, color="k", ls="--", lw=0.8)
ax.set_yscale("log")
ax.set_xlabel(f"{best_label} ({mc.units(best_name) or 'SI'})")
ax.set_ylabel(f"rms_total_late ({mc.units('rms_total_late')})")
ax.set_title(f"SMC + NDO: strongest driver (Spearman {r_best:+.2f})")
ax.legend(fontsize=8)
fig.tight_layout()
fig.savefig(OUT / "driver_scatter.png", dpi=120)
plt.show()
plt.close(fig)

# %% [markdown]
# ## Replay the worst sample
#
# The batch keeps only per-sample metrics. `mc.worst(metric)` is the index of the worst
# sample, and `mmjax.replay` runs exactly that sample again (same draws) with full
# trajectories; the replayed metrics equal the stored ones.

# %%
worst = mc.worst("rms_total_late", "ndo")
replay = mmjax.replay(mc.path, worst, variant="ndo", out=OUT / f"replay_ndo_{worst}")
print(f"worst sample: {worst}")
print(replay.summary())
print(
    "its draws:",
    {
        k: np.round(np.asarray(v)[worst], 3).tolist()
        for k, v in mc.draws.items()
        if k in ("payload", "multisine_amplitude")
    },
)
assert np.isclose(replay.metrics["rms_total_late"], replay.stored["rms_total_late"], rtol=1e-9)
show(replay.figures)

# %% [markdown]
# ## Reading it
#
# (Numbers quoted from the default size: 1024 samples over the paper's 10 s.)
#
# * With the default gains SMC + NDO misses the spec in about 56 % of the plants
#   ([53 %, 59 %] at 95 %): the p50 of `rms_total_late` (1.1e-3) already sits at the
#   1e-3 spec, the p95 is 2.0e-3. SMC alone misses it in every sample (p50 0.54).
# * The payload drives it (Spearman +0.91): an unmodelled mass at the end effector, a
#   state-dependent disturbance for the nominal-model controller. It shows mostly on the
#   elbow θ2 (`rms_z1_late` p50 1.1e-3 rad vs 1.2e-4 on θ1). Next come the elbow link's
#   mass m2 (+0.22) and the multi-sine on θ2 (+0.13 for one amplitude); the other ±20 %
#   mass and inertia errors matter far less.
# * The replay reproduces the worst sample's stored metrics to the last digits and shows
#   its tracking error, input and disturbance estimate over time.
# * Next: which gains would meet the spec (notebook 3, a sweep), or tune them (notebook 4).

# %%
est = mc.failure["ndo"]
print(
    f"P(failure | SMC + NDO) = {est.p_hat:.3f} [{est.lo:.3f}, {est.hi:.3f}], "
    f"p95 rms_total_late = {mc.statistics['ndo']['rms_total_late']['p95']:.3e}"
)
