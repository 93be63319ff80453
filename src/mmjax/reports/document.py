"""What a report says, whatever its format: a title, the conditions it was made under, P(failure) per
variant, tables, figures and provenance (`Document`), and its markdown.

Every kind of results file supplies one `Document` (the table of job kinds, `mmjax.kinds`, names it);
`mmjax.reports.html` and `mmjax.reports.pdf` render it. A new kind supplies its sections and figures only.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from mmjax.analysis.failure import FailureEstimate
from mmjax.config import Config
from mmjax.domain.choices import variant_label
from mmjax.reports import latex
from mmjax.runtime import PROVENANCE_KEYS
from mmjax.store.laws import FileLaws

PROVENANCE = (*PROVENANCE_KEYS, "end_time", "merged_from", "partial", "draws_repaired")


@dataclasses.dataclass
class Table:
    """A table: column headers, rows of cells (strings), an optional caption."""

    headers: list[str]
    rows: list[list[str]]
    caption: str = ""
    align: str = ""  # one letter per column, "l" or "r" (default: first column left, the rest right)

    def markdown(self) -> str:
        al = self.align or "l" + "r" * (len(self.headers) - 1)
        cell = lambda s: str(s).replace("|", "\\|")  # noqa: E731
        lines = [
            "| " + " | ".join(cell(h) for h in self.headers) + " |",
            "|" + "|".join("---:" if a == "r" else "---" for a in al) + "|",
        ]
        lines += ["| " + " | ".join(cell(c) for c in r) + " |" for r in self.rows]
        return (f"{self.caption}\n\n" if self.caption else "") + "\n".join(lines) + "\n"

    def latex(self) -> str:
        """The same table for a paper: booktabs, escaped, a ``unit`` column in the headers (`mmjax.reports.latex`)."""
        align = self.align or "l" + "r" * (len(self.headers) - 1)
        headers, rows, align = latex.units_in_headers(self.headers, self.rows, align)
        return latex.booktabs(headers, rows, align, self.caption)


@dataclasses.dataclass
class Figure:
    """A figure file (PNG) and its caption."""

    path: Path
    caption: str = ""


@dataclasses.dataclass
class Section:
    """A titled part of a report: paragraphs, tables, figures (in that order)."""

    title: str
    text: list[str] = dataclasses.field(default_factory=list)
    tables: list[Table] = dataclasses.field(default_factory=list)
    figures: list[Figure] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class Document:
    """A whole report: `conditions` (label, value) rows, `failure` table, sections, provenance, files."""

    title: str
    kind: str
    source: Path
    conditions: list[tuple[str, str]]
    failure: Table | None
    sections: list[Section]
    provenance: dict
    files: list[Path] = dataclasses.field(default_factory=list)  # every file the report wrote

    @property
    def figures(self) -> list[Figure]:
        return [f for s in self.sections for f in s.figures]

    def header_markdown(self) -> str:
        """The conditions and P(failure), as the top of every markdown table file."""
        out = [
            f"# {self.title}",
            "",
            f"From `{self.source}`.",
            "",
            "## Conditions",
            "",
            Table(["condition", "value"], [[k, v] for k, v in self.conditions], align="ll").markdown(),
        ]
        if self.failure is not None:
            out += ["## P(failure)", "", self.failure.markdown()]
        return "\n".join(out)


# --------------------------------------------------------------------------- conditions


def report_folder(path, out_dir=None) -> Path:
    """The folder a report of results file `path` goes to (made if missing): `out_dir`, or next to the file."""
    out = Path(out_dir) if out_dir is not None else Path(path).parent
    out.mkdir(parents=True, exist_ok=True)
    return out


def _fmt(x) -> str:
    if isinstance(x, float | np.floating):
        return f"{x:.4g}"
    return str(x)


def _vec(v) -> str:
    """A per-channel value: one number when every channel has it, else the list."""
    a = np.atleast_1d(np.asarray(v, dtype=float))
    if a.size and np.allclose(a, a[0]):
        return _fmt(float(a[0]))
    return "[" + ", ".join(_fmt(float(x)) for x in a) + "]"


def _param_text(k: str, p: Mapping) -> str:
    """One parameter's distribution in words: 'm0 uniform ±20 %', 'J2 normal σ 10 % truncated at ±2σ'."""
    if p.get("dist") == "normal":
        return f"{k} normal σ {100 * p['rel']:g} % " + (
            f"truncated at ±{p['trunc']:g}σ" if p.get("trunc") else "(untruncated)"
        )
    if "rel" in p:
        return f"{k} {p.get('dist', '')} ±{100 * p['rel']:g} %"
    if "values" in p:
        return f"{k} data ({len(p['values'])} values in [{min(p['values']):g}, {max(p['values']):g}])"
    return f"{k} {dict(p)}"


