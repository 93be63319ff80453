"""Report of a rare-event file: the conditional levels, the estimates with their intervals, the failure samples
in the input space."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import stats

from mmjax.reports.document import Document, Figure, Section, Table, condition_rows, provenance, report_folder
from mmjax.reports.style import new_figure, save_figure
from mmjax.store.rare import RareData, read_rare

METHOD_LABELS = {"subset": "subset simulation", "importance": "importance sampling (cross-entropy)"}
METHOD_COLORS = {"subset": "C3", "importance": "C4"}
FAILURES_SHOWN = 500  # of each method, in the scatter
ZOOM_BELOW = 0.5  # the scatter zooms onto the failures along an axis where they span less of the box


def _methods(data: RareData) -> list[tuple[str, dict]]:
    return [(m, r) for m, r in (("subset", data.subset), ("importance", data.importance)) if r is not None]


def failure_points(data: RareData) -> tuple[np.ndarray, np.ndarray]:
    """(failure samples found by every method, physical (K, d); their method: 0 subset, 1 importance)."""
    xs, who = [], []
    for i, (_, r) in enumerate(_methods(data)):
        x = np.asarray(r["failures"]["x"]).reshape(-1, len(data.names))
        xs.append(x), who.append(np.full(len(x), i))
    return (np.concatenate(xs), np.concatenate(who)) if xs else (np.zeros((0, len(data.names))), np.zeros(0, int))


def leading_coordinates(data: RareData, k: int = 2) -> list[int]:
    """The k coordinates most associated with failure: the largest |mean z| of the failure samples found (the
    direction of the design point in standard normal space)."""
    zs = [np.asarray(r["failures"]["z"]).reshape(-1, len(data.names)) for _, r in _methods(data)]
    z = np.concatenate(zs) if zs else np.zeros((0, len(data.names)))
    if not len(z):
        return list(range(min(k, len(data.names))))
    return [int(i) for i in np.argsort(-np.abs(z.mean(0)), kind="stable")[:k]]


def draw_levels(ax, data: RareData):
    """Subset simulation's levels: P(y > b_j) against the threshold b_j on the failure surrogate (the staircase
    of conditional probabilities, ∏ p), and each method's estimate with its interval at the failure (y = 1),
    into the matplotlib Axes `ax`. Returns `ax`."""
    if data.subset is not None:
        s = data.subset
        b, p = np.asarray(s["threshold"]), np.asarray(s["p"])
        cum = np.cumprod(p)
        ax.plot(b, cum, "o-", color="C0", label="subset simulation: P(surrogate > b) at each level")
        for j, (bj, cj) in enumerate(zip(b, cum, strict=True)):
            ax.annotate(f"{j}", (bj, cj), textcoords="offset points", xytext=(4, 4), fontsize=7, color="C0")
    for i, (m, r) in enumerate(_methods(data)):
        est, lo, hi = float(r["estimate"]), float(r["ci_low"]), float(r["ci_high"])
        if not (np.isfinite(est) and np.isfinite(lo) and np.isfinite(hi)):
            continue  # no estimate (not converged) or no interval: the tables and the summary say why
        xoff = 1.0 + (0.004 * (i - 0.5))
        ax.errorbar(
            [xoff],
            [est],
            yerr=[[est - lo], [hi - est]],
            fmt="s" if i else "D",
            color=f"C{3 + i}",
            capsize=4,
            label=f"{METHOD_LABELS[m]}: {est:.3g} [{lo:.3g}, {hi:.3g}], {int(r['rollouts'])} rollouts",
        )
    ax.axvline(1.0, color="k", ls="--", lw=0.8, label="failure (surrogate = 1)")
    ax.set_yscale("log")
    ax.set_xlabel(f"threshold b on the failure surrogate of {data.cfg.mc.failure} (> 1: fails)")
    ax.set_ylabel("P(surrogate > b)")
    conf = float(data.attrs.get("confidence", 0.95))
    ax.set_title(f"conditional levels and the estimates ({conf:.0%} intervals)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    return ax


def draw_failures(ax, data: RareData, i: int, j: int):
    """The samples of the last subset level (grey) and the failure samples found (subset: red, importance sampling:
    purple) in the physical coordinates i, j, into `ax`. Returns `ax`."""
    names, lo, hi = data.names, data.box["lo"], data.box["hi"]
    if data.subset is not None:
        last = np.asarray(data.subset["x"])[-1]
        ax.plot(last[:, i], last[:, j], ".", color="C7", ms=2, alpha=0.4, label="last subset level")
    if data.importance is not None:
        x = np.asarray(data.importance["x"])
        ok = ~np.asarray(data.importance["fail"]).astype(bool)
        ax.plot(
            x[ok][:300, i],
            x[ok][:300, j],
            ".",
            color="C9",
            ms=2,
            alpha=0.3,
            label="importance samples (not failing, 300)",
        )
    for m, r in reversed(_methods(data)):  # subset simulation's failures on top
        x = np.asarray(r["failures"]["x"]).reshape(-1, len(names))
        shown = x[:FAILURES_SHOWN]
        more = f", {FAILURES_SHOWN} shown" if len(x) > FAILURES_SHOWN else ""
        ax.plot(
            shown[:, i],
            shown[:, j],
            "+" if m == "subset" else "x",
            color=METHOD_COLORS[m],
            ms=6 if m == "subset" else 3,
            alpha=0.8 if m == "subset" else 0.4,
            label=f"failures, {METHOD_LABELS[m]} ({len(x)}{more})",
        )
    x, _ = failure_points(data)
    zoomed = []
    for k, setter in ((i, ax.set_xlim), (j, ax.set_ylim)):
        a, b, w = lo[k], hi[k], hi[k] - lo[k]
        if len(x) and np.ptp(x[:, k]) < ZOOM_BELOW * w:  # the failures fill a corner: zoom onto them
            a, b = (
                max(lo[k], x[:, k].min() - 0.15 * max(np.ptp(x[:, k]), 0.01 * w)),
                hi[k]
                if x[:, k].max() > (hi[k] - 0.05 * w)
                else min(hi[k], x[:, k].max() + 0.15 * max(np.ptp(x[:, k]), 0.01 * w)),
            )
            zoomed.append(names[k])
        setter(a - 0.02 * (b - a), b + 0.02 * (b - a))
    ax.set_xlabel(names[i] + (" (zoomed: box " + f"[{lo[i]:.4g}, {hi[i]:.4g}])" if names[i] in zoomed else ""))
    ax.set_ylabel(names[j] + (" (zoomed: box " + f"[{lo[j]:.4g}, {hi[j]:.4g}])" if names[j] in zoomed else ""))
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return ax


def rare_figure(data: RareData):
    """The levels (`draw_levels`) beside the failure samples in the two coordinates most associated with
    failure (`draw_failures`); a `matplotlib.figure.Figure`, not saved."""
    fig = new_figure((13, 4.8))
    ax, axf = fig.subplots(1, 2)
    draw_levels(ax, data)
    lead = leading_coordinates(data, 2)
    if len(lead) == 2:
        draw_failures(axf, data, lead[0], lead[1])
        axf.set_title("failure samples in the two coordinates most associated with failure", fontsize=10)
    else:
        axf.set_axis_off()
    return fig


def weighted_quantiles(x, w, q) -> np.ndarray:
    """Quantiles q of x (N, d) per column under weights w (N,)."""
    out = []
    for col in np.asarray(x).T:
        order = np.argsort(col, kind="stable")
        cw = np.cumsum(np.asarray(w)[order])
        out.append(np.interp(np.asarray(q) * cw[-1], cw, col[order]))
    return np.array(out).T


def failure_quantiles(data: RareData, m: str, r: dict, q=(0.1, 0.5, 0.9)) -> np.ndarray:
    """Quantiles (len(q), d) of the failure samples of method m in box position (0 = lo, 1 = hi): subset
    simulation's as they are (its last level samples the failure domain), importance sampling's weighted by
    φ/q (its samples follow q, not the distribution given failure)."""
    x = np.asarray(r["failures"]["x"]).reshape(-1, len(data.names))
    u = (x - data.box["lo"]) / (data.box["hi"] - data.box["lo"])
    w = np.exp(np.asarray(r["failures"]["log_w"]) - np.max(r["failures"]["log_w"])) if m == "importance" else None
    return weighted_quantiles(u, np.ones(len(u)) if w is None else w, q)


def position_figure(data: RareData, path) -> Path:
    """Where the failure samples lie in the box: subset simulation's failure samples per coordinate (0 = lo,
    1 = hi), and each method's median with its 10–90 % range (importance sampling's weighted by φ/q)."""
    d = len(data.names)
    fig = new_figure((max(6, 0.6 * d + 3), 4.4))
    ax = fig.subplots()
    xs = np.arange(d)
    for k, (m, r) in enumerate(_methods(data)):
        x = np.asarray(r["failures"]["x"]).reshape(-1, d)
        if not len(x):
            continue
        jitter = (k - 0.5) * 0.25
        if m == "subset":
            u = (x - data.box["lo"]) / (data.box["hi"] - data.box["lo"])
            ax.plot(xs[None, :] + jitter + 0 * u, u, ".", color=METHOD_COLORS[m], ms=2, alpha=0.3)
        q = failure_quantiles(data, m, r)
        ax.errorbar(
            xs + jitter,
            q[1],
            yerr=[q[1] - q[0], q[2] - q[1]],
            fmt="_",
            ms=14,
            mew=2,
            capsize=3,
            color=METHOD_COLORS[m],
            label=f"{METHOD_LABELS[m]}: median and 10–90 % of the failures"
            + (" (weighted)" if m == "importance" else f" ({len(x)} samples, dots)"),
        )
    ax.set_xticks(xs, data.names, rotation=45, ha="right", fontsize=8)
    ax.set_ylim(-0.05, 1.3)
    ax.set_yticks(np.linspace(0, 1, 6))
    ax.set_ylabel("position in the box (0 = lo, 1 = hi)")
    ax.set_title("where the failures lie in the input space")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", ncol=1)
    return save_figure(fig, path)


def _num(x, fmt: str) -> str:
    x = float(x)
    return "–" if np.isnan(x) else format(x, fmt)


def status_of(r: dict) -> str:
    """A method's status ("converged" or "not converged: why"; an older file: from its converged flag)."""
    s = r.get("status")
    if s is None:
        return "converged" if bool(r["converged"]) else "not converged"
    return s.decode() if isinstance(s, bytes) else str(s)


