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
# # 4. Gradient tuning: default vs tuned gains on held-out plants
#
# The closed loop (RK4 in one `lax.scan`) is differentiable, so the gains can be tuned by
# gradient descent on a robust objective over a batch of perturbed plants. The ready config
# `sweeps/tune_paper_mass20_payload_multisine.toml` tunes k, h and the observer gain L0 per
# channel on the uncertainty of notebook 2 against the CVaR at 0.8 (the mean of the worst
# 20 % of the training samples) of the late tracking integral ∫ z1ᵀ z1 dt, with a hinge
# that keeps every sample's peak torque at or below its value under the default gains.
#
# The honest test is on **held-out** samples: plants the tuner never saw (sample indices
# from `tune.val_offset` on), over the full horizon, with the configured `sat` law.
# `MMJAX_NOTEBOOK_SIZE=smallest` takes 4 optimizer steps on 4 samples; outputs go to
# `results/notebooks/04_gradient_tuning/` (or under `$MMJAX_NOTEBOOK_OUT`).

# %%

import matplotlib.pyplot as plt
import numpy as np

import mmjax

PRESETS = {
    "smallest": {
        "steps": 4,
        "steps_per_call": 2,
        "train_samples": 4,
        "val_samples": 16,
        "val_curve_samples": 4,
        "train_horizon": 0.5,
        "train_transient": 0.25,
        "horizon": 1.0,
        "transient": 0.5,
    },
    # half the ready config's 80 steps and validation samples (it takes 2.5 min alone on 2 cores)
    "default": {
        "steps": 40,
        "steps_per_call": 10,
        "train_samples": 12,
        "val_samples": 128,
        "val_curve_samples": 16,
        "train_horizon": 4.0,
        "train_transient": 2.0,
        "horizon": 10.0,
        "transient": 5.0,
    },
}
nb = mmjax.notebook.setup("04_gradient_tuning", PRESETS)  # MMJAX_NOTEBOOK_SIZE picks the preset
SIZE, P, ROOT, OUT = nb.size, nb.preset, nb.root, nb.out
show, run_label = mmjax.notebook.show, mmjax.notebook.label  # inline figures; 'SMC + NDO', ...
CONFIG = ROOT / "sweeps" / "tune_paper_mass20_payload_multisine.toml"


# %% [markdown]
# ## Tune
#
# `mmjax.tune` runs the optimizer (optax Adam with a cosine schedule, gradient clipping, steps
# that make a sample diverge undone), evaluates the default and the tuned gains on the
# validation samples, and writes `tune.h5`, `tuned_gains.toml` and `tuned_config.toml`.

# %%
overrides = [
    f"tune.steps={P['steps']}",
    f"tune.steps_per_call={P['steps_per_call']}",
    f"tune.train_samples={P['train_samples']}",
    f"tune.val_samples={P['val_samples']}",
    f"tune.val_curve_samples={P['val_curve_samples']}",
    f"tune.horizon={P['train_horizon']}",
    f"tune.transient={P['train_transient']}",
    f"simulation.horizon={P['horizon']}",
    f"simulation.transient={P['transient']}",
]
if SIZE == "smallest":
    # the ready config warms up over 5 steps; one factor per gain (3 tuned scalars) compiles faster
    overrides += ["tune.warmup_steps=1", "tune.per_channel=false"]
tn = mmjax.tune(CONFIG, out=OUT / "tune", overrides=overrides)
print(tn.summary())

# %% [markdown]
# ## What changed
#
# `tn.gains["default" | "tuned"][name]` are the gains per channel, and `tn.history` the loss
# and every gain after every step (the validation loss on the first `val_curve_samples`
# held-out samples every call). The API's loss-curve figure draws both:

# %%
ch = tn.channels.names
for g in tn.gains["tuned"]:
    d, t = np.atleast_1d(tn.gains["default"][g]), np.atleast_1d(tn.gains["tuned"][g])
    print(
        f"{g:>3}: default "
        + " ".join(f"{x:9.4g}" for x in d)
        + "   tuned "
        + " ".join(f"{x:9.4g}" for x in t)
        + "   ×"
        + " ".join(f"{x:.2f}" for x in t / d)
    )
loss = np.asarray(tn.history["loss"])
print(f"training loss: {loss[0]:.4f} -> {loss[-1]:.4f} over {len(loss)} steps (1 = the objective at the default gains)")
show([p for p in tn.figures if p.name.startswith("loss_curve")])