def uncertainty_text(unc: Mapping) -> str:
    """The uncertainty box in words: 'm0 uniform ±20 %, ...; payload U[0, 1] kg; multi-sine 3 modes, ...'."""
    parts = []
    params = unc.get("params") or {}
    if params:
        parts.append(", ".join(_param_text(k, p) for k, p in params.items()))
    corr = unc.get("correlation")
    if corr:
        names, m = corr["names"], corr["matrix"]
        pairs = [f"{a}–{b} {m[i][j]:+g}" for i, a in enumerate(names) for j, b in enumerate(names) if j > i and m[i][j]]
        parts.append(f"{corr['kind']} correlation {', '.join(pairs)}")
    if unc.get("payload"):
        lo, hi = unc["payload"]
        parts.append(f"payload U[{lo:g}, {hi:g}] kg")
    dist = {k: v for k, v in (unc.get("disturbance") or {}).items() if isinstance(v, Mapping)}
    for name, d in dist.items():
        words = ", ".join(f"{k} {list(v) if isinstance(v, list | tuple) else v}" for k, v in d.items())
        parts.append(f"{name} disturbance ({words})")
    for key in ("q0", "qd0", "q_noise", "qd_noise"):
        v = unc.get(key)
        if v is not None and np.any(np.asarray(v, float) != 0):
            parts.append(f"{key} ±{_vec(v)}")
    if unc.get("tau_max_rel"):
        parts.append(f"tau_max ±{100 * unc['tau_max_rel']:g} %")
    for key in ("input_delay", "measurement_delay"):
        if key in unc:
            parts.append(f"{key.replace('_', ' ')} {unc[key][0]}–{unc[key][1]} periods")
    if "actuator_bandwidth" in unc:
        parts.append(f"actuator bandwidth U{list(unc['actuator_bandwidth'])} rad/s")
    for key in ("q_bias", "qd_bias", "q_markov", "qd_markov"):
        if key in unc:
            parts.append(f"{key} {'±' if key.endswith('bias') else 'σ '}{_vec(unc[key])}")
    if "markov_time" in unc:
        parts.append(f"Gauss–Markov time {unc['markov_time']:g} s")
    return "; ".join(parts) or "none (nominal plant)"


def implementation_text(cfg: Config) -> str:
    """The sampled loop's implementation in words: 'Ts 2 ms; encoder 0.001534; q̇ filter (200 rad/s); ...'
    (`mmjax.core.implementation`; the drawn families are in `uncertainty_text`)."""
    sim = cfg.simulation
    parts = [f"Ts {float(sim.dt) * sim.control_period * 1e3:g} ms"]
    if any(sim.encoder_resolution):
        parts.append(f"encoder {_vec(sim.encoder_resolution)}")
    if sim.velocity != "measured":
        parts.append(f"q̇ {sim.velocity}" + (f" ({sim.velocity_cutoff:g} rad/s)" if sim.velocity == "filter" else ""))
    for key in ("measurement_delay", "input_delay"):
        if k := getattr(sim, key):
            parts.append(f"{key.replace('_', ' ')} {k} period{'s' if k > 1 else ''}")
    if not all(np.isinf(sim.actuator_bandwidth)):
        parts.append(f"actuator bandwidth {_vec(sim.actuator_bandwidth)} rad/s")
    for key in ("q_bias", "qd_bias"):
        if any(getattr(sim, key)):
            parts.append(f"{key} {_vec(getattr(sim, key))}")
    return "; ".join(parts)


