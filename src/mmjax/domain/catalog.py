"""Names, unit kinds and descriptions of every quantity mmjax stores or reports.

Unit kinds: ``"q"`` the units of the channels (m, rad, ...), ``"qd"`` their
rates, ``"tau"`` the units of the inputs (N, N·m), ``"s"`` seconds, ``"1"``
dimensionless; anything else is a unit string as it stands. `unit_text`
turns a kind into a unit string for a model's channels.
"""

from __future__ import annotations

from collections.abc import Sequence

# ----------------------------------------------------------------------------- per-sample metrics
# name -> (unit kind, description). A diverged or non-finite sample has NaN in every metric but status and
# fail_time; a sample that never settles has settling_time = +inf. Statistics are over the finite values,
# with the others counted beside them.
METRIC_INFO: dict[str, tuple[str, str]] = {
    "rms_z1": ("q", "RMS tracking error per channel, whole run"),
    "rms_z1_late": ("q", "RMS tracking error per channel after the transient"),
    "rms_total": ("q", "RMS of |z1| (Euclidean over channels), whole run"),
    "rms_total_late": ("q", "RMS of |z1| (Euclidean over channels) after the transient"),
    "max_z1_late": ("q", "max |z1| per channel after the transient"),
    "settling_time": ("s", "time after which |z1_i| < tol for good on every channel (+inf: did not settle)"),
    "rms_tau": ("tau", "RMS control input per channel"),
    "peak_tau": ("tau", "peak |τ| per channel"),
    "saturation_fraction": ("1", "fraction of steps with any actuator at its limit"),
    "chattering": ("tau", "mean |Δτ| per step per channel"),
    "rms_obs_error": ("tau", "RMS of (lumped disturbance − d̂) per channel, whole run"),
    "rms_obs_error_late": ("tau", "RMS of (lumped disturbance − d̂) per channel after the transient"),
    "status": ("1", "result code: 0 ok, 1 diverged, 2 non-finite, 3 saturated"),
    "fail_time": ("s", "time of divergence (NaN if none)"),
    # models with a pose only (POSE_METRICS); NaN when the reference prescribes no pose
    "rms_base_error": ("m", "RMS base position error |(x, y) − (x_d, y_d)|, whole run"),
    "rms_base_error_late": ("m", "RMS base position error |(x, y) − (x_d, y_d)| after the transient"),
    "max_base_error_late": ("m", "max base position error |(x, y) − (x_d, y_d)| after the transient"),
    # models with angles only (ANGLE_METRICS); defined for a diverged or non-finite sample too
    "max_angle_step": (
        "rad",
        "largest |Δ angle| of one step over the model's angles, over the steps taken before any failure; above "
        "ANGLE_STEP_BOUND the trajectory past that step is not resolved by the integrator",
    ),
    # configs with mc.requirement only (mmjax.domain.stl): in the units of the requirement's signals
    "robustness": ("", "STL robustness of mc.requirement at t = 0: signed distance to violation (< 0: violated)"),
}
POSE_METRICS = ("rms_base_error", "rms_base_error_late", "max_base_error_late")
ANGLE_METRICS = ("max_angle_step",)
ROBUSTNESS = "robustness"  # the metric of mc.requirement (`mmjax.core.monitor`)

# rad: the largest angle step (max_angle_step) that the fixed-step RK4 resolves. RK4's local error of a
# spinning link is ≈ 2.7·δ⁵/120 (δ the angle step): 2.4e-7 rad at δ = 0.1, 5e-5 at 0.3 (cart2link, one
# step against 256 substeps). On the as-built config's nominal plant the dt and dt/4 runs stay ~1e-6 apart
# until an angle first moves 0.1 rad in a step and part by 1e-4 within 30 steps after (docs/guide/precision.md)
ANGLE_STEP_BOUND = 0.1

# metrics with one value per channel ((N, n) over a batch); the others are one value per sample
PER_CHANNEL_METRICS = frozenset(
    {"rms_z1", "rms_z1_late", "max_z1_late", "rms_tau", "peak_tau", "chattering", "rms_obs_error", "rms_obs_error_late"}
)

# metrics of the disturbance estimate: meaningless for a run without an observer (d̂ = 0), left out of its report
OBSERVER_METRICS = frozenset({"rms_obs_error", "rms_obs_error_late"})

