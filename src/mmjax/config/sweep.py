"""Sweep designs: config section ``[sweep]`` -> design points over gains and uncertainty scales.

A sweep is a set of design points; each point is one Monte Carlo batch of
``mc.samples`` samples. An axis is any parameter the configured controller or
observer declares (`mmjax.domain.params.Param`; for SMC + NDO ``c1``, ``k``,
``h``, ``eta``, ``phi``, ``L0``: shared by every channel, or on one
``channel``, and the NDO's ``bandwidth``, which sets L0 = bandwidth ·
diag(M̂(q0))), or an uncertainty scale of
`mmjax.engine.sampling.UncertaintyScales` (``params``, ``payload``,
``disturbance``, ``base_disturbance``, ``sensor``).

Designs (host side, NumPy / SciPy only):

- ``grid``: the full product of the axes' values (the results keep the grid shape);
- ``random``: ``points`` independent uniform (or log-uniform) draws per axis;
- ``lhs``, ``sobol``, ``halton``: ``scipy.stats.qmc`` Latin hypercube, scrambled
  Sobol and Halton designs over the axes' ranges.

TOML::

    [sweep]
    design = "grid"                 # grid | random | lhs | sobol | halton
    points = 64                     # random / lhs / sobol / halton only (a grid has the product of its axes)
    seed = 0                        # of the design (random / qmc), not of the samples
    common_random_numbers = true    # every point uses the same samples (default); false: fresh per point
    statistic = "p95(rms_total_late)"  # what "best point" means (smallest is best)
    statistics = ["p95(rms_total_late)", "failure", "mean(chattering)", "max(peak_tau)"]  # report figures
    failure_level = 0.05            # robustness margin: largest scale with P(failure) <= this
    bootstrap = 999                 # resamples of the bootstrap bands
    [[sweep.axes]]                  # one table per axis, in order (a grid keeps this order)
    name = "c1"
    values = [1.0, 2.0, 5.0]        # grid: explicit values ...
    [[sweep.axes]]
    name = "k"
    channel = "theta2"              # a per-channel gain on one channel (default: all channels)
    range = [0.5, 50.0]             # ... or a range, with num for a grid
    num = 5
    scale = "log"                   # linear | log (default: log for values spanning 20× or more)
    label = "k[theta2] (1/s)"       # for figures
    display_factor = 1.0            # figures show value × this (e.g. 50 to show a scale of ±50 % in %)

Statistics are ``failure`` (P(mc.failure) per point, with its
Clopper–Pearson interval) or ``<stat>(<metric>[<channel>])`` with stat one of
mean, std, p50, p90, p95, p99, max over the point's samples; a per-channel
metric without a channel takes its worst channel.

Validation (`check_sweep`, registered in ``mmjax.config.SECTIONS``)
refuses an impossible sweep before anything compiles: unknown axis names or
keys, empty axes, parameter values of the wrong sign (as the law declares
them), uncertainty scales that would make a parameter negative, scales of
uncertainty families that are not configured.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mmjax.config.marginals import drawn_marginals
from mmjax.config.schema import BOOL, INT_POS, LIST, NONE, POS, STR, STRLIST, ConfigError, Key, check_value
from mmjax.domain.catalog import SCALE_NAMES
from mmjax.domain.params import NONNEGATIVE, POSITIVE, Param
from mmjax.domain.specs import Statistic

DESIGNS = ("grid", "random", "lhs", "sobol", "halton")
QMC_DESIGNS = ("lhs", "sobol", "halton")
SCALES = ("linear", "log")

DEFAULT_STATISTICS = ("p95(rms_total_late)", "failure", "mean(chattering)", "max(peak_tau)")
# the [sweep] keys, checked by `check_sweep` (which reads the defaults here); axes has no default: required
SWEEP_KEYS: dict[str, Key] = {
    "design": Key(STR, "grid", DESIGNS, NONE, "how the design points are placed over the axes"),
    "axes": Key(LIST, None, None, NONE, "one [[sweep.axes]] table per axis (required; keys: sweep.axes.*)"),
    "points": Key(INT_POS, 64, None, "points", "number of design points of the random and qmc designs"),
    "seed": Key(INT_POS, 0, None, NONE, "seed of the random and qmc designs (not of the samples)"),
    "common_random_numbers": Key(BOOL, True, None, NONE, "every point runs the same samples (false: fresh ones)"),
    "statistic": Key(STR, DEFAULT_STATISTICS[0], None, NONE, "what the best point minimizes"),
    "statistics": Key(STRLIST, list(DEFAULT_STATISTICS), None, NONE, "the statistics the report maps"),
    "failure_level": Key(POS, 0.05, None, NONE, "robustness margin: the largest scale with P(failure) ≤ this"),
    "bootstrap": Key(INT_POS, 999, None, "resamples", "bootstrap resamples of the percentile bands"),
}
# the keys of one [[sweep.axes]] table, checked by `check_axis`
AXIS_KEYS: dict[str, Key] = {
    "name": Key(STR, None, None, NONE, "a parameter of the law or observer, or an uncertainty scale (required)"),
    "channel": Key("string or non-negative integer", None, None, NONE, "a per-channel gain on this channel only"),
    "values": Key("list of floats", None, None, "the parameter's", "the grid's values of the axis"),
    "range": Key("[lo, hi] floats", None, None, "the parameter's", "the sampled designs' range, or a grid's with num"),
    "num": Key(INT_POS, None, None, "values", "number of grid values over range"),
    "scale": Key(STR, None, SCALES, NONE, "spacing of the values (default: log where they span 20× or more)"),
    "label": Key(STR, None, None, NONE, "the axis label of the figures"),
    "display_factor": Key(POS, 1.0, None, NONE, "figures show the value × this (50: a scale of ±50 % in %)"),
}

SCALE_DESCRIPTIONS = {
    "params": "uncertainty scale of the physical parameters (× configured rel / sigma)",
    "payload": "uncertainty scale of the payload mass (× configured range)",
    "disturbance": "uncertainty scale of the random disturbances (× configured amplitudes)",
    "base_disturbance": "scale of the configured [disturbance] (the paper's 5 + 0.15 sin t)",
    "sensor": "scale of the sensor noise (white and Gauss–Markov std, drawn bias spread)",
}


# --------------------------------------------------------------------------- axes


@dataclasses.dataclass(frozen=True)
class Axis:
    """One design axis (resolved).

    key: unique name in the results file (``c1``, ``c1_theta1``, ``params``...);
    values: the grid values (sorted), or None for the sampled designs;
    range: [lo, hi] of the sampled designs (or of the grid values);
    scale: linear | log; display_factor: figures show value × display_factor.
    """

    name: str
    key: str
    channel: int | None
    channel_name: str | None
    scale: str
    range: tuple[float, float]
    values: tuple[float, ...] | None
    label: str
    display_factor: float = 1.0

    @property
    def is_gain(self) -> bool:
        """A parameter of the controller or observer (else an uncertainty scale)."""
        return not self.is_scale

    @property
    def is_scale(self) -> bool:
        return self.name in SCALE_NAMES

    def to_config(self) -> dict:
        """The resolved ``[[sweep.axes]]`` table: valid input again, so validating a resolved config is a no-op."""
        d = {"name": self.name}
        if self.channel_name is not None:
            d["channel"] = self.channel_name
        if self.values is not None:
            d["values"] = list(self.values)
        else:
            d["range"] = list(self.range)
        d.update(scale=self.scale, label=self.label, display_factor=self.display_factor)
        return d

    def to_dict(self) -> dict:
        """Plain JSON-able dict (tuples as lists), as stored in the resolved config."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict) -> Axis:
        d = dict(d)
        d["range"] = tuple(d["range"])
        d["values"] = None if d["values"] is None else tuple(d["values"])
        return cls(**d)