def estimate_rows(data: RareData) -> list[list[str]]:
    rows = []
    for m, r in _methods(data):
        budget = " (rare.max_rollouts reached)" if bool(r.get("budget_reached", False)) else ""
        rows.append(
            [
                METHOD_LABELS[m],
                _num(r["estimate"], ".4g"),
                _num(r["cov"], ".3f"),
                f"[{_num(r['ci_low'], '.3g')}, {_num(r['ci_high'], '.3g')}]",
                f"{int(r['rollouts'])}{budget}",
                _num(r["plain_mc_samples"], ".3g"),
                status_of(r),
            ]
        )
    return rows


ESTIMATE_HEADERS = ["method", "P(failure)", "CoV", "interval", "rollouts", "plain MC for the same CoV", "status"]


def diagnostic_rows(data: RareData) -> list[list[str]]:
    """Importance sampling's weight diagnostics against their limits (each passes or not)."""
    r = data.importance
    checks = [
        ("ESS / final samples", "ess_fraction", "limit_min_ess_fraction", ">=", lambda v, lim: v >= lim),
        (
            "largest weight's share of the sum",
            "max_weight_share",
            "limit_max_weight_share",
            "<=",
            lambda v, lim: v <= lim,
        ),
        (
            "CoV of the first half / what the whole's predicts",
            "cov_ratio",
            "limit_max_cov_ratio",
            "within 1/x, x",
            lambda v, lim: 1 / lim <= v <= lim,
        ),
    ]
    rows = []
    for label, k, lim, rel, ok in checks:
        v, limit = float(r[k]), float(r[lim])
        rows.append([label, f"{v:.4g}", f"{rel} {limit:g}", "yes" if ok(v, limit) else "no"])
    rows.append(["ESS", f"{float(r['ess']):.4g}", "", ""])
    rows.append(
        [
            "mean(1_F phi/q), its CoV (reported or not)",
            f"{float(r['raw_estimate']):.4g}, {float(r['raw_cov']):.3f}",
            "",
            "",
        ]
    )
    share = ", ".join(f"{x:.2f}" for x in np.asarray(r["component_share"]))
    rows.append(["components of the importance density, their share of the estimate", share, "", ""])
    return rows


