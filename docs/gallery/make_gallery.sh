#!/usr/bin/env bash
# Makes the README gallery (docs/gallery/*.png) with mmjax's own commands, at reduced sizes
# (samples, horizon, steps as given below; each figure states its conditions). Run from the repository root.
set -euo pipefail
R=results/gallery
G=docs/gallery
small() { mmjax -q report "$1" --out "$(dirname "$1")/small" --format md --dpi 60 > /dev/null; }

mmjax -q simulate --out $R/paper
small $R/paper/simulate.h5 && cp $R/paper/small/fig2_tracking.png $G/simulate_fig2_tracking.png

mmjax -q mc sweeps/mc_paper_mass20_payload_multisine.toml --samples 256 --out $R/mc
small $R/mc/mc.h5 && cp $R/mc/small/hist_rms_total_late.png $G/mc_hist_rms_total_late.png

mmjax -q sweep sweeps/sweep_c1_k.toml --samples 16 --set simulation.horizon=2 --set simulation.transient=1 --out $R/c1k
small $R/c1k/sweep.h5 && cp $R/c1k/small/heatmap_p95_rms_total_late_c1_k.png $G/sweep_heatmap_p95_c1_k.png

mmjax -q sweep sweeps/sweep_bandwidth_disturbance.toml --samples 16 --set simulation.horizon=2 \
    --set simulation.transient=1 --out $R/bw
small $R/bw/sweep.h5 && cp $R/bw/small/margin_disturbance_vs_bandwidth.png $G/sweep_margin_disturbance_vs_bandwidth.png

mmjax -q tune sweeps/tune_paper_mass20_payload_multisine.toml --set tune.steps=20 --set tune.val_samples=64 --out $R/tune
small $R/tune/tune.h5 && cp $R/tune/small/loss_curve.png $G/tune_loss_curve.png
mmjax -q compare compare_paper_laws --samples 256 --format md --dpi 60 --out $R/compare
cp $R/compare/compare/compare_exceedance.png $G/compare_exceedance.png
ls -l $G/*.png
