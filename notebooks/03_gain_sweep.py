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
# # 3. A gain sweep: where in (c1, k) is the controller robust?
#
# `sweeps/sweep_c1_k.toml` runs a Monte Carlo batch (the uncertainty of notebook 2: ±20 %
# masses and inertias, 0–1 kg payload, multi-sine disturbances) at every point of a 7 × 7
# grid of the backstepping gain c1 and the sliding-surface gain k (h = 20, η = 0.5,
# φ = 0.05, observer bandwidth 80 rad/s). Every point sees the *same* samples (common random
# numbers), so differences between points are the gains', not sampling noise.
#
# This notebook runs it, shows the API's heatmaps and explains how to read them.
# `MMJAX_NOTEBOOK_SIZE=smallest` runs a 3 × 3 corner of the grid, 8 samples per point over
# 1 s; outputs go to `results/notebooks/03_gain_sweep/` (or under `$MMJAX_NOTEBOOK_OUT`).

# %%
import tomllib

import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

import mmjax

PRESETS = {
    "smallest": {
        "samples": 8,
        "horizon": 1.0,
        "transient": 0.5,
        "chunk_size": 36,
        "c1": [2.0, 5.0, 20.0],
        "k": [2.0, 5.0, 20.0],
    },
    # the full 7 × 7 grid; 64 samples per point (49 × 64 rows = 8 chunks of 196 on each of 2 cores)
    "default": {"samples": 64, "horizon": 10.0, "transient": 5.0, "chunk_size": 196, "c1": None, "k": None},
}
nb = mmjax.notebook.setup("03_gain_sweep", PRESETS)  # MMJAX_NOTEBOOK_SIZE picks the preset
SIZE, P, ROOT, OUT = nb.size, nb.preset, nb.root, nb.out
show, run_label = mmjax.notebook.show, mmjax.notebook.label  # inline figures; 'SMC + NDO', ...


# %% [markdown]
# ## The config, resized
#
# A config is a dict as well as a TOML file: read the ready one and change what the size
# asks for. Only SMC + NDO is swept here (SMC alone fails the spec at every point, see
# notebook 2).

# %%
with open(ROOT / "sweeps" / "sweep_c1_k.toml", "rb") as f:
    cfg = tomllib.load(f)
cfg["simulation"] = {"horizon": P["horizon"], "transient": P["transient"]}
cfg["mc"].update(samples=P["samples"], chunk_size=P["chunk_size"], observers=["ndo"])
for axis in cfg["sweep"]["axes"]:
    if P[axis["name"]] is not None:
        axis["values"] = P[axis["name"]]
print({a["name"]: a["values"] for a in cfg["sweep"]["axes"]})
print("statistics drawn:", cfg["sweep"]["statistics"], "  best point by:", cfg["sweep"]["statistic"])

# %%
sw = mmjax.sweep(cfg, out=OUT / "sweep")
print(sw.summary())
print(sw.times.text())

# %% [markdown]
# ## The heatmaps
#
# One heatmap per statistic in `sweep.statistics`, over the two axes (log-spaced values).
# How to read them:
#
# * **colour** is the statistic at that design point over its samples, e.g. the p95 of the
#   late tracking RMS: 95 % of the perturbed plants track at least that well;
# * the **star** is the best point by `sweep.statistic`, the **circle** the config's own
#   gains (c1 = k = 5);
# * the **stability boundary** h (c1 + k) = 1/4 is drawn where it falls on the axes (at
#   h = 20 it is far off them);
# * the **failure** map is P(rms_total_late > 1e-3) per point, each an estimate from that
#   point's samples (see the intervals below);
# * `max(peak_tau)` is the price: the largest input any sample needed (the start-up transient).

# %%
heatmaps = [p for p in sw.figures if p.name.startswith("heatmap_")]
show(heatmaps)

# %% [markdown]
# ## The numbers behind the map
#
# `sw.values(statistic)` gives one value per design point (flat, C order of the grid);
# `sw.design` the axes and the values of each point; `sw.failure[variant]` the failure
# counts with their Clopper–Pearson bounds.