DIAGNOSTIC_HEADERS = ["diagnostic (importance sampling's final weights)", "value", "limit", "passes"]


def agreement_text(data: RareData) -> str | None:
    """The comparison of the two methods' intervals (method = "both"), or None."""
    a = data.attrs.get("agreement")
    a = a.decode() if isinstance(a, bytes) else a
    if a == "disjoint":
        return (
            "WARNING: subset simulation's and importance sampling's intervals do not overlap: at least one "
            "estimate is wrong (mmjax rare exits 5)"
        )
    if a == "overlap":
        return "subset simulation's and importance sampling's intervals overlap"
    return None


def level_rows(data: RareData) -> list[list[str]]:
    s = data.subset
    rows = []
    cum = np.cumprod(np.asarray(s["p"]))
    for j in range(len(s["p"])):
        acc = float(s["acceptance"][j])
        rows.append(
            [
                str(j),
                f"{float(s['threshold'][j]):.5g}",
                f"{float(s['p'][j]):.4f}",
                f"{cum[j]:.4g}",
                f"{float(s['gamma'][j]):.2f}",
                f"{float(s['delta'][j]):.3f}",
                f"{acc:.2f}" if np.isfinite(acc) else "–",
            ]
        )
    return rows


LEVEL_HEADERS = [
    "level",
    "threshold b (surrogate)",
    "p (conditional)",
    "P(surrogate > b)",
    "gamma",
    "delta",
    "acceptance",
]