# %% [markdown]
# ## Default vs tuned on the held-out samples
#
# `tn.validation[run][metric]` holds the per-sample metrics of both runs on the *same* held-out
# plants, so we can compare them sample by sample, `tn.statistics[run][metric]` their
# percentiles and `tn.failure[run]` P(failure) of the config's spec (`rms_total_late > 1e-3`)
# with its exact (Clopper–Pearson) 95 % interval; diverged samples count as failures.

# %%
threshold = float(tn.config.mc.failure.split(">")[1])
u = tn.units("rms_total_late")
held_out = {}
for run in ("default", "tuned"):
    est, st = tn.failure[run], tn.statistics[run]["rms_total_late"]
    held_out[run] = {"p50": st["p50"], "p95": st["p95"], "p_fail": est.p_hat, "ci": (est.lo, est.hi)}
    print(
        f"{run:>7}: rms_total_late p50 {st['p50']:.3e}  p95 {st['p95']:.3e} {u};  "
        f"P(failure) {est.k}/{est.n} = {est.p_hat:.2f} [{est.lo:.2f}, {est.hi:.2f}]"
    )
for metric in ("peak_tau", "chattering"):
    print(f"p95 {metric} ({tn.units(metric)}) per channel {ch}:")
    for run in ("default", "tuned"):
        print(f"  {run:>7}: " + "  ".join(f"{x:.4g}" for x in np.atleast_1d(tn.statistics[run][metric]["p95"])))
change = held_out["tuned"]["p95"] / held_out["default"]["p95"] - 1
print(f"p95 rms_total_late change on held-out samples: {change:+.1%}")

# %%
xd = np.asarray(tn.validation["default"]["rms_total_late"])
xt = np.asarray(tn.validation["tuned"]["rms_total_late"])
fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
ax1.loglog(xd, xt, "o", ms=4, color="tab:green")
lim = [min(np.nanmin(xd), np.nanmin(xt)) * 0.8, max(np.nanmax(xd), np.nanmax(xt)) * 1.2]
ax1.plot(lim, lim, "k-", lw=0.8, label="no change")
ax1.axvline(threshold, color="k", ls="--", lw=0.8)
ax1.axhline(threshold, color="k", ls="--", lw=0.8, label=f"spec {threshold:g}")
ax1.set(xlabel=f"default gains ({u})", ylabel=f"tuned gains ({u})", title="rms_total_late, per held-out sample")
ax1.legend(fontsize=8)
bins = np.geomspace(lim[0], lim[1], 30)
ax2.hist(xd, bins=bins, alpha=0.6, color="tab:blue", label="default")
ax2.hist(xt, bins=bins, alpha=0.6, color="tab:green", label="tuned")
ax2.axvline(threshold, color="k", ls="--", lw=0.8)
ax2.set(xscale="log", xlabel=f"rms_total_late ({u})", ylabel="samples", title=f"{len(xd)} held-out samples")
ax2.legend(fontsize=8)
fig.tight_layout()
fig.savefig(OUT / "default_vs_tuned_held_out.png", dpi=120)
plt.show()
plt.close(fig)
print(f"tuned better on {np.mean(xt < xd):.0%} of the held-out samples")

# %% [markdown]
# ## Using the tuned gains
#
# `tuned_config.toml` is the whole config with the tuned gains, ready for any job, e.g. a
# larger Monte Carlo run: `mmjax.monte_carlo(tn.config_toml, samples=4096)` (or
# `mmjax mc <that file>` on the command line). `tuned_gains.toml` holds only the
# `[controller]` and `[observer]` gains.

# %%
print(tn.config_toml)
print(tn.gains_toml.read_text())

# %% [markdown]
# ## Reading it
#
# (Numbers quoted from the default size: 40 steps on 12 training plants over 4 s, 128
# held-out plants over 10 s.)
#
# * On the held-out plants the tuned gains lower the p95 of `rms_total_late` from 1.9e-3 to
#   4.2e-4 (−78 %), better on every single sample, and P(failure) falls from 62 %
#   [53 %, 70 %] to 0 % [0 %, 3 %]; the peak base force falls too (412 → 327 N p95).
# * The tuner buys accuracy mostly with the observer (L0 ×5.5, ×1.2, ×3.4) while k and h
#   fall on the base and shoulder, which lowers their start-up torque, and rise on the
#   elbow, whose peak the hinge holds at the default's.
# * Judge a tuning run on the held-out samples only: the training batch is small, so the
#   training loss (1 → 0.05 here) alone would flatter it.

# %%
if SIZE == "default":  # what the text above says; at the smallest size (4 steps) it need not hold
    assert held_out["tuned"]["p95"] < held_out["default"]["p95"]
    assert held_out["tuned"]["p_fail"] <= held_out["default"]["p_fail"]
