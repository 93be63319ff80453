"""The documentation site cannot rot: the generated config reference names every key of every schema and
every parameter of every registered law, each with its unit and meaning, declared once, that
`mmjax <job> --help` prints too; mkdocs.yml's nav names pages that exist (no MkDocs needed)."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

import mmjax  # noqa: F401  (registers the shipped models, controllers and observers)
from mmjax.cli import HELP_SECTIONS, build_parser
from mmjax.config import NONE, SECTION_KEYS
from mmjax.config.marginals import DISTRIBUTIONS
from mmjax.config.rare import RARE_SCHEMA
from mmjax.config.schema import SCHEMA, law_keys
from mmjax.config.sweep import SWEEP_KEYS
from mmjax.config.tune import TUNE_SCHEMA
from mmjax.config.worst import SENSITIVITY_SCHEMA, WORST_SCHEMA
from mmjax.core.law import CONTROLLERS, OBSERVERS

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
MKDOCS_YML = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")


def _script(name: str):
    """A script of docs/ as a module."""
    spec = importlib.util.spec_from_file_location(name, DOCS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


GEN = _script("gen_config_reference")
NOTEBOOKS = _script("execute_notebooks")


@pytest.fixture(scope="module")
def page() -> str:
    return GEN.config_reference_markdown()


def test_every_schema_key_is_in_the_config_reference(page):
    sections = {
        **SCHEMA,
        "tune": TUNE_SCHEMA,
        "worst": WORST_SCHEMA,
        "sensitivity": SENSITIVITY_SCHEMA,
        "rare": RARE_SCHEMA,
    }
    missing = [f"{s}.{k}" for s, keys in sections.items() for k in keys if f"`{s}.{k}`" not in page]
    missing += [f"sweep.{k}" for k in SWEEP_KEYS if f"`sweep.{k}`" not in page]
    missing += [f"[{s}]" for s in (*sections, "sweep", "uncertainty") if f"`[{s}]`" not in page]
    missing += [d for d in DISTRIBUTIONS if f"`{d}`" not in page]
    assert not missing, f"not in the config reference: {missing}"


def test_every_registered_law_and_parameter_is_in_the_config_reference(page):
    assert CONTROLLERS and OBSERVERS
    missing = []
    for section, registry in (("controller", CONTROLLERS), ("observer", OBSERVERS)):
        for name, law in registry.items():
            if f"### `{name}`" not in page:
                missing.append(f"{section} {name}")
            for p in (*law.params, *law.options):
                if f"`{section}.{p.name}`" not in page:
                    missing.append(f"{section} {name}: {p.name}")
    assert not missing, f"not in the config reference: {missing}"


def _nav_pages() -> list[str]:
    """The page paths of mkdocs.yml's nav (a regex read: PyYAML need not be installed)."""
    nav = MKDOCS_YML.split("\nnav:\n", 1)[1]
    nav = re.split(r"\n(?=\S)", nav, maxsplit=1)[0]  # up to the next top-level key
    return re.findall(r"^\s*-\s*(?:[^\n]*?:\s+)?([\w./-]+\.(?:md|py|ipynb))\s*$", nav, flags=re.M)


def test_the_nav_names_pages_that_exist():
    pages = _nav_pages()
    assert len(pages) >= 10 and GEN.PAGE in pages
    missing = [p for p in pages if p != GEN.PAGE and not (DOCS / p).is_file()]
    assert not missing, f"mkdocs.yml's nav names pages that are not under docs/: {missing}"
    assert not (DOCS / GEN.PAGE).exists(), "the config reference is generated at build time, not committed"
    assert "- docs/gen_config_reference.py" in MKDOCS_YML  # the hook that generates it


def test_the_pages_images_exist():
    missing = [
        f"{md.relative_to(DOCS)}: {src}"
        for md in DOCS.rglob("*.md")
        for src in re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", md.read_text(encoding="utf-8"))
        if not (md.parent / src).is_file()
    ]
    assert not missing, f"images the pages show that do not exist: {missing}"


def _declared():
    """(where, Key) of every declared key: the sections of fixed keys and every registered law's own keys."""
    for section, keys in SECTION_KEYS.items():
        for name, key in keys.items():
            yield f"{section}.{name}", key
    for section, registry in (("controller", CONTROLLERS), ("observer", OBSERVERS)):
        for law in registry.values():
            for name, key in law_keys(law).items():
                yield f"{section} {law.name}: {name}", key


