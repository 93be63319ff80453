"""The rare-event job: P(``mc.failure``) far below what plain Monte Carlo resolves, by subset simulation and
by cross-entropy importance sampling (`mmjax.search.rare_event`), in standard normal space over the box.

Every subset-simulation level, every cross-entropy iteration and the final importance sample is one journal
entry of ``rare.chunks/`` when done (its random numbers keyed by (seed, method, level)), so a killed run
resumes after its last finished level and writes the same ``rare.h5`` as an uninterrupted one; the file
is written atomically at the end (`mmjax.store.rare`). Every level runs through one compiled program.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import jax
import numpy as np

from mmjax.config.rare import check_rare_inputs
from mmjax.config.schema import ConfigError
from mmjax.domain.catalog import ChannelInfo
from mmjax.engine.box import UncertaintyBox
from mmjax.engine.journal import ChunkJournal
from mmjax.engine.output import output_folder, run_folder
from mmjax.engine.spec import RunSpec
from mmjax.runtime import provenance
from mmjax.search.rare_event import (
    CLUSTER,
    FINAL_LEVEL,
    START_LEVEL,
    compare_intervals,
    cross_entropy,
    failure_samples,
    fit_mixture,
    importance_estimate,
    level_rng,
    plain_mc_samples,
    rollout_limit_state,
    subset_simulation,
)
from mmjax.store.rare import write_rare_file

log = logging.getLogger("mmjax")
CE_PHASE = 1000  # journal entries: subset level j -> j, cross-entropy iteration t -> CE_PHASE + t
FINAL_PHASE = 2 * CE_PHASE - 1  # the final importance sample
LIMIT_KEYS = ("min_ess_fraction", "max_weight_share", "max_cov_ratio")  # [rare]'s limits of the weights' diagnostics


@dataclasses.dataclass
class RareRun:
    """What the rare-event job did: the results file, the seconds of each method, the rollouts."""

    path: Path
    seconds: dict


def chunk_rows(section, devices: int) -> int:
    """Rows per device and call: ``rare.chunk_size``, or (``auto``) one Markov step of every chain per call."""
    if section.chunk_size != "auto":
        return int(section.chunk_size)
    return max(-(-round(section.samples_per_level * section.p0) // devices), 1)


def run_rare(spec: RunSpec, out_dir=None, progress: bool | None = None, overwrite: bool = False) -> RareRun:
    """The ``rare`` job (see the module) -> ``rare.h5``."""
    section = spec.config.rare
    check_rare_inputs(spec.config)  # refused before compiling
    box = UncertaintyBox.of(spec)
    if box.d == 0:
        raise ConfigError(
            "uncertainty: the box is a point (nothing is drawn); give [uncertainty] ranges for mmjax rare"
        )
    spec.log_monitor("rare")
    with run_folder(output_folder(spec, out_dir), "rare.h5", spec.config.json, overwrite) as out:
        return _rare(spec, section, box, out, overwrite)


def _journaled(journal: ChunkJournal, offset: int):
    """The `phase` of the estimators: entry offset + c from the journal, or computed now and journaled."""

    def phase(c, name, compute):
        entry = offset + (FINAL_PHASE - offset if c == FINAL_LEVEL else c)
        if entry in journal.done():
            log.info(f"rare: {name} already done (journal)")
            return journal.read(entry)
        arrays = {k: np.asarray(v) for k, v in compute().items()}
        journal.write(entry, arrays)
        log.info(f"rare: {name} done ({int(arrays['rollouts'])} rollouts)")
        return arrays

    return phase


def _unique_failures(z, y, fail, zmap, log_w=None) -> dict:
    """The distinct failure samples (a Markov chain repeats a state it does not leave) in the order found."""
    z, y, fail = np.asarray(z).reshape(-1, np.shape(z)[-1]), np.asarray(y).reshape(-1), np.asarray(fail).reshape(-1)
    idx = np.flatnonzero(fail.astype(bool))
    _, first = np.unique(z[idx], axis=0, return_index=True)
    idx = idx[np.sort(first)]
    out = {"fail_z": z[idx], "fail_x": zmap(z[idx]) if len(idx) else np.zeros((0, z.shape[1])), "fail_y": y[idx]}
    if log_w is not None:
        out["fail_log_w"] = np.asarray(log_w).reshape(-1)[idx]
    return out


def _padded(a, k: int, key: str) -> np.ndarray:
    """A mixture's pi (K,) or mu, s (K, d) padded to k components (pi 0, mu and s NaN)."""
    a = np.asarray(a, np.float64)
    pad = np.full((k - len(a),) + a.shape[1:], 0.0 if key == "pi" else np.nan)
    return np.concatenate([a, pad])


