"""Per-sample metrics accumulated inside the scan carry (memory O(samples)).

Their names, units and descriptions are in `mmjax.domain.catalog.METRIC_INFO`;
result codes are `mmjax.domain.choices.Status`.

`init_metrics` makes the accumulator, `update_metrics` folds one time step
into it, `finalize_metrics` turns it into named metrics. All pure and
vmappable. Units follow the channels: z1 in the units of q, τ in the units of
the inputs. For models with a pose (a mobile base) the base position error
|(x, y) − (x_d, y_d)| (m) of the reconstructed pose is accumulated as well
(`POSE_METRICS` in the catalog), and for models with angles (`Model.angles`) the largest
|Δ angle| of one step (`ANGLE_METRICS`, defined for a failed sample too: over its steps before the failing one);
the metric set is static per model.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from mmjax.core.fastmath import maximum
from mmjax.core.svec import SVec, any_true, cmap, to_arrays, total
from mmjax.domain.choices import Status


class StepSignals(NamedTuple):
    """What one time step contributes: each (n,) unless noted."""

    z1: jnp.ndarray
    tau: jnp.ndarray  # applied (after saturation)
    saturated: jnp.ndarray  # bool (n,)
    d_lumped: jnp.ndarray  # what the observer should estimate
    d_hat: jnp.ndarray
    base_error: jnp.ndarray | None = None  # |(x, y) − (x_d, y_d)| () (m), models with a pose
    angle_step: jnp.ndarray | None = None  # the largest |Δ angle| of the step () (rad), models with angles


class Accumulator(NamedTuple):
    sse: jnp.ndarray  # Σ z1² over all steps (n,)
    sse_late: jnp.ndarray  # Σ z1² over steps after the transient (n,)
    max_late: jnp.ndarray  # max |z1| after the transient (n,)
    last_bad: jnp.ndarray  # last step index with |z1| ≥ tol (n,), −1 if none
    tau_sq: jnp.ndarray  # Σ τ² (n,)
    tau_peak: jnp.ndarray  # max |τ| (n,)
    sat_steps: jnp.ndarray  # steps with any channel saturated ()
    chatter: jnp.ndarray  # Σ |τ_i − τ_{i−1}| (n,)
    prev_tau: jnp.ndarray  # (n,)
    obs_sq: jnp.ndarray  # Σ (d_lumped − d̂)² (n,)
    obs_sq_late: jnp.ndarray  # (n,)
    status: jnp.ndarray  # int32 result code ()
    fail_step: jnp.ndarray  # int32 step of divergence, −1 if none ()
    # models with a pose only (None otherwise): base position error e = |(x, y) − (x_d, y_d)|
    base_sq: jnp.ndarray | None = None  # Σ e² ()
    base_sq_late: jnp.ndarray | None = None  # Σ e² after the transient ()
    base_max_late: jnp.ndarray | None = None  # max e after the transient ()
    # models with angles only (None otherwise)
    max_angle_step: jnp.ndarray | None = None  # the largest |Δ angle| of one step () (rad)


def base_position_error(pose, pose_d):
    """|(x, y) − (x_d, y_d)| (m), (): the pose starts with the planar base position."""
    e = pose[:2] - pose_d[:2]
    return jnp.sqrt(total(e * e))


def init_metrics(n: int, dtype, n_pose: int = 0, angles: bool = False) -> Accumulator:
    """Zero accumulator for n channels, per-channel sums as `SVec`s (the engine's layout);
    with ``n_pose > 0`` it also holds the base error sums, with `angles` the largest angle step."""
    z = SVec.of(jnp.zeros((n,), dtype))
    last_bad = SVec.of(jnp.full((n,), -1, jnp.int32))
    base = {}
    if n_pose:
        e = jnp.zeros((), dtype)
        base = dict(base_sq=e, base_sq_late=e, base_max_late=e)
    if angles:
        base["max_angle_step"] = jnp.zeros((), dtype)
    return Accumulator(
        sse=z,
        sse_late=z,
        max_late=z,
        last_bad=last_bad,
        tau_sq=z,
        tau_peak=z,
        sat_steps=jnp.zeros((), jnp.int32),
        chatter=z,
        prev_tau=z,
        obs_sq=z,
        obs_sq_late=z,
        status=jnp.zeros((), jnp.int32),
        fail_step=jnp.full((), -1, jnp.int32),
        **base,
    )


def update_metrics(acc: Accumulator, sig: StepSignals, i, transient_steps: int, tol: float):
    """Fold step i (int32 scalar) into the accumulator (signals as arrays or `SVec`s, like `acc`)."""
    late = i >= transient_steps
    z2 = sig.z1 * sig.z1
    err = sig.d_lumped - sig.d_hat
    e2 = err * err
    abs_z = abs(sig.z1)

    def where_late(x, other):
        return cmap(lambda a, b: jnp.where(late, a, b), x, other)

    if acc.base_sq is not None:
        e, e2b = sig.base_error, sig.base_error * sig.base_error
        acc = acc._replace(
            base_sq=acc.base_sq + e2b,
            base_sq_late=acc.base_sq_late + jnp.where(late, e2b, 0.0),
            base_max_late=jnp.where(late, maximum(acc.base_max_late, e), acc.base_max_late),
        )
    if acc.max_angle_step is not None:
        acc = acc._replace(max_angle_step=maximum(acc.max_angle_step, sig.angle_step))
    return acc._replace(
        sse=acc.sse + z2,
        sse_late=acc.sse_late + where_late(z2, 0.0),
        max_late=where_late(cmap(maximum, acc.max_late, abs_z), acc.max_late),
        last_bad=cmap(lambda a, b: jnp.where(a >= tol, i, b), abs_z, acc.last_bad),
        tau_sq=acc.tau_sq + sig.tau * sig.tau,
        tau_peak=cmap(maximum, acc.tau_peak, abs(sig.tau)),
        sat_steps=acc.sat_steps + any_true(sig.saturated).astype(jnp.int32),
        chatter=acc.chatter + cmap(lambda d: jnp.where(i > 0, jnp.abs(d), 0.0), sig.tau - acc.prev_tau),
        prev_tau=sig.tau,
        obs_sq=acc.obs_sq + e2,
        obs_sq_late=acc.obs_sq_late + where_late(e2, 0.0),
    )


def mark_failure(acc: Accumulator, failed, code, i) -> Accumulator:
    """Record the first failure (code, step); later ones are ignored."""
    first = failed & (acc.fail_step < 0)
    return acc._replace(
        status=jnp.where(first, code, acc.status).astype(jnp.int32),
        fail_step=jnp.where(first, i, acc.fail_step).astype(jnp.int32),
    )


def finalize_metrics(acc: Accumulator, n_steps: int, transient_steps: int, dt: float) -> dict:
    """Accumulator -> {metric name: array}; per-channel metrics have shape (n,)."""
    acc = to_arrays(acc)
    n_late = max(n_steps - transient_steps, 1)
    # last_bad = −1 (never off tolerance) gives 0; still off tolerance at the last step: never settled (+inf)
    settle = jnp.where(jnp.any(acc.last_bad >= n_steps - 1), jnp.inf, jnp.max((acc.last_bad + 1) * dt))
    status = jnp.where((acc.status == Status.OK) & (acc.sat_steps > 0), int(Status.SATURATED), acc.status).astype(
        jnp.int32
    )
    out = {
        "rms_z1": jnp.sqrt(acc.sse / n_steps),
        "rms_z1_late": jnp.sqrt(acc.sse_late / n_late),
        "rms_total": jnp.sqrt(jnp.sum(acc.sse) / n_steps),
        "rms_total_late": jnp.sqrt(jnp.sum(acc.sse_late) / n_late),
        "max_z1_late": acc.max_late,
        "settling_time": settle,
        "rms_tau": jnp.sqrt(acc.tau_sq / n_steps),
        "peak_tau": acc.tau_peak,
        "saturation_fraction": acc.sat_steps.astype(acc.sse.dtype) / n_steps,
        "chattering": acc.chatter / max(n_steps - 1, 1),
        "rms_obs_error": jnp.sqrt(acc.obs_sq / n_steps),
        "rms_obs_error_late": jnp.sqrt(acc.obs_sq_late / n_late),
        "status": status,
        "fail_time": jnp.where(acc.fail_step >= 0, acc.fail_step * dt, jnp.nan).astype(acc.sse.dtype),
    }
    if acc.base_sq is not None:
        out["rms_base_error"] = jnp.sqrt(acc.base_sq / n_steps)
        out["rms_base_error_late"] = jnp.sqrt(acc.base_sq_late / n_late)
        out["max_base_error_late"] = acc.base_max_late
    if acc.max_angle_step is not None:
        out["max_angle_step"] = acc.max_angle_step
    # a diverged or non-finite sample has no metrics over the horizon: NaN, not the values it froze at
    # (its status and fail_time say what happened; statistics count it apart, failure specs count it failed);
    # max_angle_step stays: it says whether the steps up to the failure were resolved
    failed = (acc.status == Status.DIVERGED) | (acc.status == Status.NON_FINITE)
    for k in out:
        if k not in ("status", "fail_time", "max_angle_step"):
            out[k] = jnp.where(failed, jnp.nan, out[k]).astype(out[k].dtype)
    return out
