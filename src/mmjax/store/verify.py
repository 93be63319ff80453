"""Verify results files (``verify.h5``): a sequential test's decision of "P(failure) < bound", written atomically.

Layout (dimension scales ``look``, ``sample``)::

    attrs: kind="mmjax.verify", config, provenance, channels, failure_spec, variant, method, bound, confidence,
           alpha, beta, p0 and p1 (SPRT: bound·(1 ∓ indifference)), indifference, looks (Clopper–Pearson:
           the Bonferroni count), max_rollouts, chunk_size, decision (text), decision_code (−1 "P < bound",
           +1 "P ≥ bound", 0 undecided), complete (decided, or undecided at max_rollouts; false: interrupted,
           rerun to resume), n (rollouts used), k (failures among them), p_hat, ci_low / ci_high (two-sided
           Clopper–Pearson at the confidence; after a sequential stop, indicative), fixed_n_zero (the n a
           fixed-size one-sided Clopper–Pearson test needs with no failure), fixed_n_rate (at the observed rate;
           −1: none decides), statistic (what /path/statistic is)
    /path/n, /path/k (look,)              samples and failures after each chunk
    /path/accept, /path/reject (look,)    the test's boundaries there: "P < bound" where k ≤ accept, "P ≥ bound"
                                          where k ≥ reject
    /path/statistic (look,)               the SPRT's log-likelihood ratio, or the Clopper–Pearson upper bound
    /failed (sample,) bool, /status (sample,)   each sample used: failed the spec; its rollout status
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from mmjax.analysis.failure import clopper_pearson
from mmjax.analysis.sequential import DECISIONS, Monitor, Sprt, fixed_size_n
from mmjax.config import Config
from mmjax.domain.catalog import ChannelInfo
from mmjax.store.files import atomic_h5, dimension_scale, open_results, put, read_channels, read_config, write_header

KIND = "mmjax.verify"


def write_verify_file(path, cfg, prov, channels: ChannelInfo, test, monitor: Monitor, looked, info: dict) -> Path:
    """Write ``verify.h5`` (see the module) of `test` fed as `monitor` was, `looked` the (failed, status) rows of
    each chunk it saw, in order; info: failure_spec, variant, max_rollouts, chunk_size."""
    p = monitor.path() if monitor.n else None
    n, k = (p.n_used, p.k_used) if p is not None else (0, 0)
    complete = bool(monitor.decision) or n >= info["max_rollouts"]
    decision = DECISIONS[monitor.decision] if complete else "incomplete: interrupted before deciding, rerun to resume"
    confidence = Config.of(cfg).verify.confidence
    lo, hi = clopper_pearson(k, n, confidence) if n else (0.0, 1.0)
    rate = fixed_size_n(test.bound, 1 - test.beta, k / n if n else 0.0)
    failed = np.concatenate([c[0] for c in looked]) if looked else np.zeros(0, bool)
    status = np.concatenate([c[1] for c in looked]) if looked else np.zeros(0, np.int32)
    params = (
        {"p0": test.p0, "p1": test.p1, "indifference": test.indifference}
        if isinstance(test, Sprt)
        else {"looks": test.looks}
    )
    with atomic_h5(path) as f:
        write_header(
            f,
            KIND,
            cfg,
            prov,
            channels,
            **info,
            method=test.method,
            bound=test.bound,
            confidence=confidence,
            alpha=test.alpha,
            beta=test.beta,
            **params,
            decision=decision,
            decision_code=int(monitor.decision),
            complete=complete,
            n=n,
            k=k,
            p_hat=k / n if n else float("nan"),
            ci_low=lo,
            ci_high=hi,
            fixed_n_zero=fixed_size_n(test.bound, 1 - test.beta),
            fixed_n_rate=-1 if rate is None else rate,
            statistic=test.statistic_name,
        )
        dimension_scale(f, "look", np.arange(len(monitor.n)), "look: the end of a chunk, in chunk order")
        dimension_scale(f, "sample", np.arange(len(failed)), "Monte Carlo sample index")
        path_n = np.asarray(monitor.n, np.int64)
        put(f, "path/n", path_n, "samples", "samples after the look", dims=("look",))
        put(f, "path/k", np.asarray(monitor.k, np.int64), "samples", "failures after the look", dims=("look",))
        accept, reject = (np.asarray(x, np.int64) for x in (monitor.accept, monitor.reject))
        put(f, "path/accept", accept, "samples", "'P < bound' where k ≤ this", dims=("look",))
        put(f, "path/reject", reject, "samples", "'P ≥ bound' where k ≥ this", dims=("look",))
        stat = test.statistic(np.asarray(monitor.k), path_n) if monitor.n else np.zeros(0)
        put(f, "path/statistic", np.asarray(stat, np.float64), None, test.statistic_name, dims=("look",))
        put(f, "failed", failed, None, f"the sample fails {info['failure_spec']}", dims=("sample",))
        put(f, "status", status, None, "rollout status of the sample", dims=("sample",))
    return Path(path)


@dataclasses.dataclass
class VerifyData:
    """A ``verify.h5`` read back: attrs (the decision and the test), path {n, k, accept, reject, statistic}
    (look,), failed and status (sample,)."""

    cfg: Config
    attrs: dict
    channels: ChannelInfo
    path: dict
    failed: np.ndarray
    status: np.ndarray


def read_verify(path) -> VerifyData:
    with open_results(path, KIND) as f:
        return VerifyData(
            read_config(f.attrs),
            dict(f.attrs),
            read_channels(f.attrs),
            {k: f[f"path/{k}"][()] for k in f["path"]},
            f["failed"][()],
            f["status"][()],
        )
