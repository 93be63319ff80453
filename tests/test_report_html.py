"""`mmjax report`: report.html (self-contained, loaded in headless Chromium: no broken image, every
section), report.pdf (vector), markdown tables with the conditions and P(failure)."""

from __future__ import annotations

import base64
import re
import shutil
import subprocess

import pytest

import mmjax
from mmjax.cli import main
from mmjax.reports import parse_formats

RAW = {
    "run": {"name": "html", "seed": 5},
    "simulation": {"horizon": 0.2, "transient": 0.1},
    "mc": {"samples": 16, "chunk_size": 16, "observers": ["ndo", "none"], "failure": "rms_total_late > 1e-3"},
    "uncertainty": {"params": {"m1": {"dist": "uniform", "rel": 0.2}}, "payload": [0.0, 0.5]},
}
PNG = b"\x89PNG\r\n\x1a\n"
SECTIONS = ("conditions", "p-failure", "percentiles", "figures", "provenance")
# after the page has loaded: a marker saying whether every image decoded (naturalWidth > 0)
CHECK = (
    '<script>window.addEventListener("load", function () { var im = document.images, bad = [];'
    " for (var i = 0; i < im.length; i++) { if (!(im[i].complete && im[i].naturalWidth > 0)) bad.push(i); }"
    ' var d = document.createElement("div"); d.id = "image-check";'
    ' d.textContent = (bad.length ? "BROKEN " + bad.join(",") : "IMAGES-OK") + " " + im.length;'
    " document.body.appendChild(d); });</script>"
)


@pytest.fixture(scope="module")
def mc_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    mc = mmjax.monte_carlo(RAW, out=out / "run", progress=False, report=False)
    files = mmjax.report(mc.path, out / "rep")
    return mc, out / "rep", files


def test_html_is_self_contained_with_conditions_failure_tables_and_figures(mc_report):
    mc, rep, files = mc_report
    page = (rep / "report.html").read_text(encoding="utf-8")
    for s in SECTIONS:
        assert f'<section id="{s}">' in page
    srcs = re.findall(r'<img [^>]*src="([^"]+)"', page)
    pngs = sorted(p for p in files if p.suffix == ".png")
    assert len(srcs) == len(pngs) >= 5
    for s in srcs:  # embedded, and each a PNG
        assert s.startswith("data:image/png;base64,")
        assert base64.b64decode(s.split(",", 1)[1])[:8] == PNG
    assert not re.search(r'(src|href)="(?!data:|#)', page)  # nothing outside the page
    # conditions, and P(failure) with the Clopper–Pearson interval of each variant
    assert "0.2 s (shortened" in page and "rms_total_late &gt; 1e-3" in page and "m1 uniform ±20 %" in page
    for v, label in (("ndo", "SMC + NDO"), ("none", "SMC alone")):
        e = mc.failure[v]
        assert f'<td class="l">{label}</td><td class="r">{e.k}/{e.n}</td>' in page
        assert f"[{e.lo:.4g}, {e.hi:.4g}]" in page
    # units in the percentile table; the observer metric of the run without an observer left out
    assert '<td class="l">rms_z1_late</td><td class="l">theta1</td><td class="l">rad</td>' in page
    assert not re.search(r"SMC alone</td><td class=\"l\">rms_obs_error_late", page)
    assert mc.provenance["git_commit"] in page


def test_pdf_and_markdown_tables(mc_report):
    mc, rep, files = mc_report
    pdf = (rep / "report.pdf").read_bytes()
    n_png = sum(p.suffix == ".png" for p in files)
    assert pdf[:5] == b"%PDF-" and len(re.findall(rb"/Type\s*/Page\b", pdf)) >= n_png + 1
    for p in files:  # a vector PDF beside every PNG
        if p.suffix == ".png":
            assert p.with_suffix(".pdf").read_bytes()[:5] == b"%PDF-"
    md = (rep / "percentiles.md").read_text(encoding="utf-8")
    head = md.split("## Percentiles")[0]
    assert "## Conditions" in head and "| horizon | 0.2 s" in head and "## P(failure)" in head
    e = mc.failure["ndo"]
    assert f"| SMC + NDO | {e.k}/{e.n} |" in head


def test_formats_are_chosen_and_checked(mc_report, tmp_path, capsys):
    mc, _, _ = mc_report
    assert parse_formats("HTML, pdf,html") == ("html", "pdf") and parse_formats(["md"]) == ("md",)
    assert main(["report", str(mc.path), "--out", str(tmp_path / "x"), "--format", "html,docx"]) == 2
    assert "--format: unknown report format(s) 'docx'; allowed: html, pdf, md" in capsys.readouterr().err
    assert not (tmp_path / "x" / "report.html").exists()


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


def _dump_dom(browser, page, profile) -> str:
    cmd = [
        browser,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={profile}",
        "--virtual-time-budget=10000",
        "--dump-dom",
        page.as_uri(),
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=True).stdout


@pytest.mark.skipif(_chromium() is None, reason="no chromium on this machine (apt-get install chromium)")
def test_chromium_loads_the_page_with_no_broken_image(mc_report, tmp_path):
    _, rep, files = mc_report
    page = (rep / "report.html").read_text(encoding="utf-8")
    n_png = sum(p.suffix == ".png" for p in files)
    ok, broken = tmp_path / "ok.html", tmp_path / "broken.html"
    ok.write_text(page.replace("</body>", CHECK + "</body>"), encoding="utf-8")
    # the check can fail: the same page with one image cut short
    bad = page.replace("data:image/png;base64,", "data:image/png;base64,AAAA", 1)
    broken.write_text(bad.replace("</body>", CHECK + "</body>"), encoding="utf-8")
    dom = _dump_dom(_chromium(), ok, tmp_path / "profile")
    assert f'<div id="image-check">IMAGES-OK {n_png}</div>' in dom
    for s in SECTIONS:
        assert f'<section id="{s}">' in dom
    assert '<div id="image-check">BROKEN 0 ' in _dump_dom(_chromium(), broken, tmp_path / "profile")