def location_rows(data: RareData) -> list[list[str]]:
    """Per coordinate: the failures' median and 10–90 % range in the box (0 = lo, 1 = hi) by each method
    (`failure_quantiles`), and the mean z of every failure sample found."""
    methods = [(m, r) for m, r in _methods(data) if len(np.asarray(r["failures"]["y"]))]
    q = {m: failure_quantiles(data, m, r) for m, r in methods}
    zs = [np.asarray(r["failures"]["z"]).reshape(-1, len(data.names)) for _, r in methods]
    z = np.concatenate(zs) if zs else np.zeros((0, len(data.names)))
    rows = []
    for i, n in enumerate(data.names):
        cells = [n, str(data.box["marginal"][i]), f"[{data.box['lo'][i]:.4g}, {data.box['hi'][i]:.4g}]"]
        for m in ("subset", "importance"):
            cells.append(f"{q[m][1, i]:.2f} [{q[m][0, i]:.2f}, {q[m][2, i]:.2f}]" if m in q else "–")
        cells.append(f"{float(z[:, i].mean()):+.2f}" if len(z) else "–")
        rows.append(cells)
    return rows


LOCATION_HEADERS = [
    "coordinate",
    "marginal",
    "box [lo, hi]",
    "failures in box, subset: median [10 %, 90 %]",
    "importance (weighted)",
    "mean z of failures",
]


def report_rare(path, out_dir=None) -> list[str]:
    """The figures of a ``rare.h5``."""
    return [str(p) for p in document(path, out_dir).files]