def _axis_label(name, channel_name):
    return name if channel_name is None else f"{name}[{channel_name}]"


def _check_axis_values(key, name, values, cfg, param: Param | None):
    """Parameter signs and scale limits; `values` is a list of floats."""
    lo = min(values)
    if param is not None and param.sign == POSITIVE and lo <= 0:
        raise ConfigError(f"{key}: {name} must be > 0 (as in the [controller]/[observer] sections), got {lo:g}")
    if (param is None or param.sign == NONNEGATIVE) and lo < 0:
        what = "a gain" if param is not None else "an uncertainty scale"
        raise ConfigError(f"{key}: {name} is {what} and must be >= 0, got {lo:g}")
    if name not in SCALE_NAMES or cfg is None:
        return
    hi = max(values)
    unc = cfg.get("uncertainty")
    if unc is None:  # pragma: no cover - [uncertainty] is registered before [sweep]
        raise ConfigError(f"{key}: scale axes need the [uncertainty] section")
    if name == "params":
        marginals = drawn_marginals(unc["params"])
        if not marginals:
            raise ConfigError(f"{key}: scale 'params' changes nothing: no [uncertainty.params] are configured")
        for pname, m in marginals.items():  # each marginal's own limit (`mmjax.config.marginals`)
            m.check_scale(key, pname, hi)
    elif name == "payload" and "payload" not in unc:
        raise ConfigError(f"{key}: scale 'payload' changes nothing: uncertainty.payload is not configured")
    elif name == "disturbance":
        d = unc["disturbance"]
        if not any(k in d for k in ("bias", "multisine", "steps", "noise")):
            raise ConfigError(
                f"{key}: scale 'disturbance' changes nothing: no random [uncertainty.disturbance] family "
                "(bias, multisine, steps, noise) is configured"
            )
    elif name == "sensor" and not (
        any(unc["q_noise"])
        or any(unc["qd_noise"])
        or any(k in unc for k in ("q_markov", "qd_markov", "q_bias", "qd_bias"))
    ):
        raise ConfigError(
            f"{key}: scale 'sensor' changes nothing: no sensor noise (uncertainty.q_noise, qd_noise, q_markov, "
            "qd_markov) or drawn bias (q_bias, qd_bias) is configured"
        )
    elif name == "base_disturbance" and not unc["disturbance"]["include_base"]:
        raise ConfigError(
            f"{key}: scale 'base_disturbance' changes nothing: uncertainty.disturbance.include_base = false"
        )


