"""The documentation site cannot rot: the generated config reference names every key of every schema and
every parameter of every registered law, and mkdocs.yml's nav names pages that exist (no MkDocs needed)."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

import mmjax  # noqa: F401  (registers the shipped models, controllers and observers)
from mmjax.config.rare import RARE_SCHEMA
from mmjax.config.schema import SCHEMA
from mmjax.config.sweep import SWEEP_KEYS
from mmjax.config.tune import TUNE_SCHEMA
from mmjax.config.uncertainty import DISTRIBUTIONS
from mmjax.config.worst import SENSITIVITY_SCHEMA, WORST_SCHEMA
from mmjax.core.law import CONTROLLERS, OBSERVERS

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
MKDOCS_YML = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")


def _generator():
    spec = importlib.util.spec_from_file_location("gen_config_reference", DOCS / "gen_config_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


GEN = _generator()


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
