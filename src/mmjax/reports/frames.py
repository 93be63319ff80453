"""Results as pandas DataFrames, where a table is their natural form: a Monte Carlo run's per-sample
metrics, its percentile table (the rows of ``percentiles.csv``), a comparison's failure and paired
difference tables. pandas comes with xarray (a dependency); it is imported on first use only.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np


def _pandas():
    import pandas  # lazily: `import mmjax` does not load it

    return pandas


def column_names(name: str, values: np.ndarray, channels: Sequence[str]) -> list[str]:
    """The columns of one stored array: `name`, or ``name[channel]`` per channel of a per-channel one."""
    return [name] if values.ndim == 1 else [f"{name}[{c}]" for c in channels]


def sample_frame(metrics: Mapping[str, Mapping[str, np.ndarray]], channels: Sequence[str], units: Mapping) -> object:
    """One row per (variant, sample) of `metrics` {variant: {name: (N,) or (N, n)}}, a column per metric and
    channel (``rms_z1_late[theta1]``), the stored values as they are (rows not run: NaN, status −1);
    ``attrs["units"]``: {column: unit}."""
    pd = _pandas()
    frames, col_units = [], {}
    for variant, ms in metrics.items():
        cols = {}
        for name, x in ms.items():
            x = np.asarray(x)
            names = column_names(name, x, channels)
            unit = units.get(name, "")
            for j, col in enumerate(names):
                cols[col] = x if x.ndim == 1 else x[:, j]
                u = unit[j] if isinstance(unit, tuple) and x.ndim > 1 else unit
                col_units[col] = ", ".join(dict.fromkeys(u)) if isinstance(u, tuple) else str(u)
        n = len(next(iter(cols.values()))) if cols else 0
        index = pd.MultiIndex.from_arrays([[variant] * n, np.arange(n)], names=["variant", "sample"])
        frames.append(pd.DataFrame(cols, index=index))
    frame = pd.concat(frames) if frames else pd.DataFrame()
    frame.attrs["units"] = col_units
    return frame


def rows_frame(rows: Sequence[Mapping], columns: Sequence[str]) -> object:
    """A DataFrame of `rows` (dicts with the keys `columns`), e.g. `mmjax.reports.histograms.percentile_rows`."""
    return _pandas().DataFrame([{c: r[c] for c in columns} for r in rows], columns=list(columns))


def comparison_frame(comparison, table: str = "differences") -> object:
    """The tables of a comparison (`mmjax.reports.compare.Comparison`) as numbers: ``"failure"``: per run
    P(failure) and the reference's with their intervals, the discordant counts, McNemar's exact p;
    ``"differences"``: per run, metric and channel, run − reference of the mean, p50 and p95 with the
    paired bootstrap interval (``_lo``, ``_hi``) and the samples used."""
    c = comparison
    rows = []
    if table == "failure":
        for label, t in c.tables.items():
            fa, fb, mn = t["failure_a"], t["failure_b"], t["mcnemar"]
            rows.append(
                {
                    "run": label,
                    "reference": c.reference.label,
                    "p_failure": fb.p_hat,
                    "p_failure_lo": fb.lo,
                    "p_failure_hi": fb.hi,
                    "p_failure_reference": fa.p_hat,
                    "p_failure_reference_lo": fa.lo,
                    "p_failure_reference_hi": fa.hi,
                    "fails_reference_not": mn.b_only,
                    "reference_fails_not": mn.a_only,
                    "mcnemar_p": mn.p_value,
                }
            )
    elif table == "differences":
        units = c.channels.metric_units()
        for label, t in c.tables.items():
            for key, d in t["differences"].items():
                name, _, j = key.partition("[")
                unit = units.get(name, "")
                unit = unit[int(j[:-1])] if j and isinstance(unit, tuple) else unit
                row = {
                    "run": label,
                    "metric": name,
                    "channel": c.channels.names[int(j[:-1])] if j else "",
                    "unit": str(unit),
                }
                for stat, e in (("mean", d.mean), ("p50", d.percentiles[50.0]), ("p95", d.percentiles[95.0])):
                    row.update({stat: e.value, f"{stat}_lo": e.lo, f"{stat}_hi": e.hi})
                rows.append({**row, "n": d.n_used})
    else:
        raise ValueError(f"table: {table!r} is not a table of a comparison; allowed: 'differences', 'failure'")
    return _pandas().DataFrame(rows)