def _rare(spec: RunSpec, section, box: UncertaintyBox, out: Path, overwrite: bool) -> RareRun:
    cfg = spec.config
    journal = ChunkJournal(out / "rare.chunks", cfg.json, {"phases": "rare"}, overwrite)
    g, zmap = rollout_limit_state(spec, box, chunk_rows(section, jax.local_device_count()))
    seed = spec.seed + section.seed
    seconds, subset, importance = {}, None, None
    budget = section.max_rollouts
    if section.method in ("both", "subset"):
        r = subset_simulation(
            g,
            section.samples_per_level,
            section.p0,
            section.max_levels,
            seed,
            section.target_acceptance,
            section.confidence,
            budget,
            _journaled(journal, 0),
        )
        levels = r["levels"]
        z = np.stack([lev["z"] for lev in levels])
        L, N, d = z.shape
        subset = {
            **{
                k: r[k]
                for k in ("estimate", "cov", "ci_low", "ci_high", "rollouts", "converged", "status", "budget_reached")
            },
            "plain_mc_samples": plain_mc_samples(r["estimate"], r["cov"]),
            "samples_per_level": section.samples_per_level,
            "p0": section.p0,
            "z": z,
            "x": zmap(z.reshape(-1, d)).reshape(L, N, d),
            **{k: np.stack([np.asarray(lev[k]) for lev in levels]) for k in ("y", "fail", "chain")},
            **{k: np.array([float(lev[k]) for lev in levels]) for k in ("threshold", "p", "gamma", "delta")},
            "acceptance": np.array([np.mean(lev["accept"]) if len(lev["accept"]) else np.nan for lev in levels]),
            "lam": np.array([lev["lam"][-1] if len(lev["lam"]) else np.nan for lev in levels]),
            **_unique_failures(
                z, np.stack([lev["y"] for lev in levels]), np.stack([lev["fail"] for lev in levels]), zmap
            ),
        }
        seconds["subset"] = g.seconds
        log.info(
            f"rare {spec.name}: subset simulation P = {r['estimate']:.4g} (CoV {r['cov']:.3f}, "
            f"[{r['ci_low']:.3g}, {r['ci_high']:.3g}]) in {L} levels, {r['rollouts']} rollouts"
        )
        if not r["converged"]:
            log.warning(f"rare {spec.name}: subset simulation {r['status']}")
    if section.method in ("both", "importance"):
        t0, n0 = g.seconds, g.rollouts
        init, start = None, "origin"
        if section.start in ("auto", "subset") and subset is not None:
            zf = failure_samples(r["levels"])
            if len(zf) >= 2:
                init = fit_mixture(
                    zf, np.ones(len(zf)), section.ce_components, section.ce_std, level_rng(seed, CLUSTER, START_LEVEL)
                )
                start = "subset"
        phase = _journaled(journal, CE_PHASE)
        reserve = min(section.final_samples, budget // 2) if budget else 0
        ce = cross_entropy(
            g,
            box.d,
            section.ce_samples,
            section.ce_rho,
            section.ce_iterations,
            seed,
            init,
            section.ce_std,
            section.ce_components,
            budget,
            reserve,
            phase,
        )
        m = min(section.final_samples, budget - ce["rollouts"]) if budget else section.final_samples
        fin = importance_estimate(
            g,
            ce,
            m,
            seed,
            section.confidence,
            ce["converged"],
            ce["reason"],
            section.min_ess_fraction,
            section.max_weight_share,
            section.max_cov_ratio,
            phase,
        )
        its = ce["iterations"]
        rollouts = ce["rollouts"] + m
        k_max = max([len(it["pi"]) for it in its] + [len(it["next_pi"]) for it in its])
        importance = {
            **{
                k: fin[k]
                for k in (
                    "estimate",
                    "cov",
                    "ci_low",
                    "ci_high",
                    "status",
                    "raw_estimate",
                    "raw_cov",
                    "ess",
                    "ess_fraction",
                    "max_weight_share",
                    "cov_half",
                    "cov_ratio",
                    "component_share",
                )
            },
            "rollouts": rollouts,
            "converged": ce["converged"],
            "start": start,
            "budget_reached": bool(ce["budget_reached"] or m < section.final_samples),
            "limits": {k: getattr(section, k) for k in LIMIT_KEYS},
            "plain_mc_samples": plain_mc_samples(fin["estimate"], fin["cov"]),
            "level": np.array([float(it["level"]) for it in its]),
            "elites": np.array([int(it["elites"]) for it in its]),
            **{k: np.stack([_padded(it[k], k_max, k) for it in its]) for k in ("pi", "mu", "s")},
            "ce_z": np.stack([it["z"] for it in its]),
            "ce_y": np.stack([it["y"] for it in its]),
            "ce_fail": np.stack([it["fail"] for it in its]),
            **{f"final_{k}": np.asarray(ce[k]) for k in ("pi", "mu", "s")},
            "z": fin["z"],
            "x": zmap(fin["z"]),
            "y": fin["y"],
            "fail": fin["fail"],
            "component": fin["component"],
            "log_w": fin["log_w"],
            **_unique_failures(fin["z"], fin["y"], fin["fail"], zmap, fin["log_w"]),
        }
        seconds["importance"] = g.seconds - t0
        log.info(
            f"rare {spec.name}: importance sampling P = {fin['raw_estimate']:.4g} (CoV {fin['raw_cov']:.3f}) "
            f"after {len(its)} cross-entropy iterations ({len(ce['pi'])} components), {g.rollouts - n0} "
            f"rollouts: {fin['status']}"
        )
        if fin["status"] != "converged":
            log.warning(f"rare {spec.name}: importance sampling gives no estimate: {fin['status']}")
    agreement = compare_intervals(subset, importance) if subset and importance else "not compared: one method"
    if agreement == "disjoint":
        log.warning(f"rare {spec.name}: subset simulation's and importance sampling's intervals do not overlap")
    names = {"names": box.names, "lo": box.lo, "hi": box.hi, "nominal": box.nominal, "marginal": zmap.kinds}
    path = write_rare_file(
        out / "rare.h5",
        cfg,
        provenance(spec.seed),
        ChannelInfo.of(spec.model),
        names,
        subset=subset,
        importance=importance,
        seconds=seconds,
        confidence=section.confidence,
        agreement=agreement,
        max_rollouts=budget,
    )
    return RareRun(path, seconds)


__all__ = ["RareRun", "chunk_rows", "run_rare"]
