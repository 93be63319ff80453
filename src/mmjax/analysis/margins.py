"""Robustness margins: the largest uncertainty scale at which P(failure) stays at or below a level."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from mmjax.analysis.failure import clopper_pearson


class RobustnessMargin(NamedTuple):
    """The largest uncertainty scale at which P(failure) stays ≤ level (among the scales run).

    estimate: from the point estimates k/n; lo: from the Clopper–Pearson upper
    bounds (P(failure) ≤ level certified at every scale up to it); hi: from the
    lower bounds (P(failure) > level not yet certified below it). NaN when
    even the smallest scale fails the test; `censored` when the estimate is
    the largest scale run (the true margin may be larger).
    """

    level: float
    estimate: float
    lo: float
    hi: float
    censored: bool


def robustness_margin(scale, k, n, level: float, confidence: float = 0.95) -> RobustnessMargin:
    """Robustness margin along one uncertainty axis.

    scale: (m,) scale values; k, n: (m,) failures and samples at each scale;
    level: the failure-probability level; confidence: of the Clopper–Pearson intervals.
    """
    scale, k, n = (np.asarray(x) for x in (scale, k, n))
    order = np.argsort(scale)
    scale, k, n = scale[order].astype(float), k[order], n[order]
    p = k / np.maximum(n, 1)
    ci = np.array(
        [clopper_pearson(int(a), int(b), confidence) if b > 0 else (np.nan, np.nan) for a, b in zip(k, n, strict=True)]
    )

    def largest(passes):
        passes = np.where(np.isnan(passes), False, passes).astype(bool)
        if not passes[0]:
            return np.nan
        first_bad = np.flatnonzero(~passes)
        return scale[-1] if first_bad.size == 0 else scale[first_bad[0] - 1]

    est = largest(p <= level)
    return RobustnessMargin(
        level=float(level),
        estimate=float(est),
        lo=float(largest(ci[:, 1] <= level)),
        hi=float(largest(ci[:, 0] <= level)),
        censored=bool(np.isfinite(est) and est == scale[-1]),
    )
