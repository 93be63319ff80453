"""Rare-event results files (``rare.h5``), written atomically, read back.

Layout (dimension scales ``parameter``, ``subset_level``, ``subset_sample``, ``ce_iteration``, ``ce_sample``,
``ce_component``, ``final_component``, ``final_sample``, ``subset_failure``, ``importance_failure``)::

    attrs: kind="mmjax.rare", config, provenance, channels, failure (mc.failure), methods, confidence,
           seconds_<phase>, max_rollouts (each method's budget; 0: none), agreement (method = "both": "overlap"
           or "disjoint", the two intervals; else "not compared: why")
    /parameter (d,)                              the box's coordinates (names); one standard normal each
    /box/lo, /box/hi, /box/nominal (d,)          physical bounds (the box) and nominal values (NaN: none)
    /box/marginal (d,)                           what maps z to the input: "uniform" (over [lo, hi]) or the
                                                 parameter's dist (normal, lognormal, beta, triangular, data)
    /subset attrs: estimate, cov, ci_low, ci_high, confidence, rollouts, converged, status ("converged" or
                   "not converged: why"), budget_reached, samples_per_level, p0, levels, plain_mc_samples
                   (what plain Monte Carlo needs for the same CoV)
    /subset/threshold, /subset/p, /subset/gamma, /subset/delta, /subset/acceptance, /subset/lam (L,)
        per level: the next level's threshold on the surrogate (the last: 1, the failure), the conditional
        probability of reaching it, Au & Beck's chain correlation γ and the level's CoV δ, the mean
        acceptance of its Markov chains and the last spread factor λ (level 0: independent, NaN)
    /subset/z, /subset/x (L, N, d), /subset/y, /subset/fail, /subset/chain (L, N)
        every level's samples: standard normal, physical, surrogate, failed, its chain (−1: level 0)
    /subset/failures/z, /subset/failures/x (K, d), /subset/failures/y (K,)   the failure samples found
    /importance attrs: estimate, cov, ci_low, ci_high (NaN unless status is "converged"), confidence, rollouts,
                       converged (the cross-entropy), status ("converged", or "not converged: why": the
                       cross-entropy did not converge or the weights failed a diagnostic), budget_reached,
                       raw_estimate, raw_cov (mean(1_F φ/q) and its CoV, reported or not), the diagnostics
                       ess, ess_fraction (ESS / final samples), max_weight_share, cov_half, cov_ratio and their
                       limits limit_min_ess_fraction, limit_max_weight_share, limit_max_cov_ratio, ce_samples,
                       final_samples, start, plain_mc_samples
    /importance/level, /importance/elites (T,), /importance/pi (T, K), /importance/mu, /importance/s (T, K, d)
        per cross-entropy iteration: the elite level on the surrogate (1: the failure), the elite count, the
        Gaussian mixture sampled (weights, means, stds; K the most components of any, unused ones pi 0, NaN)
    /importance/ce_z (T, M, d), /importance/ce_y, /importance/ce_fail (T, M)   its samples
    /importance/final_pi (K_f,), /importance/final_mu, /importance/final_s (K_f, d)   the importance density
    /importance/component_share (K_f,)   each component's share of Σ 1_F φ/q in the final estimate
    /importance/z, /importance/x (M_f, d), /importance/y, /importance/fail, /importance/component,
    /importance/log_w (M_f,)   the final estimate's samples, their component and log-weights log φ(z) − log q(z)
    /importance/failures/z, /importance/failures/x (K, d), /importance/failures/y, /importance/failures/log_w (K,)
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from mmjax.config import Config
from mmjax.domain.catalog import ChannelInfo
from mmjax.store.files import atomic_h5, dimension_scale, open_results, put, read_channels, read_config, write_header

KIND = "mmjax.rare"
ESTIMATE_KEYS = (
    "estimate",
    "cov",
    "ci_low",
    "ci_high",
    "rollouts",
    "converged",
    "plain_mc_samples",
    "status",
    "budget_reached",
)
DIAGNOSTIC_KEYS = ("raw_estimate", "raw_cov", "ess", "ess_fraction", "max_weight_share", "cov_half", "cov_ratio")


def write_rare_file(
    path,
    cfg,
    prov,
    channels: ChannelInfo,
    box: dict,
    *,
    subset: dict | None,
    importance: dict | None,
    seconds: dict,
    confidence: float,
    agreement: str,
    max_rollouts: int,
) -> Path:
    """Write ``rare.h5`` (see the module docstring); box: {names, lo, hi, nominal, marginal}; subset / importance:
    the arrays of `mmjax.jobs.rare` (None: not run)."""
    names = list(box["names"])
    methods = [m for m, r in (("subset", subset), ("importance", importance)) if r is not None]
    with atomic_h5(path) as f:
        write_header(
            f,
            KIND,
            cfg,
            prov,
            channels,
            failure=Config.of(cfg).mc.failure,
            methods=methods,
            confidence=confidence,
            agreement=agreement,
            max_rollouts=int(max_rollouts),
            **{f"seconds_{k}": float(v) for k, v in seconds.items()},
        )
        dimension_scale(f, "parameter", names, "box coordinates; one standard normal each")
        for k in ("lo", "hi", "nominal"):
            put(
                f,
                f"box/{k}",
                np.asarray(box[k], np.float64),
                description=f"{k} of each box coordinate (physical, SI)",
                dims=("parameter",),
            )
        put(
            f,
            "box/marginal",
            np.array(box["marginal"], dtype=str),
            description="the marginal mapping z to the input: uniform over [lo, hi], or the parameter's distribution",
            dims=("parameter",),
        )
        if subset is not None:
            _write_subset(f, subset, confidence)
        if importance is not None:
            _write_importance(f, importance, confidence)
    return Path(path)


def _attrs(group, r: dict, confidence: float, **extra) -> None:
    kinds = {"converged": bool, "budget_reached": bool, "rollouts": int, "status": str}
    group.attrs.update({k: kinds.get(k, float)(r[k]) for k in ESTIMATE_KEYS}, confidence=confidence, **extra)


def _failures(f, group: str, dim: str, z, x, y, log_w=None) -> None:
    dimension_scale(f, dim, np.arange(len(y)), f"failure sample ({group})")
    put(f, f"{group}/failures/z", z, description="failure samples found, standard normal", dims=(dim, "parameter"))
    put(f, f"{group}/failures/x", x, description="failure samples found, physical", dims=(dim, "parameter"))
    put(f, f"{group}/failures/y", y, description="their failure surrogate (> 1: fails)", dims=(dim,))
    if log_w is not None:
        put(f, f"{group}/failures/log_w", log_w, description="their log-weight log phi(z) - log q(z)", dims=(dim,))


def _write_subset(f, r: dict, confidence: float) -> None:
    L, N = np.shape(r["y"])
    dimension_scale(f, "subset_level", np.arange(L), "subset simulation level")
    dimension_scale(f, "subset_sample", np.arange(N), "sample of a level")
    g = f.create_group("subset")
    _attrs(g, r, confidence, samples_per_level=int(r["samples_per_level"]), p0=float(r["p0"]), levels=L)
    per_level = {
        "threshold": "the next level's threshold on the failure surrogate (last level: 1, the failure)",
        "p": "conditional probability of the next level (last level: of failure)",
        "gamma": "Au & Beck's correlation factor of the level's Markov chains",
        "delta": "coefficient of variation of the level's conditional probability",
        "acceptance": "mean acceptance rate of the level's Markov chains (level 0: NaN)",
        "lam": "spread factor of the conditional sampling at the level's end (level 0: NaN)",
    }
    for k, desc in per_level.items():
        put(f, f"subset/{k}", np.asarray(r[k], np.float64), description=desc, dims=("subset_level",))
    put(
        f,
        "subset/z",
        r["z"],
        description="every level's samples, standard normal",
        dims=("subset_level", "subset_sample", "parameter"),
    )
    put(
        f,
        "subset/x",
        r["x"],
        description="every level's samples, physical",
        dims=("subset_level", "subset_sample", "parameter"),
    )
    put(
        f,
        "subset/y",
        r["y"],
        description="their failure surrogate (> 1: fails)",
        dims=("subset_level", "subset_sample"),
    )
    put(
        f,
        "subset/fail",
        np.asarray(r["fail"], np.int8),
        description="1 where the sample fails mc.failure",
        dims=("subset_level", "subset_sample"),
    )
    put(
        f,
        "subset/chain",
        r["chain"],
        description="the Markov chain of the sample (-1: level 0, independent)",
        dims=("subset_level", "subset_sample"),
    )
    _failures(f, "subset", "subset_failure", r["fail_z"], r["fail_x"], r["fail_y"])


def _write_importance(f, r: dict, confidence: float) -> None:
    T, M = np.shape(r["ce_y"])
    dimension_scale(f, "ce_iteration", np.arange(T), "cross-entropy iteration")
    dimension_scale(f, "ce_sample", np.arange(M), "sample of a cross-entropy iteration")
    dimension_scale(f, "final_sample", np.arange(len(r["y"])), "sample of the final importance-sampling estimate")
    g = f.create_group("importance")
    _attrs(
        g,
        r,
        confidence,
        **{k: float(r[k]) for k in DIAGNOSTIC_KEYS},
        ce_samples=M,
        final_samples=len(r["y"]),
        start=str(r["start"]),
        **{f"limit_{k}": float(v) for k, v in r["limits"].items()},
    )
    dimension_scale(f, "ce_component", np.arange(np.shape(r["pi"])[1]), "component of a cross-entropy mixture")
    dimension_scale(f, "final_component", np.arange(len(r["final_pi"])), "component of the importance density")
    put(
        f,
        "importance/level",
        r["level"],
        description="elite level on the failure surrogate (1: the failure)",
        dims=("ce_iteration",),
    )
    put(f, "importance/elites", r["elites"], description="elite samples of the iteration", dims=("ce_iteration",))
    put(
        f,
        "importance/pi",
        r["pi"],
        description="component weights of the mixture sampled (0: unused)",
        dims=("ce_iteration", "ce_component"),
    )
    put(
        f,
        "importance/mu",
        r["mu"],
        description="component means of the mixture sampled (NaN: unused)",
        dims=("ce_iteration", "ce_component", "parameter"),
    )
    put(
        f,
        "importance/s",
        r["s"],
        description="component stds of the mixture sampled (NaN: unused)",
        dims=("ce_iteration", "ce_component", "parameter"),
    )
    put(
        f,
        "importance/ce_z",
        r["ce_z"],
        description="the iteration's samples, standard normal",
        dims=("ce_iteration", "ce_sample", "parameter"),
    )
    put(f, "importance/ce_y", r["ce_y"], description="their failure surrogate", dims=("ce_iteration", "ce_sample"))
    put(
        f,
        "importance/ce_fail",
        np.asarray(r["ce_fail"], np.int8),
        description="1 where the sample fails",
        dims=("ce_iteration", "ce_sample"),
    )
    put(
        f,
        "importance/final_pi",
        r["final_pi"],
        description="component weights of the importance density",
        dims=("final_component",),
    )
    put(
        f,
        "importance/final_mu",
        r["final_mu"],
        description="component means of the importance density",
        dims=("final_component", "parameter"),
    )
    put(
        f,
        "importance/final_s",
        r["final_s"],
        description="component stds of the importance density",
        dims=("final_component", "parameter"),
    )
    put(
        f,
        "importance/component_share",
        r["component_share"],
        description="each component's share of the sum of 1_F phi/q over the final samples",
        dims=("final_component",),
    )
    put(
        f,
        "importance/component",
        np.asarray(r["component"], np.int64),
        description="the component each final sample was drawn from",
        dims=("final_sample",),
    )
    put(f, "importance/z", r["z"], description="the final samples, standard normal", dims=("final_sample", "parameter"))
    put(f, "importance/x", r["x"], description="the final samples, physical", dims=("final_sample", "parameter"))
    put(f, "importance/y", r["y"], description="their failure surrogate", dims=("final_sample",))
    put(
        f,
        "importance/fail",
        np.asarray(r["fail"], np.int8),
        description="1 where the sample fails",
        dims=("final_sample",),
    )
    put(f, "importance/log_w", r["log_w"], description="log phi(z) - log q(z)", dims=("final_sample",))
    _failures(f, "importance", "importance_failure", r["fail_z"], r["fail_x"], r["fail_y"], r["fail_log_w"])


@dataclasses.dataclass
class RareData:
    """A rare-event file read back: box {names, lo, hi, nominal, marginal}; subset / importance: {attrs...,
    arrays...} (None: not run)."""

    cfg: Config
    channels: ChannelInfo
    attrs: dict
    names: list
    box: dict
    subset: dict | None
    importance: dict | None


def _group(f, name: str) -> dict:
    out = dict(f[name].attrs)
    for k, v in f[name].items():
        if hasattr(v, "keys"):
            out[k] = {kk: vv[()] for kk, vv in v.items()}
        else:
            out[k] = v[()]
    return out


def read_rare(path) -> RareData:
    with open_results(path, KIND) as f:
        names = [s.decode() if isinstance(s, bytes) else str(s) for s in f["parameter"][()]]
        box = {k: f[f"box/{k}"][()] for k in ("lo", "hi", "nominal")}
        box["marginal"] = [s.decode() if isinstance(s, bytes) else str(s) for s in f["box/marginal"][()]]
        subset = _group(f, "subset") if "subset" in f else None
        imp = _group(f, "importance") if "importance" in f else None
        for r in (subset, imp):
            for k in ("start", "status"):
                if r is not None and isinstance(r.get(k), bytes):
                    r[k] = r[k].decode()
        return RareData(read_config(f.attrs), read_channels(f.attrs), dict(f.attrs), names, box, subset, imp)
