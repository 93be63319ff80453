"""Structural choices and result codes, as named enums (one place for all of them).

The string enums compare equal to their values (``Switching.SAT == "sat"``),
so configs keep plain strings and the engine dispatches on the enum. Status
codes are stored per sample in results files as integers; code that reads
them compares against the names (``Status.DIVERGED``), never the numbers.
"""

from __future__ import annotations

import enum


class Switching(enum.StrEnum):
    """Switching function sw(s) of the sliding-mode law."""

    SIGN = "sign"  # the paper's
    SAT = "sat"  # sat(s/φ), boundary layer φ
    TANH = "tanh"  # tanh(s/φ), smooth


class ObserverKind(enum.StrEnum):
    """Disturbance observer: the NDO, or none (SMC alone, d̂ = 0)."""

    NDO = "ndo"
    NONE = "none"


class TimingMode(enum.StrEnum):
    """Controller timing: inside the RK4 stages, or sampled with zero-order hold."""

    CONTINUOUS = "continuous"
    SAMPLED = "sampled"


class VelocityEstimate(enum.StrEnum):
    """What a sampled law takes for q̇: the sensor's, or an estimate from the measured positions."""

    MEASURED = "measured"
    DIFFERENCE = "difference"  # backward difference over the control period
    FILTER = "filter"  # that difference through a first-order low-pass


class ReferenceKind(enum.StrEnum):
    """Desired trajectory: sines per channel, a base path (models with a mobile base), or a sampled q_d(t)
    read from a file and interpolated by a cubic spline."""

    SINE = "sine"
    PATH = "path"
    FILE = "file"


class PathKind(enum.StrEnum):
    """Base path of a ``path`` reference."""

    LINE = "line"
    CIRCLE = "circle"
    FIGURE8 = "figure8"


class Status(enum.IntEnum):
    """Per-sample result code (−1 in a results file: the sample has not run yet)."""

    OK = 0
    DIVERGED = 1
    NON_FINITE = 2
    SATURATED = 3

    @property
    def label(self) -> str:
        return self.name.lower()

    @property
    def failed(self) -> bool:
        """Diverged or non-finite: the sample's metrics stop at the failure time."""
        return self in (Status.DIVERGED, Status.NON_FINITE)


NOT_RUN = -1  # status of a row whose chunk is not in the file yet


class Origin(enum.StrEnum):
    """Where a point that the worst-case search evaluated with the configured law came from (``worst.h5``
    ``/evaluated/origin``): the screening design, the best point of the ascent from a start picked as a
    corner, a Sobol point, a screened point or a random point, the polished point, a baseline sample."""

    SCREEN = "screen"
    CORNER = "ascent:corner"
    SOBOL = "ascent:sobol"
    SCREENED = "ascent:screen"
    RANDOM = "ascent:random"
    POLISH = "polish"
    BASELINE = "baseline"


class SequentialMethod(enum.StrEnum):
    """The sequential test of ``mmjax verify`` (``verify.method``, `mmjax.analysis.sequential`)."""

    SPRT = "sprt"
    CLOPPER_PEARSON = "clopper-pearson"


def values(kind: type[enum.Enum]) -> tuple:
    """The allowed values of an enum, in declaration order (for messages and schemas)."""
    return tuple(m.value for m in kind)


VARIANT_LABELS = {ObserverKind.NDO: "SMC + NDO", ObserverKind.NONE: "SMC alone"}


def variant_label(variant: str, law: str = "smc") -> str:
    """How reports name an observer variant of `law` ("ndo" -> "SMC + NDO", "none" -> "SMC alone"; another
    law's "pd_ff + ndo", "pd_ff alone"); other names unchanged."""
    if law == "smc":
        return VARIANT_LABELS.get(variant, variant)
    return f"{law} alone" if variant == ObserverKind.NONE else f"{law} + {variant}"
