"""Tables for papers: ``percentiles.tex`` and ``compare.tex`` beside the Markdown and CSV, booktabs with
escaped labels (variant labels with ``_ % & #``) and units in the headers, their numbers the CSV's and
the Markdown's to 4 digits; ``to_dataframe()`` equal to the stored arrays (read with h5py) and to
``percentiles.csv``."""

from __future__ import annotations

import csv
import math
import re

import h5py
import numpy as np
import pytest

import mmjax
from mmjax.reports import latex
from mmjax.reports.histograms import CSV_COLUMNS
from mmjax.reports.montecarlo import document as mc_document

LABELS = {"ndo": "SMC_NDO & 100% #1", "none": "SMC {alone} ~2"}
RAW = {
    "run": {"name": "tex", "seed": 2},
    "simulation": {"horizon": 0.05, "transient": 0.02},
    "mc": {
        "samples": 6,
        "chunk_size": 3,
        "failure": "rms_total_late > 0.001",
        "variants": [
            {"name": "ndo", "label": LABELS["ndo"]},
            {"name": "none", "label": LABELS["none"], "observer": {"kind": "none"}},
        ],
    },
    "uncertainty": {"params": {"m1": {"dist": "uniform", "rel": 0.2}}, "payload": [0.0, 1.0]},
}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A two-variant Monte Carlo run with its report, and the comparison of its variants."""
    out = tmp_path_factory.mktemp("tex")
    res = mmjax.monte_carlo(RAW, out=out, progress=False, report=False)
    mc_document(res.path)  # the report's tables and figures, beside mc.h5
    comparison = mmjax.compare(res.path, formats="md")
    return res, comparison


def tabular(text: str) -> tuple[str, list[str], list[list[str]]]:
    """(column spec, header cells, rows of cells) of a booktabs table, after checking its structure."""
    assert text.count(r"\begin{table}") == text.count(r"\end{table}") == 1
    assert text.count(r"\begin{tabular}") == text.count(r"\end{tabular}") == 1
    plain = re.sub(r"\\[{}%&#$_]", "", text)  # braces and specials escaped as \{ ...: not structure
    depth = 0
    for ch in plain:
        depth += {"{": 1, "}": -1}.get(ch, 0)
        assert depth >= 0
    assert depth == 0, "unbalanced braces"
    assert not re.search(r"(?<!\\)[_%#]", text.replace(r"\_", "").replace(r"\%", "").replace(r"\#", "")), text
    assert plain.count("$") % 2 == 0  # math opened and closed
    lines = text.splitlines()
    spec = re.fullmatch(r"\\begin\{tabular\}\{([lr]+)\}", lines[lines.index(r"\toprule") - 1]).group(1)
    top, mid, bottom = (lines.index(r) for r in (r"\toprule", r"\midrule", r"\bottomrule"))
    assert top < mid < bottom and mid == top + 2

    def cells(line: str) -> list[str]:
        assert line.endswith(r" \\")
        parts = re.split(r"(?<!\\)&", line[:-3])
        assert len(parts) == len(spec), (line, spec)
        return [p.strip() for p in parts]

    return spec, cells(lines[top + 1]), [cells(x) for x in lines[mid + 1 : bottom]]


def tex_number(cell: str) -> float:
    """A number cell back as a float (``--``: NaN)."""
    if cell == "--":
        return math.nan
    m = re.fullmatch(r"\$(-?[\d.]+)\\times10\^\{(-?\d+)\}\$", cell)
    return float(m.group(1)) * 10.0 ** int(m.group(2)) if m else float(cell)


def test_escape_and_numbers():
    want = r"a\_b 5\% \& \#1 \{x\} \textasciitilde{} \textasciicircum{} \textbackslash{} \textless{}\textgreater{}"
    assert latex.escape("a_b 5% & #1 {x} ~ ^ \\ <>") == want
    assert latex.number(1.23456e-5) == r"$1.235\times10^{-5}$" and latex.number(0.5) == "0.5"
    assert latex.number(float("nan")) == "--" and latex.number(float("inf")) == r"$\infty$"
    spec, head, rows = tabular(latex.booktabs(["[m]", "b_c"], [["[x", 1.0]], "lr", "100 % & more"))
    assert head == [r"{}[m]", r"b\_c"] and rows == [[r"{}[x", "1"]]
    one = latex.units_in_headers(["metric", "unit", "p95"], [["a", "m", 1.0], ["b", "m", 2.0]], "llr")
    assert one == (["metric", "p95 [m]"], [["a", 1.0], ["b", 2.0]], "lr")
    two = latex.units_in_headers(["metric", "unit", "p95"], [["a", "m", 1.0], ["b", "rad", 2.0]], "llr")
    assert two == (["metric", "p95"], [["a [m]", 1.0], ["b [rad]", 2.0]], "lr")
    with pytest.raises(ValueError, match="booktabs: 2 headers"):
        latex.booktabs(["a", "b"], [["1"]])


def test_percentiles_tex_has_the_csv_numbers(run):
    res, _ = run
    folder = res.path.parent
    with (folder / "percentiles.csv").open(encoding="utf-8") as f:
        want = list(csv.DictReader(f))
    spec, head, rows = tabular((folder / "percentiles.tex").read_text(encoding="utf-8"))
    assert len(rows) == len(want) > 4
    assert "unit" not in head and head[:3] == ["run", "metric", "channel"] and r"n\_finite" in head
    assert {r[0] for r in rows} == {latex.escape(v) for v in LABELS.values()}
    for r, w in zip(rows, want, strict=True):
        assert r[0] == latex.escape(w["run"]) and r[2] == latex.escape(w["channel"])
        assert r[1] == latex.escape(w["metric"] + (f" [{w['unit']}]" if w["unit"] else ""))  # the unit beside it
        for c in ("mean", "std", "p50", "p90", "p95", "p99", "max"):
            got, exact = tex_number(r[head.index(c)]), float(w[c])
            assert (math.isnan(got) and math.isnan(exact)) or got == pytest.approx(exact, rel=5e-4, abs=0), (c, r)
        for c in ("worst_index", "n_finite", "n_nonfinite"):
            assert r[head.index(latex.escape(c))] == w[c]


def test_compare_tex_is_the_markdown_tables(run):
    _, comparison = run
    folder = next(p.parent for p in comparison.files if p.name == "compare.md")
    text = (folder / "compare.tex").read_text(encoding="utf-8")
    md = (folder / "compare.md").read_text(encoding="utf-8")
    tables = text.split(r"\end{table}")[:-1]
    assert len(tables) == 3
    parsed = [tabular(t + r"\end{table}") for t in tables]
    failure, _, diffs = parsed
    assert failure[1][0] == "run" and failure[2][0][0] == latex.escape(LABELS["none"])
    assert r"\%" in text and r"SMC\_NDO \& 100\% \#1" in text and r"SMC \{alone\} \textasciitilde{}2" in text
    md_rows = [[c.strip() for c in line.strip("|").split(" | ")] for line in md.splitlines() if line.startswith("| ")]
    for row in failure[2]:  # the same cells as the Markdown table (escaped)
        assert any([latex.escape(c) for c in m] == row for m in md_rows), row
    assert diffs[1][:2] == ["run", "metric"] and "unit" not in diffs[1]
    assert any("[" in r[1] and r[1].endswith("]") for r in diffs[2])  # units beside the metrics


def test_monte_carlo_to_dataframe_is_the_stored_arrays(run):
    res, _ = run
    df = res.to_dataframe()
    with h5py.File(res.path, "r") as f:
        for v in ("ndo", "none"):
            for name, ds in f[f"{v}/metrics"].items():
                x = ds[()]
                if x.ndim == 1:
                    np.testing.assert_array_equal(df.loc[v][name].to_numpy(), x, err_msg=name)
                    continue
                for j, ch in enumerate(res.channels.names):
                    np.testing.assert_array_equal(df.loc[v][f"{name}[{ch}]"].to_numpy(), x[:, j], err_msg=name)
    assert df.index.names == ["variant", "sample"] and len(df) == 12
    assert df.attrs["units"]["rms_z1_late[theta1]"] == "rad" and df.attrs["units"]["peak_tau[x]"] == "N"
    with pytest.raises(ValueError, match="table: 'nope'"):
        res.to_dataframe("nope")


def test_percentile_dataframe_is_the_csv(run):
    res, _ = run
    folder = res.path.parent
    with (folder / "percentiles.csv").open(encoding="utf-8") as f:
        want = list(csv.DictReader(f))
    df = res.to_dataframe("percentiles")
    assert list(df.columns) == list(CSV_COLUMNS) and len(df) == len(want)
    for (_, r), w in zip(df.iterrows(), want, strict=True):
        for c in CSV_COLUMNS:
            got = r[c]
            if isinstance(got, float):
                assert (math.isnan(got) and w[c] == "nan") or got == float(w[c]), (c, got, w[c])
            else:
                assert str(got) == w[c]


def test_comparison_to_dataframe(run):
    res, comparison = run
    fail = comparison.to_dataframe("failure")
    assert fail["run"].tolist() == [LABELS["none"]] and fail["reference"].tolist() == [LABELS["ndo"]]
    with h5py.File(res.path, "r") as f:  # every sample is shared: the files' own estimates
        assert fail["p_failure"][0] == f["none"].attrs["failure_p"]
        assert fail["p_failure_reference"][0] == f["ndo"].attrs["failure_p"]
        k_none = int(f["none"].attrs["failure_k"])
    assert fail["fails_reference_not"][0] <= k_none
    diffs = comparison.to_dataframe()
    row = diffs[(diffs.metric == "rms_total_late")].iloc[0]
    a = res.metrics["ndo"]["rms_total_late"]
    b = res.metrics["none"]["rms_total_late"]
    assert row["mean"] == pytest.approx(np.mean(b - a), rel=1e-12) and row["mean_lo"] <= row["mean"] <= row["mean_hi"]
    assert set(diffs.columns) >= {"run", "metric", "channel", "unit", "p95", "p95_lo", "p95_hi", "n"}
    with pytest.raises(ValueError, match="table: 'x'"):
        comparison.to_dataframe("x")