# not summarized with percentiles: the result code is a category, the failure time NaN for good samples, the
# angle step a per-sample check of the integration (counted against ANGLE_STEP_BOUND instead)
NOT_SUMMARIZED = frozenset({"status", "fail_time", "max_angle_step"})

# metrics a failure spec or a sweep statistic may use
SPEC_METRICS = tuple(m for m in METRIC_INFO if m not in NOT_SUMMARIZED)

# ----------------------------------------------------------------------------- batch statistics
PERCENTILES = (50, 90, 95, 99)
STATISTICS = ("mean", "std", *(f"p{p}" for p in PERCENTILES), "max")  # the rows of every stats/ dataset

# ----------------------------------------------------------------------------- recorded signals
TRAJECTORY_INFO: dict[str, tuple[str, str]] = {
    "t": ("s", "time"),
    "q": ("q", "joint positions"),
    "qd": ("qd", "joint velocities"),
    "q_d": ("q", "desired joint positions"),
    "pose": ("pose", "base pose from the constraint (nonholonomic models)"),
    "pose_d": ("pose", "desired base pose of the reference (NaN if it prescribes none)"),
    "tau": ("tau", "applied control input"),
    "tau_cmd": ("tau", "commanded control input (before saturation)"),
    "d": ("tau", "external disturbance d(t)"),
    "d_lumped": ("tau", "lumped disturbance the observer should estimate"),
    "d_hat": ("tau", "disturbance estimate"),
    "s": ("qd", "sliding variable s = k z1 + z2"),
}

# ----------------------------------------------------------------------------- drawn quantities
DRAW_UNITS = {
    "payload": "kg",
    "friction_viscous": "tau/qd",
    "friction_coulomb": "tau",
    "q0": "q",
    "qd0": "qd",
    "pose0": "pose",
    "tau_max": "tau",
    "dist_bias": "tau",
    "multisine_amplitude": "tau",
    "multisine_frequency": "rad/s",
    "multisine_phase": "rad",
    "noise_frequency": "rad/s",
    "noise_phase": "rad",
    "step_time": "s",
    "step_height": "tau",
    "input_delay": "1",  # whole control periods
    "measurement_delay": "1",
    "actuator_bandwidth": "rad/s",
    "q_bias": "q",
    "qd_bias": "qd",
}


def draw_info(name: str) -> tuple[str, str]:
    """(unit kind, description) of a drawn quantity (``param_<name>``: a physical parameter, SI)."""
    if name.startswith("param_"):
        return "SI", f"true value of parameter {name[6:]}"
    return DRAW_UNITS.get(name, ""), name.replace("_", " ")


# ----------------------------------------------------------------------------- dimensions
# the names of the axes after the leading ones (sample, sweep point, time) of what results files store;
# netCDF dimensions, see mmjax.store.files.put
DRAW_MODE_DIMS = {"multisine": "multisine_mode", "noise": "noise_mode", "step": "disturbance_step"}
POSE_DIM = "pose_component"  # (x, y, ψ) of a base pose


def metric_dims(name: str) -> tuple[str, ...]:
    """Trailing dimensions of a metric: ``("channel",)`` for per-channel metrics, else none."""
    return ("channel",) if name in PER_CHANNEL_METRICS else ()


def draw_dims(name: str, ndim: int) -> tuple[str, ...]:
    """Trailing dimensions of a drawn quantity with `ndim` trailing axes (per channel, per mode)."""
    if name == "pose0":
        return (POSE_DIM,)[:ndim]
    mode = DRAW_MODE_DIMS.get(name.split("_", 1)[0])
    return (("channel", mode) if mode else ("channel",))[:ndim]


def trajectory_dims(name: str, ndim: int) -> tuple[str, ...]:
    """Dimensions of a recorded signal: time ``t``, then the channel (or pose component)."""
    return ("t", POSE_DIM if name.startswith("pose") else "channel")[:ndim]


# ----------------------------------------------------------------------------- uncertainty scales
# multipliers of the configured uncertainty (sweep axes): see mmjax.engine.sampling.UncertaintyScales
SCALE_NAMES = ("params", "payload", "disturbance", "base_disturbance", "sensor")


# ----------------------------------------------------------------------------- units