# %%
design = sw.design
names = [a.key for a in design.axes]
c1, k = design.column("c1"), design.column("k")
p95 = sw.values("p95(rms_total_late)")
fail = sw.failure["ndo"]
peak = sw.values("max(peak_tau)")
print(f"{'c1':>6} {'k':>6} {'c1+k':>6}  {'p95 rms_total_late':>18}  {'P(fail) [95 % CI]':>24}  max peak τ")
for i in np.argsort(c1 + k, kind="stable"):
    ci = f"{fail['p'][i]:.2f} [{fail['ci_low'][i]:.2f}, {fail['ci_high'][i]:.2f}]"
    print(f"{c1[i]:6g} {k[i]:6g} {c1[i] + k[i]:6g}  {p95[i]:18.3e}  {ci:>24}  {peak[i]:8.1f}")
best = sw.best["ndo"]
print("best point:", {k_: (v.item() if hasattr(v, "item") else v) for k_, v in best.items()})

# %% [markdown]
# ## Why the map has diagonal stripes
#
# The control law contains c1 and k only through their sum: s = ż1 + (c1 + k) z1. So the map
# is constant along the anti-diagonals c1 + k = const, and every statistic is a function
# of c1 + k alone. Plotting against the sum collapses the grid onto one curve, with the
# failure probability's interval as error bars:

# %%
order = np.argsort(c1 + k)
fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 3.8))
ax1.plot((c1 + k)[order], p95[order], "o", ms=4, color="tab:blue")
ax1.axhline(1e-3, color="k", ls="--", lw=0.8, label="spec 1e-3")
ax1.set(xscale="log", yscale="log", xlabel="c1 + k (1/s)", ylabel=f"p95 rms_total_late ({sw.units('rms_total_late')})")
ax1.legend(fontsize=8)
yerr = np.stack([fail["p"] - fail["ci_low"], fail["ci_high"] - fail["p"]])
ax2.errorbar(c1 + k, fail["p"], yerr=yerr, fmt="o", ms=4, capsize=2, color="tab:blue")
ax2.set(xscale="log", xlabel="c1 + k (1/s)", ylabel="P(failure), 95 % Clopper–Pearson", ylim=(-0.03, 1.03))
ticks = [t for t in (1, 2, 5, 10, 20, 50, 100) if (c1 + k).min() <= t <= (c1 + k).max()]
for ax in (ax1, ax2):
    ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
fig.suptitle(f"SMC + NDO, {sw.config.mc.samples} samples per point, horizon {P['horizon']:g} s")
fig.tight_layout()
fig.savefig(OUT / "versus_c1_plus_k.png", dpi=120)
plt.show()
plt.close(fig)

# %% [markdown]
# ## Reading it
#
# * The error falls as c1 + k grows; the spec is met (P(failure) ≈ 0, with an upper bound
#   that shrinks with the samples) from c1 + k ≈ 20 on.
# * The price is the peak input: it grows with c1 + k because the start-up torque is
#   τ(0) ≈ M̂ (c1 + k + h + η)|ż1(0)|. Choose the smallest sum that meets the spec with the
#   margin you want, or let gradient tuning trade accuracy against the peak (notebook 4).
# * A failure rate of 0 at n samples per point only says P(failure) < ≈ 3.7/n (95 %).

# %%
LEVEL = 0.15  # "P(failure) < 15 % with 95 % confidence": the Clopper–Pearson upper bound below it
meets = fail["ci_high"] < LEVEL
print(
    f"points with P(failure) < {LEVEL:.0%} at 95 % confidence: {int(meets.sum())} of {design.n_points}; "
    f"smallest c1 + k among them: {np.min((c1 + k)[meets]) if meets.any() else 'none (more samples needed)'}"
)
print(
    f"at the configured c1 = k = 5: p95 {p95[(c1 == 5) & (k == 5)][0]:.3e}, "
    f"P(failure) {fail['p'][(c1 == 5) & (k == 5)][0]:.2f}"
)
