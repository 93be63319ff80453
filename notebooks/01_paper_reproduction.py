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
# # 1. The paper's scenario: `sign` beside `sat`, and SMC alone
#
# The paper (*A Sliding Mode Control based on Nonlinear Disturbance Observer for the
# Mobile Manipulator*) drives a cart with a planar 2-link arm (`cart2link`,
# q = [x, θ1, θ2]) along q_d,i(t) = sin t against d_i(t) = 5 + 0.15 sin t on every
# channel, with a backstepping sliding-mode controller (SMC) and a nonlinear
# disturbance observer (NDO). Its switching term is η·sign(s). mmjax defaults to
# η·sat(s/φ) (boundary layer φ = 0.05), which trades a tiny steady error inside the
# layer for a smooth input. This notebook runs both laws, with and without the
# observer, and **measures the chattering** of each.
#
# Everything goes through the Python API (`import mmjax`). Set `MMJAX_NOTEBOOK_SIZE=smallest`
# for a quick run (2 s instead of the paper's 10 s); outputs go to
# `results/notebooks/01_paper_reproduction/` (or `$MMJAX_NOTEBOOK_OUT/01_paper_reproduction/`).

# %%

import matplotlib.pyplot as plt
import numpy as np

import mmjax

PRESETS = {
    "smallest": {"horizon": 2.0, "transient": 1.0},
    "default": {"horizon": 10.0, "transient": 5.0},  # the paper's run: metrics over [5, 10] s
}
nb = mmjax.notebook.setup("01_paper_reproduction", PRESETS)  # MMJAX_NOTEBOOK_SIZE picks the preset
SIZE, P, ROOT, OUT = nb.size, nb.preset, nb.root, nb.out
show, run_label = mmjax.notebook.show, mmjax.notebook.label  # inline figures; 'SMC + NDO', ...


# %% [markdown]
# ## Run the scenario under both switching laws
#
# `mmjax.simulate` takes a config dict (here: overrides of the paper's scenario). With
# `output.compare_without_observer = true` (the default) every run also simulates
# **SMC alone** (`observer = none`), so each call returns two variants, `"ndo"` and `"none"`.
# `record_every = 1` keeps every 1 ms step of τ, which the chattering measures below need.

# %%
runs = {}
for law in ("sat", "sign"):
    cfg = {
        "controller": {"switching": law},
        "simulation": {"horizon": P["horizon"], "transient": P["transient"]},
        "output": {"record_every": 1},
    }
    runs[law] = mmjax.simulate(cfg, out=OUT / law)
    print(f"--- switching = {law}:  {runs[law].path}")
    print(runs[law].summary())

# %% [markdown]
# The API draws the paper's figures for each run (Fig. 2 tracking, Fig. 3 control input,
# Fig. 4 disturbance and its estimate), SMC + NDO beside SMC alone:

# %%
show(runs["sign"].figures)

# %% [markdown]
# ## Tracking: what the observer buys
#
# The result object holds the metrics by variant and name; `units(name)` gives their units.
# `rms_z1_late` is the RMS tracking error per channel after the transient.

# %%
sat, sign = runs["sat"], runs["sign"]
ch = sat.channels.names
print(f"rms_z1_late ({sat.units('rms_z1_late')}) per channel {ch}:")
for law, r in runs.items():
    for variant, label in (("ndo", "SMC + NDO"), ("none", "SMC alone")):
        print(f"  {law:>4}  {label:<9}  " + "  ".join(f"{x:.3e}" for x in r.metrics[variant]["rms_z1_late"]))
ratio = sat.metrics["none"]["rms_z1_late"] / sat.metrics["ndo"]["rms_z1_late"]
print("SMC alone / SMC + NDO (sat):", "  ".join(f"{x:.0f}x" for x in ratio))

