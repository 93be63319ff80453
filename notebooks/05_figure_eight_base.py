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
# # 5. The nonholonomic base: a mobile manipulator on a figure-eight
#
# `diffdrive2link` is a differential-drive base (wheel radius r, half track b) carrying the
# 2-link arm. Its joint coordinates are the wheel angles and the arm angles,
# q = [θR, θL, θ1, θ2]; the base pose (x, y, φ) is not a coordinate but follows from the
# rolling constraint ẋ = v cos φ, ẏ = v sin φ with v = r(θ̇R + θ̇L)/2, φ̇ = r(θ̇R − θ̇L)/(2b).
# The reference turns a figure-eight for the base (mean speed 0.5 m/s, half-length 0.75 m,
# starting from rest over 1 s) into wheel-angle references, and the arm follows sin t.
#
# The same SMC + NDO tracks q. The pose is **not fed back**: if the wheels track their angles
# but the true r, b differ from the controller's, or a transient leaves a wheel-angle error,
# the base drifts off the path for good. So the question for this robot is: how far off the
# path does the base end up, over uncertain plants? `MMJAX_NOTEBOOK_SIZE=smallest` runs 2 s
# and 16 samples; outputs go to `results/notebooks/05_figure_eight_base/` (or under
# `$MMJAX_NOTEBOOK_OUT`).

# %%

import matplotlib.pyplot as plt
import numpy as np

import mmjax

PRESETS = {
    # smallest: SMC + NDO only (two compilations fewer)
    "smallest": {
        "sim_horizon": 2.0,
        "sim_transient": 1.0,
        "samples": 16,
        "horizon": 2.0,
        "transient": 1.0,
        "chunk_size": 8,
        "observers": '["ndo"]',
        "compare": False,
    },
    # one run over 20 s (two loops of the figure-eight), then 256 plants over the config's 10 s
    "default": {
        "sim_horizon": 20.0,
        "sim_transient": 5.0,
        "samples": 256,
        "horizon": 10.0,
        "transient": 5.0,
        "chunk_size": 128,
        "observers": '["ndo", "none"]',
        "compare": True,
    },
}
nb = mmjax.notebook.setup("05_figure_eight_base", PRESETS)  # MMJAX_NOTEBOOK_SIZE picks the preset
SIZE, P, ROOT, OUT = nb.size, nb.preset, nb.root, nb.out
show, run_label = mmjax.notebook.show, mmjax.notebook.label  # inline figures; 'SMC + NDO', ...


# %% [markdown]
# ## One run on the nominal plant
#
# Naming the model is enough: its default reference is the figure-eight. The disturbance
# is the paper's 5 + 0.15 sin t on every channel (N·m on the wheels and joints); SMC alone
# (`observer = none`) runs beside SMC + NDO at the default size.

# %%
sim = mmjax.simulate(
    {
        "model": {"name": "diffdrive2link"},
        "simulation": {"horizon": P["sim_horizon"], "transient": P["sim_transient"]},
        "output": {"record_every": 10, "compare_without_observer": P["compare"]},
    },
    out=OUT / "simulate",
)
print(sim.summary())
print("channels:", sim.channels.names, "units:", sim.units("q"), "| inputs:", sim.units("tau"))
for v in sim.metrics:
    m = sim.metrics[v]
    print(
        f"{run_label(v)}: max base error after {P['sim_transient']:g} s = {m['max_base_error_late'] * 1e3:.3g} mm, "
        f"RMS over the run = {m['rms_base_error'] * 1e3:.3g} mm"
    )

# %% [markdown]
# The API's Fig. 5 shows the desired and driven paths, the base position error and the arm
# angles (besides Fig. 2–4 on the joint coordinates):

# %%
show([p for p in sim.figures if p.name.startswith("fig5")])

# %% [markdown]
# By hand from the trajectories: `pose` (x, y, φ) is reconstructed from the wheel angles,
# `pose_d` is the path.

# %%
fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
tr = sim.trajectories
ax1.plot(tr["ndo"]["pose_d"][:, 0], tr["ndo"]["pose_d"][:, 1], "k--", lw=1, label="path")
for v, color in zip(sim.metrics, ("tab:blue", "tab:gray"), strict=False):
    ax1.plot(tr[v]["pose"][:, 0], tr[v]["pose"][:, 1], color=color, lw=1, label=run_label(v))
    err = np.hypot(*(tr[v]["pose"][:, :2] - tr[v]["pose_d"][:, :2]).T)
    ax2.plot(tr[v]["t"], err * 100, color=color, lw=1, label=run_label(v))
ax1.set(xlabel="x (m)", ylabel="y (m)", title="base path", aspect="equal")
ax1.legend(fontsize=8)
ax2.set(xlabel="t (s)", ylabel="|(x, y) − (x_d, y_d)| (cm)", title="base position error")
ax2.legend(fontsize=8)
fig.tight_layout()
fig.savefig(OUT / "base_path_nominal.png", dpi=120)
plt.show()
plt.close(fig)