def check_axis(i, raw, design, cfg, channels, params: tuple[Param, ...]) -> Axis:
    """One resolved `Axis` from ``sweep.axes[i]``; `cfg` None skips the checks against [uncertainty].

    params: the parameters of the configured controller and observer (the gain axes)."""
    by_name = {p.name: p for p in params}
    names = (*by_name, *SCALE_NAMES)
    key = f"sweep.axes[{i}]"
    if not isinstance(raw, dict):
        raise ConfigError(f"{key}: expected a table ([[sweep.axes]] with name = ...), got {raw!r}")
    for k in raw:
        if k not in AXIS_KEYS:
            raise ConfigError(f"{key}.{k}: unknown key; allowed: {sorted(AXIS_KEYS)}")
    if "name" not in raw:
        raise ConfigError(f"{key}.name: required; allowed: {list(names)}")
    name = check_value(f"{key}.name", raw["name"], "string", names, None)
    param = by_name.get(name)
    key = f"sweep.axes[{i}] ({name})"
    channel = channel_name = None
    if raw.get("channel") is not None:
        if param is None or not param.per_channel:
            per_channel = [p.name for p in params if p.per_channel]
            raise ConfigError(f"{key}.channel: only the per-channel gains {per_channel} take a channel")
        ch = raw["channel"]
        names = [str(c) for c in channels]
        if isinstance(ch, str) and ch in names:
            channel = names.index(ch)
        elif isinstance(ch, int) and not isinstance(ch, bool) and 0 <= ch < len(names):
            channel = ch
        else:
            raise ConfigError(f"{key}.channel: {ch!r} is not a channel; allowed: {names} or 0..{len(names) - 1}")
        channel_name = names[channel]
    scale = check_value(f"{key}.scale", raw["scale"], "string", SCALES, None) if "scale" in raw else None
    values = None
    if design == "grid":
        if ("values" in raw) == ("range" in raw):
            raise ConfigError(f"{key}: give either values = [...] or range = [lo, hi] with num (a grid axis)")
        if "values" in raw:
            if "num" in raw:
                raise ConfigError(f"{key}.num: only with range = [lo, hi]")
            v = raw["values"]
            if not isinstance(v, list) or not v:
                raise ConfigError(f"{key}.values: expected a non-empty list of numbers, got {v!r}")
            values = sorted(check_value(f"{key}.values[{j}]", x, "float", None, None) for j, x in enumerate(v))
            if len(set(values)) != len(values):
                raise ConfigError(f"{key}.values: duplicate values in {v!r}")
        else:
            num = raw.get("num")
            if not isinstance(num, int) or isinstance(num, bool) or num < 1:
                raise ConfigError(f"{key}.num: expected a positive integer (number of grid values), got {num!r}")
    else:
        if "values" in raw or "num" in raw:
            bad = "values" if "values" in raw else "num"
            raise ConfigError(f"{key}.{bad}: only for design = 'grid'; a {design!r} design takes range = [lo, hi]")
        if "range" not in raw:
            raise ConfigError(f"{key}.range: required for design = {design!r} (range = [lo, hi])")
    if "range" in raw:
        r = raw["range"]
        if not (isinstance(r, list) and len(r) == 2):
            raise ConfigError(f"{key}.range: expected [lo, hi], got {r!r}")
        lo, hi = (check_value(f"{key}.range[{j}]", x, "float", None, None) for j, x in enumerate(r))
        if hi < lo:
            raise ConfigError(f"{key}.range: expected lo <= hi, got {r!r}")
        if scale == "log" and lo <= 0:
            raise ConfigError(f"{key}.range: scale = 'log' needs lo > 0, got {r!r}")
        scale = scale or "linear"
        if design == "grid":
            num = raw["num"]
            if num > 1 and lo == hi:
                raise ConfigError(f"{key}.range: lo == hi gives {num} equal values; use num = 1 or values = [...]")
            values = list(np.geomspace(lo, hi, num) if scale == "log" else np.linspace(lo, hi, num))
            values = [float(x) for x in values]
    else:
        lo, hi = min(values), max(values)
        if scale == "log" and lo <= 0:
            raise ConfigError(f"{key}.values: scale = 'log' needs values > 0, got {lo:g}")
        if scale is None:  # values spanning more than a decade and a bit are shown on a log axis
            scale = "log" if lo > 0 and hi / lo >= 20 else "linear"
    scale = scale or "linear"
    _check_axis_values(key, name, values if values is not None else [lo, hi], cfg, param)
    label = raw.get("label", _axis_label(name, channel_name))
    label = check_value(f"{key}.label", label, "string", None, None)
    factor = raw.get("display_factor", AXIS_KEYS["display_factor"].default)
    factor = check_value(f"{key}.display_factor", factor, AXIS_KEYS["display_factor"].kind, None, None)
    return Axis(
        name=name,
        key=name if channel_name is None else f"{name}_{channel_name}",
        channel=channel,
        channel_name=channel_name,
        scale=scale,
        range=(float(lo), float(hi)),
        values=None if values is None else tuple(values),
        label=label,
        display_factor=factor,
    )