# %% [markdown]
# ## Chattering, defined
#
# The sliding-mode term switches as fast as the integrator lets it, and the actuator sees
# that as a high-frequency input. We quantify it on the control input τ_i(t) (per channel,
# over the late window t ≥ transient, i.e. after the start-up transient) in two ways:
#
# * **total variation rate** TV_i = (1/T) Σ_k |τ_i(t_{k+1}) − τ_i(t_k)|, in N/s (N·m/s):
#   how much the input moves per second. A smooth input following sin t moves about
#   (2/π)·amplitude·ω per second; everything above that is chattering.
# * **high-frequency RMS** HF_i = RMS of τ_i − τ̄_i, where τ̄_i is τ_i averaged over a
#   sliding 20 ms window (a boxcar low-pass, first zero at 50 Hz): the input's content above
#   the reference and disturbance frequencies (≤ 0.16 Hz here), in N (N·m).
#
# mmjax also stores a per-sample `chattering` metric, the mean |Δτ| per step over the
# whole run (TV·dt over the whole run), which is what Monte Carlo runs and sweeps report.

# %%
HF_WINDOW = 0.020  # s: the boxcar of the high-frequency RMS


def chattering_measures(traj, transient, window=HF_WINDOW):
    """(TV rate (n,), HF RMS (n,)) of the recorded τ (T, n) after `transient` (s)."""
    t, tau = np.asarray(traj["t"]), np.asarray(traj["tau"])
    dt = float(t[1] - t[0])
    late = tau[t >= transient]
    tv_rate = np.abs(np.diff(late, axis=0)).sum(axis=0) / (len(late) * dt)
    w = max(1, round(window / dt))
    kernel = np.ones(w) / w
    smooth = np.stack([np.convolve(late[:, i], kernel, mode="same") for i in range(late.shape[1])], axis=1)
    core = slice(w, len(late) - w)  # drop the edges of the moving average
    hf_rms = np.sqrt(np.mean((late - smooth)[core] ** 2, axis=0))
    return tv_rate, hf_rms


rows = []
for law, r in runs.items():
    for variant, label in (("ndo", "SMC + NDO"), ("none", "SMC alone")):
        tv, hf = chattering_measures(r.trajectories[variant], P["transient"])
        rows.append((law, label, tv, hf, r.metrics[variant]["chattering"]))

tau_u = sat.units("tau")
print(f"channels {ch}; τ in {tau_u}")
print(f"{'law':>4}  {'variant':<9}  {'TV rate (/s)':<36}  {'HF RMS':<36}  mmjax 'chattering' (per step)")
for law, label, tv, hf, ch_metric in rows:
    fmt = lambda a: " ".join(f"{x:10.3e}" for x in a)  # noqa: E731
    print(f"{law:>4}  {label:<9}  {fmt(tv):<36}  {fmt(hf):<36}  {fmt(ch_metric)}")
chat = {(law, label): (tv, hf) for law, label, tv, hf, _ in rows}
hf_ratio = chat[("sign", "SMC + NDO")][1] / chat[("sat", "SMC + NDO")][1]
print("HF RMS sign / sat (SMC + NDO):", "  ".join(f"{x:.3g}x" for x in hf_ratio))

# %% [markdown]
# ## What the chattering looks like
#
# A 300 ms window late in the run: the base force τ_x and the sliding variable s_x (its value
# at each step). With the observer, s sits within about 1e-4 m/s of zero. The controller is
# evaluated at every RK4 stage, and whenever `sign(s)` flips inside a step τ dips: under
# `sign`, τ sits about η·M̂ (≈ 7 N on the base) off the `sat` input and jumps every few
# milliseconds, while under `sat` (s deep inside its boundary layer |s| < φ) τ is smooth.
# Without the observer the uncompensated disturbance keeps s on one side of zero (η·M̂ is
# smaller than d): `sign` never switches, so SMC alone does not chatter here, it just
# tracks badly (the kink is where `sat`'s s enters its boundary layer).