# %% [markdown]
# ## Over uncertain plants
#
# `sweeps/mc_diffdrive_figure8.toml` perturbs what a real base gets wrong: wheel radius and
# half track ±1 % (a calibrated odometry; the controller keeps the nominal r and b), masses
# and inertias ±20 %, a 0–1 kg payload, viscous and Coulomb friction on the wheels, up to
# 2 cm / 0.02 rad of initial pose error and multi-sine disturbances. A sample fails when
# the base is more than 10 cm off the path after the transient (`max_base_error_late > 0.1`).

# %%
mc = mmjax.monte_carlo(
    ROOT / "sweeps" / "mc_diffdrive_figure8.toml",
    samples=P["samples"],
    out=OUT / "mc",
    overrides=[
        f"simulation.horizon={P['horizon']}",
        f"simulation.transient={P['transient']}",
        f"mc.chunk_size={P['chunk_size']}",
        f"mc.observers={P['observers']}",
    ],
)
print(mc.summary())
for v in mc.variants:
    est = mc.failure[v]
    st = mc.statistics[v]["max_base_error_late"]
    print(
        f"{run_label(v):<9}: P(base > 10 cm off) = {est.p_hat:.2f} [{est.lo:.2f}, {est.hi:.2f}] ({est.k}/{est.n}); "
        f"max base error p50 {st['p50'] * 100:.1f} cm, p95 {st['p95'] * 100:.1f} cm"
    )
show([p for p in mc.figures if "base_error" in p.name])

# %% [markdown]
# ## Which error moves the base?
#
# The wheel radius and track errors act like an odometry error: a relative error ε in r
# turns every metre of path into (1 + ε) metres driven. Scatter the drawn errors against
# the base error:

# %%
done = mc.samples_done
y = np.asarray(mc.metrics["ndo"]["max_base_error_late"])[done] * 100
nominal = mmjax.get_model("diffdrive2link").nominal  # the parameters the controller uses
fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
for ax, name in zip(axes, ("param_r", "param_b"), strict=True):
    d = np.asarray(mc.draws[name])[done]
    ax.scatter((d / getattr(nominal, name[6:]) - 1) * 100, y, s=8, color="tab:blue")
    ax.set(xlabel=f"{name[6:]}: true / nominal − 1 (%)")
axes[0].set_ylabel("max base error after the transient (cm)")
threshold_cm = float(mc.failure_spec.split(">")[1]) * 100
for ax in axes:
    ax.axhline(threshold_cm, color="k", ls="--", lw=0.8)
fig.suptitle(f"SMC + NDO, {int(done.sum())} samples")
fig.tight_layout()
fig.savefig(OUT / "base_error_vs_odometry.png", dpi=120)
plt.show()
plt.close(fig)

# %% [markdown]
# ## The worst plant, replayed

# %%
worst = mc.worst("max_base_error_late", "ndo")
replay = mmjax.replay(mc.path, worst, variant="ndo", out=OUT / f"replay_ndo_{worst}")
print(
    f"worst sample {worst}: r {mc.draws['param_r'][worst]:.5f} m, b {mc.draws['param_b'][worst]:.5f} m, "
    f"max base error {replay.metrics['max_base_error_late'] * 100:.1f} cm "
    f"(stored {replay.stored['max_base_error_late'] * 100:.1f} cm)"
)
show([p for p in replay.figures if p.name.startswith("fig5")])

# %% [markdown]
# ## Reading it
#
# (Numbers quoted from the default size: the nominal run over 20 s, 256 plants over 10 s.)
#
# * On the nominal plant the base stays on the path to within 0.03 mm after the transient
#   with the observer; without it the wheel-angle errors the disturbance leaves become a
#   path error of about 5 cm.
# * Over uncertain plants the base misses the 10 cm spec in 3 % of the samples with the NDO
#   ([1.4 %, 6.1 %]; p95 of the error 9.2 cm) and in 27 % without ([22 %, 33 %]; 14 cm).
# * The error grows with the size of the odometry mismatch: the scatter opens into a V in
#   both the radius and the track error, and the failures sit at the edges of the ±1 % box
#   (the worst plant: r +1.0 %, b −0.7 %). The joint-space controller cannot see that
#   mismatch: tracking q perfectly is not tracking the path. Feeding back the pose (or
#   calibrating r and b better) is what would shrink it.
# * `sweeps/sweep_diffdrive_odometry.toml` sweeps the size of that error to find the
#   largest odometry error at which P(failure) stays below a level (a robustness margin).

# %%
est = mc.failure["ndo"]
print(f"P(failure | SMC + NDO) = {est.p_hat:.3f} [{est.lo:.3f}, {est.hi:.3f}]")