def check_sweep(raw, cfg, model, laws) -> dict:
    """Validate ``[sweep]``; returns the resolved section ({} when there is none: no sweep).

    The resolved section is valid input again (validating a resolved config changes nothing).
    """
    if raw is None or raw == {}:
        return {}
    if not isinstance(raw, dict):
        raise ConfigError(f"sweep: expected a table, got {raw!r}")
    if cfg["mc"].get("variants"):
        raise ConfigError(
            "sweep: a sweep runs the configured law with the observers of mc.observers; "
            "[[mc.variants]] are for mc and compare (sweep each law in its own config)"
        )
    for k in raw:
        if k not in SWEEP_KEYS:
            raise ConfigError(f"sweep.{k}: unknown key; allowed: {sorted(SWEEP_KEYS)}")
    design = _key(raw, "design")
    axes_raw = raw.get("axes")
    if not isinstance(axes_raw, list) or not axes_raw:
        raise ConfigError(
            "sweep.axes: expected a non-empty list of axes ([[sweep.axes]] tables with name = one of "
            f"{[p.name for p in laws.params] + list(SCALE_NAMES)}), got {axes_raw!r}"
        )
    axes = [check_axis(i, a, design, cfg, model.channels, laws.params) for i, a in enumerate(axes_raw)]
    derived = {p.name: p.derived_from for p in laws.params}
    keys = [a.key for a in axes]
    for i, a in enumerate(axes):
        if keys.index(a.key) != i:
            raise ConfigError(f"sweep.axes[{i}] ({a.key}): the same axis twice")
        for b in axes[:i]:
            if a.name == b.name and (a.channel is None or b.channel is None):
                raise ConfigError(
                    f"sweep.axes[{i}] ({a.key}): conflicts with sweep.axes[{axes.index(b)}] ({b.key}); "
                    "sweep a gain either shared by all channels or per channel"
                )
            if b.name in derived.get(a.name, ()) or a.name in derived.get(b.name, ()):
                raise ConfigError(
                    f"sweep.axes[{i}] ({a.key}): {a.name} and {b.name} set the same parameter "
                    "(one is the other's default); sweep one of them"
                )
    if design == "grid":
        points = int(np.prod([len(a.values) for a in axes]))
        if "points" in raw and raw["points"] != points:  # (a resolved grid states its product)
            raise ConfigError(
                "sweep.points: only for the random / lhs / sobol / halton designs; a grid has "
                f"the product of its axes' lengths ({points} here)"
            )
    else:
        points = _key(raw, "points")
    seed = _key(raw, "seed")  # ≥ 0 for *.seed
    crn = _key(raw, "common_random_numbers")
    stats = []
    for key, text in [("sweep.statistic", raw.get("statistic", SWEEP_KEYS["statistic"].default))] + [
        (f"sweep.statistics[{j}]", t) for j, t in enumerate(_strlist("sweep.statistics", raw))
    ]:
        try:
            stats.append(Statistic.parse(text, model.channels).text)
        except ValueError as e:
            raise ConfigError(f"{key}: {e}") from None
    level = _key(raw, "failure_level")
    if not 0 < level < 1:
        raise ConfigError(f"sweep.failure_level: must be in (0, 1), got {level}")
    boot = _key(raw, "bootstrap")
    return {
        "design": design,
        "axes": [a.to_config() for a in axes],
        "points": points,
        "seed": seed,
        "common_random_numbers": crn,
        "statistic": stats[0],
        "statistics": stats[1:],
        "failure_level": level,
        "bootstrap": boot,
    }


def _key(raw, k):
    """``sweep.<k>`` as given, or its default, checked against its declaration in `SWEEP_KEYS`."""
    spec = SWEEP_KEYS[k]
    return check_value(f"sweep.{k}", raw.get(k, spec.default), spec.kind, spec.choices, None)


def _strlist(key, raw):
    v = raw.get("statistics", SWEEP_KEYS["statistics"].default)
    if not (isinstance(v, list) and v and all(isinstance(x, str) for x in v)):
        raise ConfigError(f"{key}: expected a non-empty list of statistics such as {list(DEFAULT_STATISTICS)}")
    return v