# %%
t0 = P["horizon"] - 0.35
phi = np.ravel(sat.config.controller.values["phi"])[0]
fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
for j, (variant, label) in enumerate((("ndo", "SMC + NDO"), ("none", "SMC alone"))):
    for law, color in (("sign", "tab:orange"), ("sat", "tab:blue")):
        tr = runs[law].trajectories[variant]
        m = (tr["t"] >= t0) & (tr["t"] <= t0 + 0.3)
        axes[0, j].plot(tr["t"][m], tr["tau"][m, 0], color=color, lw=0.8, label=law)
        axes[1, j].plot(tr["t"][m], tr["s"][m, 0], color=color, lw=0.8, label=law)
    axes[0, j].set_title(f"{label}: base channel x")
    axes[0, j].set_ylabel(f"τ_x ({tau_u.split(', ')[0]})")
    axes[1, j].set_ylabel(f"s_x ({sat.units('s').split(', ')[0]}; φ = {phi:g})")
    axes[1, j].set_xlabel("t (s)")
    axes[0, j].legend(loc="upper right", fontsize=8)
    axes[1, j].legend(loc="upper right", fontsize=8)
fig.suptitle(f"cart2link, paper scenario, dt = {sat.config.simulation.dt * 1e3:g} ms: sign vs sat")
fig.tight_layout()
fig.savefig(OUT / "chattering_window.png", dpi=120)
plt.show()
plt.close(fig)

# %%
fig, ax = plt.subplots(figsize=(7, 3.5))
x = np.arange(len(ch))
labels = [(law, label) for law in ("sat", "sign") for label in ("SMC + NDO", "SMC alone")]
for i, key in enumerate(labels):
    ax.bar(x + (i - 1.5) * 0.2, chat[key][1], width=0.2, label=f"{key[0]}, {key[1]}")
ax.set_xticks(x, [f"{c} ({u})" for c, u in zip(ch, tau_u.split(", "), strict=True)])
ax.set_yscale("log")
ax.set_ylabel(f"high-frequency RMS of τ (> {1 / HF_WINDOW:.0f} Hz)")
ax.set_title(f"chattering over t ≥ {P['transient']:g} s")
ax.legend(fontsize=8)
fig.tight_layout()
fig.savefig(OUT / "chattering_hf_rms.png", dpi=120)
plt.show()
plt.close(fig)

# %% [markdown]
# ## Reading it
#
# (Numbers quoted from the default size, the paper's 10 s run, late window [5, 10] s.)
#
# * Both laws track to micro-units once the NDO has converged: the observer, not the
#   switching term, rejects the constant-plus-sine disturbance (η = 0.5 is small), and SMC
#   alone is 10⁴× worse. `sign` has no boundary layer, so its steady error is smaller where
#   `sat`'s layer dominates (θ2: 5e-6 vs 6e-5 rad).
# * It pays for that with the input: its high-frequency RMS is about 20× that of `sat`
#   (18–27× over the channels) and its total variation 3–4×, from jumps at every zero
#   crossing of s. `sat`'s input is as smooth as the reference. On hardware chattering is
#   actuator wear and excited unmodelled modes, which is why mmjax defaults to `sat`
#   (`tanh` is also available).
# * Without the observer `sign` does not chatter at all here: s never reaches zero.
# * The stored `chattering` metric (mean |Δτ| per step over the *whole* run) differs less
#   between the laws because it includes the start-up transient; it is the one to compare
#   over perturbed plants in a Monte Carlo run with `controller.switching=sign` (notebook 2).

# %%
summary = {
    "rms_z1_late_ndo_sat": sat.metrics["ndo"]["rms_z1_late"],
    "rms_z1_late_ndo_sign": sign.metrics["ndo"]["rms_z1_late"],
    "hf_rms_sat": chat[("sat", "SMC + NDO")][1],
    "hf_rms_sign": chat[("sign", "SMC + NDO")][1],
    "tv_rate_sat": chat[("sat", "SMC + NDO")][0],
    "tv_rate_sign": chat[("sign", "SMC + NDO")][0],
}
for k, v in summary.items():
    print(f"{k:>22}: " + "  ".join(f"{x:.3e}" for x in np.ravel(v)))