def component_units(kind: str, units: Sequence[str], torque_units: Sequence[str]) -> tuple[str, ...] | None:
    """The unit of each channel (of each pose entry for ``"pose"``) of a unit kind, given a model's channel
    and input units; None for a kind that is one unit string as it stands (``"s"``, ``"kg"``, ...)."""
    if kind == "q":
        return tuple(units)
    if kind == "qd":
        return tuple(f"{u}/s" for u in units)
    if kind == "qdd":
        return tuple(f"{u}/s^2" for u in units)
    if kind == "tau":
        return tuple(torque_units)
    if kind == "tau/qd":  # viscous friction
        return tuple(f"{t}/({u}/s)" for u, t in zip(units, torque_units, strict=True))
    if kind == "pose":
        return ("m", "m", "rad")
    return None


def unit_text(kind: str, units: Sequence[str], torque_units: Sequence[str]) -> str:
    """A unit string for a unit kind, given a model's channel and input units: for figures and tables, the
    channels' units joined ("m, rad, rad")."""
    per = component_units(kind, units, torque_units)
    return kind if per is None else ", ".join(per)


def dataset_units(kind: str, units: Sequence[str], torque_units: Sequence[str]) -> str | tuple[str, ...]:
    """What a results file records as a unit kind's units: one unit string when every channel has the same
    (a UDUNITS string, as CF, pint and cf_xarray read it), else the unit of each channel (a tuple)."""
    per = component_units(kind, units, torque_units)
    if per is None:
        return kind
    return per[0] if len(set(per)) == 1 else per


def metric_units(units: Sequence[str], torque_units: Sequence[str]) -> dict[str, str | tuple]:
    """Units of every metric from the channel units.

    Per-channel metrics get a tuple (one unit per channel); scalar metrics
    combining channels get the common unit, or the distinct units joined
    ("m, rad") when they differ.
    """
    kinds = {"q": tuple(units), "tau": tuple(torque_units)}
    out: dict[str, str | tuple] = {}
    for name, (kind, _) in METRIC_INFO.items():
        if kind in kinds:
            per = kinds[kind]
            out[name] = per if name in PER_CHANNEL_METRICS else ", ".join(dict.fromkeys(per))
        else:
            out[name] = "" if kind == "1" else kind
    return out


class ChannelInfo:
    """A model's channel names and units, as results files store and reports show them."""

    __slots__ = ("names", "units", "torque_units", "arm")

    def __init__(
        self, names: Sequence[str], units: Sequence[str], torque_units: Sequence[str], arm: Sequence[int] | None = None
    ):
        self.names = tuple(str(x) for x in names)
        self.units = tuple(str(x) for x in units) or ("",) * len(self.names)
        self.torque_units = tuple(str(x) for x in torque_units) or ("",) * len(self.names)
        self.arm = tuple(int(i) for i in arm) if arm is not None else tuple(range(len(self.names)))

    @classmethod
    def of(cls, model) -> ChannelInfo:
        """From a model: its channel names and units; `arm` the channels a mobile base does not drive
        (zero rows of ``model.base_map``; every channel of a model without a base)."""
        arm = None
        if model.base_map is not None:
            rows = model.base_map(model.nominal)
            arm = [i for i in range(model.n) if not any(float(x) != 0.0 for x in rows[i])]
        return cls(model.channels, model.units, model.torque_units, arm)

    @property
    def n(self) -> int:
        return len(self.names)

    def unit(self, kind: str) -> str:
        """The unit string of a unit kind on these channels, for figures (see `unit_text`)."""
        return unit_text(kind, self.units, self.torque_units)

    def dataset_units(self, kind: str) -> str | tuple[str, ...]:
        """The units a results file records for a unit kind on these channels (see `dataset_units`)."""
        return dataset_units(kind, self.units, self.torque_units)

    def metric_units(self) -> dict[str, str | tuple]:
        return metric_units(self.units, self.torque_units)

    def __eq__(self, other):
        return isinstance(other, ChannelInfo) and (self.names, self.units, self.torque_units, self.arm) == (
            other.names,
            other.units,
            other.torque_units,
            other.arm,
        )

    def __repr__(self):
        return f"ChannelInfo({self.names}, {self.units}, {self.torque_units}, arm={self.arm})"