def document(path, out_dir=None) -> Document:
    """The report of a ``rare.h5``: the estimates, the conditional levels, where the failures lie (tables and
    figures)."""
    data = read_rare(path)
    out = report_folder(path, out_dir)
    figs = [
        Figure(
            save_figure(rare_figure(data), out / "rare_levels.png"),
            "Subset simulation's conditional levels with each method's estimate and interval (left); the "
            "failure samples found, in the two coordinates most associated with failure (right).",
        ),
        Figure(
            position_figure(data, out / "rare_failures.png"),
            "Where the failure samples lie in the box, every coordinate.",
        ),
    ]
    tables = [Table(ESTIMATE_HEADERS, estimate_rows(data), "Estimates of P(failure)")]
    if data.importance is not None and "ess_fraction" in data.importance:
        tables.append(Table(DIAGNOSTIC_HEADERS, diagnostic_rows(data), "Importance sampling: the weights' diagnostics"))
    if data.subset is not None:
        tables.append(Table(LEVEL_HEADERS, level_rows(data), "Subset simulation: the levels"))
    tables.append(Table(LOCATION_HEADERS, location_rows(data), "Where the failures lie"))
    rows = condition_rows(data.cfg) + [("box coordinates", str(len(data.names)))]
    doc = Document(
        f"Rare failures: {data.cfg.run.name}",
        "rare failures",
        Path(path),
        rows,
        None,
        [
            Section(
                "Estimates",
                [ln for ln in summary_text(path).splitlines() if not ln.startswith("failure samples found")],
                tables=tables,
            ),
            Section("Figures", figures=figs),
        ],
        provenance(data.attrs),
    )
    md = out / "rare.md"
    md.write_text(doc.header_markdown() + "\n" + "\n".join(t.markdown() for t in tables))
    doc.files = [f.path for f in figs] + [md]
    return doc


def summary_text(path) -> str:
    data = read_rare(path)
    conf = float(data.attrs.get("confidence", 0.95))
    lines = [
        f"P({data.cfg.mc.failure}) over {len(data.names)} box coordinates in standard normal space "
        f"({conf:.0%} intervals, lognormal with the estimate's CoV):"
    ]
    for m, r in _methods(data):
        est, cov = float(r["estimate"]), float(r["cov"])
        extra = ""
        if m == "subset":
            extra = f", {int(r['levels'])} levels of {int(r['samples_per_level'])}"
        else:
            k = len(np.asarray(r["final_pi"]).reshape(-1))
            extra = (
                f", {len(r['level'])} cross-entropy iterations from {r['start']}, {k} mixture "
                f"component{'s' if k > 1 else ''}, ESS {float(r['ess']):.0f}"
            )
        budget = " (rare.max_rollouts reached)" if bool(r.get("budget_reached", False)) else ""
        status = status_of(r)
        if not np.isfinite(est):
            lines.append(f"  {METHOD_LABELS[m]}: no estimate, {status}; {int(r['rollouts'])} rollouts{budget}{extra}")
            continue
        need = float(r["plain_mc_samples"])
        lines.append(
            f"  {METHOD_LABELS[m]}: {est:.4g} (CoV {cov:.3f}) [{float(r['ci_low']):.3g}, "
            f"{float(r['ci_high']):.3g}], {int(r['rollouts'])} rollouts{budget}{extra}"
            f"{'' if status == 'converged' else ' (' + status + ')'}; plain Monte Carlo "
            f"needs {need:.3g} for that CoV"
        )
    agree = agreement_text(data)
    if agree:
        lines.append(agree)
    x, _ = failure_points(data)
    lead = leading_coordinates(data, 3)
    if len(x):
        lines.append(
            f"failure samples found: {len(x)}; most associated with failure: "
            + ", ".join(
                f"{data.names[i]} (median {np.median(x[:, i]):.4g} in [{data.box['lo'][i]:.4g}, "
                f"{data.box['hi'][i]:.4g}])"
                for i in lead
            )
        )
    return "\n".join(lines)


def interval_samples(p: float, rel_half_width: float, confidence: float = 0.95) -> float:
    """Plain Monte Carlo samples for a relative half-width of the interval (normal approximation)."""
    k = float(stats.norm.ppf(0.5 + confidence / 2))
    return k**2 * (1 - p) / (p * rel_half_width**2)