def condition_rows(
    cfg: Config,
    samples: int | str | None = None,
    gains: dict | None = None,
    failure: bool = True,
    laws: FileLaws | None = None,
) -> list[tuple[str, str]]:
    """(label, value) rows: model, uncertainty box, samples, horizon, dt, gains, observer, failure spec
    (if `failure`); laws: the results file's (`mmjax.store.laws.read_laws`; None: the registry's)."""
    sim, ctl, obs = cfg.simulation, cfg.controller.values, cfg.observer.values
    T, t0 = float(sim.horizon), float(sim.transient)
    law, observer = (laws or FileLaws()).of(cfg)
    names = [p.name for p in law.params]
    g = (
        {k: v for k, v in gains.items() if k in names}
        if gains
        else {k: ctl[k] for k in names if ctl.get(k) is not None}
    )
    options = ", ".join(f"{o} {ctl[o]}" for o in law.options if o in ctl)
    given = {p.name: obs[p.name] for p in observer.params if obs.get(p.name) is not None and not p.derived}
    derived = {p.name: obs[p.name] for p in observer.params if obs.get(p.name) is not None and p.derived}
    rows = [("model", cfg.model.name), ("uncertainty", uncertainty_text(cfg.uncertainty))]
    if samples is not None:
        rows.append(("samples", str(samples)))
    rows += [
        (
            "horizon",
            f"{T:g} s" + " (shortened; the paper's scenario runs 10 s)"
            if T < 10.0 and cfg.model.name.startswith("cart2link")
            else f"{T:g} s",
        ),
        ("dt", f"{float(sim.dt) * 1e3:g} ms ({sim.mode}, dtype {sim.dtype})"),
        ("late-metric window", f"[{t0:g}, {T:g}] s"),
        *([("implementation", implementation_text(cfg))] if sim.mode == "sampled" else []),
        (
            "controller",
            law.name
            + (f" ({law.doc})" if law.doc else "")
            + ": "
            + ", ".join(f"{k} = {_vec(v)}" for k, v in g.items())
            + (f"; {options}" if options else ""),
        ),
        ("observer", cfg.observer.name + "".join(f", {k} = {_vec(v)}" for k, v in (derived or given).items())),
    ]
    if cfg.mc.requirement.strip():
        rows.append(("requirement (STL)", f"{cfg.mc.requirement} (its robustness: the metric robustness)"))
    if failure:
        rows.append(
            (
                "failure spec",
                f"{cfg.mc.failure} (or diverged / non-finite); {100 * cfg.mc.confidence:g} % Clopper–Pearson intervals",
            )
        )
    return rows


def failure_table(estimates: dict, spec: str, caption: str = "", labels: dict | None = None) -> Table:
    """P(failure) with its Clopper–Pearson interval, one row per variant ({variant: FailureEstimate});
    labels: how to name each variant (default `variant_label`)."""
    rows = []
    for v, e in estimates.items():
        e = e if isinstance(e, FailureEstimate) else FailureEstimate(*e)
        label = (labels or {}).get(v) or variant_label(v)
        rows.append([label, f"{e.k}/{e.n}", f"{e.p_hat:.4g}", f"[{e.lo:.4g}, {e.hi:.4g}]"])
    return Table(["variant", "failures", f"P({spec})", "Clopper–Pearson interval"], rows, caption)


def provenance(attrs: dict) -> dict:
    """The provenance attributes of a results file (software versions, devices, times, commit)."""
    return {k: (v.item() if hasattr(v, "item") else v) for k, v in attrs.items() if k in PROVENANCE}