def test_every_key_declares_its_unit_and_meaning_once():
    assert set(SECTION_KEYS) >= {*SCHEMA, "sweep", "sweep.axes", "tune", "worst", "sensitivity", "rare"}
    assert SECTION_KEYS["tune"] is TUNE_SCHEMA and SECTION_KEYS["sweep"] is SWEEP_KEYS  # the declarations themselves
    declared = list(_declared())
    assert len(declared) > 150
    bad = [where for where, key in declared if not (key.unit.strip() and key.meaning.strip())]
    assert not bad, f"keys without a unit (or {NONE!r}) or a meaning: {bad}"
    one_line = [where for where, key in declared if "\n" in key.meaning or len(key.meaning) > 100]
    assert not one_line, f"meanings that are not one short line: {one_line}"


def test_the_config_reference_gives_each_key_its_unit_and_meaning(page):
    rows = {line.split(" | ")[0].lstrip("| "): line for line in page.splitlines() if line.startswith("| `")}
    missing = []
    for section, keys in SECTION_KEYS.items():
        for name, key in keys.items():
            row = rows.get(f"`{section}.{name}`", "")
            if f"| {GEN.cell(key.unit)} | {GEN.cell(key.meaning)} |" not in row:
                missing.append(f"{section}.{name}")
    assert not missing, f"rows without their declared unit and meaning: {missing}"
    assert "| `simulation.dt` | s | RK4 integration step | positive float | `0.001` |" in page


@pytest.fixture
def help_text(capsys):
    def run(argv):
        with pytest.raises(SystemExit) as stop:
            build_parser().parse_args(argv)
        assert stop.value.code == 0
        return capsys.readouterr().out

    return run


@pytest.mark.parametrize("command", sorted(HELP_SECTIONS))
def test_a_jobs_help_lists_its_sections_keys(help_text, command):
    text = help_text([command, "--help"])
    for section in HELP_SECTIONS[command]:
        for name, key in SECTION_KEYS[section].items():
            assert any(line.lstrip().startswith(f"{name} = ") and key.meaning in line for line in text.splitlines()), (
                f"mmjax {command} --help: {section}.{name}"
            )


def test_mc_help_shows_samples_with_its_default_and_unit(help_text):
    text = help_text(["mc", "--help"])
    (line,) = [s for s in text.splitlines() if s.lstrip().startswith("samples = ")]
    assert line.split()[:3] == ["samples", "=", "4096"] and line.endswith("[samples]")
    assert "[mc] keys" in text and "chunk_size = 256" in text


def test_the_top_help_names_every_command(help_text):
    text = " ".join(help_text(["--help"]).split())
    commands = re.search(r"\{([\w,]+)\}", text)[1].split(",")  # the usage line's {simulate,mc,...}
    description = text.split("Command line: ", 1)[1].split(".", 1)[0]  # the whole first paragraph, to its end
    assert description.replace("mmjax ", "").split(", ") == commands


def test_the_site_shows_every_notebook_as_it_ran_from_its_current_source():
    """docs/notebooks/*.ipynb have the cells of notebooks/*.py, every code cell run (no error), with figures."""
    import nbformat

    sources = NOTEBOOKS.sources()
    assert [p.stem[:2] for p in sources] == ["01", "02", "03", "04", "05"]
    stale = [why for p in sources if (why := NOTEBOOKS.stale(p))]
    assert not stale, f"{stale}: run python docs/execute_notebooks.py"
    nav = _nav_pages()
    for p in sources:
        assert f"notebooks/{p.stem}.ipynb" in nav
        nb = nbformat.read(NOTEBOOKS.STORED / f"{p.stem}.ipynb", as_version=4)
        code = [c for c in nb.cells if c.cell_type == "code"]
        assert all(c.execution_count for c in code), f"{p.stem}: cells not run"
        outputs = [o for c in code for o in c.outputs]
        assert not [o for o in outputs if o.output_type == "error"], p.stem
        showing = [c for c in code if "show(" in c.source]  # mmjax.notebook.show(paths) or plt.show()
        assert showing and all(any("image/png" in o.get("data", {}) for o in c.outputs) for c in showing), (
            f"{p.stem}: a cell that shows a figure has none"
        )
        assert nb.metadata["mmjax"] == {"source": f"notebooks/{p.name}", "size": NOTEBOOKS.SIZE}
