"""The typed sections of a resolved config: one frozen dataclass per section of fixed keys.

Each class's fields are its schema's keys in order (`mmjax.config.schema.SCHEMA`, `TUNE_SCHEMA`,
`WORST_SCHEMA`, `SENSITIVITY_SCHEMA`, `RARE_SCHEMA`, `VERIFY_SCHEMA`, `SWEEP_KEYS`), each annotated
with the type of its kind and defaulting to the schema's default, frozen (lists as tuples, tables as
`Table`). The schema stays the one place of each key's kind, default, unit and meaning:
tests/test_config_sections.py checks that these fields, types and defaults are the schema's, so a key
added to a schema needs its field here. `mmjax.config.sections.Config` builds them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

from mmjax.config.frozen import Table

# a per-channel value: n floats as validated; the scalar default where a config read back from an older file
# lacks the key
PerChannel = tuple[float, ...] | float

_EMPTY = Table({})


@dataclasses.dataclass(frozen=True)
class LawSection:
    """``[controller]`` or ``[observer]``: the law's name (``law`` / ``kind``) and its table of options and
    parameters as configured (None: a derived default, resolved by the engine)."""

    name: str
    values: Table
    allow_unstable: bool = False

    @classmethod
    def of(cls, table: Mapping, pick: str, default: str) -> LawSection:
        values = {k: v for k, v in table.items() if k not in (pick, "allow_unstable")}
        return cls(table.get(pick, default), Table(values), bool(table.get("allow_unstable", False)))


@dataclasses.dataclass(frozen=True)
class VariantSection:
    """One ``[[mc.variants]]`` table: its name (group in results files), label (figures) and laws."""

    name: str
    label: str
    controller: LawSection
    observer: LawSection


@dataclasses.dataclass(frozen=True)
class RunSection:
    """The resolved [run] section (its keys, kinds, defaults, units and meanings: its schema)."""

    name: str = "paper"
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class ModelSection:
    """The resolved [model] section (its keys, kinds, defaults, units and meanings: its schema)."""

    name: str = "cart2link"
    params: Table = _EMPTY


@dataclasses.dataclass(frozen=True)
class ReferenceSection:
    """The resolved [reference] section (its keys, kinds, defaults, units and meanings: its schema)."""

    kind: str = "sine"
    amplitude: PerChannel = 1.0
    frequency: PerChannel = 1.0
    phase: PerChannel = 0.0
    offset: PerChannel = 0.0
    path: str = "figure8"
    speed: float = 0.5
    size: float = 0.75
    heading: float = 0.0
    ramp: float = 1.0
    file: str | None = None
    spline: str = "not-a-knot"


@dataclasses.dataclass(frozen=True)
class DisturbanceSection:
    """The resolved [disturbance] section (its keys, kinds, defaults, units and meanings: its schema)."""

    bias: PerChannel = 5.0
    sine_amplitude: PerChannel = 0.15
    sine_frequency: PerChannel = 1.0
    sine_phase: PerChannel = 0.0


@dataclasses.dataclass(frozen=True)
class SimulationSection:
    """The resolved [simulation] section (its keys, kinds, defaults, units and meanings: its schema)."""

    dt: float = 0.001
    horizon: float = 10.0
    mode: str = "continuous"
    control_period: int = 1
    transient: float = 5.0
    settle_tol: float = 0.001
    q_bound: float = 1000.0
    qd_bound: float = 10000.0
    tau_max: PerChannel = math.inf
    dtype: str = "float64"
    input_delay: int = 0
    measurement_delay: int = 0
    encoder_resolution: PerChannel = 0.0
    velocity: str = "measured"
    velocity_cutoff: float = 100.0
    actuator_bandwidth: PerChannel = math.inf
    q_bias: PerChannel = 0.0
    qd_bias: PerChannel = 0.0


@dataclasses.dataclass(frozen=True)
class InitialSection:
    """The resolved [initial] section (its keys, kinds, defaults, units and meanings: its schema)."""

    q: PerChannel = 0.0
    qd: PerChannel = 0.0
    pose: tuple[float, ...] | None = None


@dataclasses.dataclass(frozen=True)
class OutputSection:
    """The resolved [output] section (its keys, kinds, defaults, units and meanings: its schema)."""

    record_every: int = 10
    compare_without_observer: bool = True


@dataclasses.dataclass(frozen=True)
class McSection:
    """The resolved [mc] section (its keys, kinds, defaults, units and meanings: its schema)."""

    samples: int = 4096
    chunk_size: int = 256
    observers: tuple[str, ...] = ("ndo", "none")
    variants: tuple[VariantSection, ...] = ()
    failure: str = "rms_total_late > 1e-3"
    requirement: str = ""
    smooth_temperature: float = 0.0001
    confidence: float = 0.95
    half_width: float | None = None
    target_cov: float | None = None


@dataclasses.dataclass(frozen=True)
class TuneSection:
    """The resolved [tune] section (its keys, kinds, defaults, units and meanings: its schema)."""

    gains: tuple[str, ...] | None = None
    per_channel: bool = True
    switching: str = "auto"
    mode: str = "auto"
    checkpoint_every: int | str = "auto"
    steps: int = 200
    steps_per_call: int = 10
    learning_rate: float = 0.05
    schedule: str = "cosine"
    final_lr_factor: float = 0.1
    warmup_steps: int = 0
    clip_norm: float = 1.0
    max_factor: float = 20.0
    reduce: str = "cvar"
    cvar_level: float = 0.8
    window: str = "late"
    W: PerChannel = 1.0
    rho: float = 0.0
    chattering_weight: float = 0.0
    obs_error_weight: float = 0.0
    robustness_weight: float = 0.0
    peak_tau_limit: float = 0.0
    peak_tau_weight: float = 1000.0
    train_samples: int = 16
    val_samples: int = 256
    val_curve_samples: int = 16
    val_offset: int = 1000000
    horizon: float | None = None
    transient: float | None = None


@dataclasses.dataclass(frozen=True)
class WorstSection:
    """The resolved [worst] section (its keys, kinds, defaults, units and meanings: its schema)."""

    metric: str = "rms_total_late"
    starts: int = 32
    corner_starts: int = 8
    sobol_starts: int = 8
    screen: int | str = "auto"
    steps: int = 40
    learning_rate: float = 0.05
    polish_steps: int = 20
    steps_per_call: int = 10
    polish_learning_rate: float = 0.01
    switching: str = "auto"
    mode: str = "auto"
    horizon: float | None = None
    transient: float | None = None
    checkpoint_every: int | str = "auto"
    converge_tol: float = 0.02
    baseline: bool = True


@dataclasses.dataclass(frozen=True)
class SensitivitySection:
    """The resolved [sensitivity] section (its keys, kinds, defaults, units and meanings: its schema)."""

    base_samples: int = 64
    metrics: tuple[str, ...] = ("rms_total_late",)
    resamples: int = 100
    confidence: float = 0.95
    gradient_samples: int = 16
    gradient_metrics: tuple[str, ...] = ("rms_total_late", "rms_tau")
    switching: str = "auto"


@dataclasses.dataclass(frozen=True)
class RareSection:
    """The resolved [rare] section (its keys, kinds, defaults, units and meanings: its schema)."""

    method: str = "both"
    samples_per_level: int = 1000
    p0: float = 0.1
    max_levels: int = 12
    target_acceptance: float = 0.44
    ce_samples: int = 1000
    ce_rho: float = 0.1
    ce_iterations: int = 12
    ce_std: bool = False
    ce_components: int = 4
    final_samples: int = 10000
    start: str = "auto"
    min_ess_fraction: float = 0.01
    max_weight_share: float = 0.05
    max_cov_ratio: float = 1.5
    max_rollouts: int = 0
    confidence: float = 0.95
    seed: int = 0
    chunk_size: int | str = "auto"


@dataclasses.dataclass(frozen=True)
class VerifySection:
    """The resolved [verify] section (its keys, kinds, defaults, units and meanings: its schema)."""

    failure: str | None = None
    variant: str | None = None
    bound: float = 0.001
    confidence: float = 0.99
    method: str = "sprt"
    indifference: float = 0.5
    alpha: float | None = None
    beta: float | None = None
    max_rollouts: int = 0


@dataclasses.dataclass(frozen=True)
class SweepSection:
    """The resolved [sweep] section (its keys, kinds, units and meanings: its schema; no defaults: `check_sweep`
    fills every key)."""

    design: str
    axes: tuple[Table, ...]
    points: int
    seed: int
    common_random_numbers: bool
    statistic: str
    statistics: tuple[str, ...]
    failure_level: float
    bootstrap: int
