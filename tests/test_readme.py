"""The README and the documentation pages cannot rot: the Python code blocks of the guide run (page after
page in the order below, in one namespace, in a scratch folder beside the ready configs), and every
`mmjax ...` command of the shell blocks of the README and of every page parses."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from mmjax.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = [ROOT / "README.md", *sorted(DOCS.rglob("*.md"))]
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", flags=re.S | re.M)

# the pages whose Python blocks run, in this order: a later page's blocks use what an earlier one made
# (results-files.md opens the `mc` and `sw` of python-api.md)
RUN = ("guide/laws.md", "guide/python-api.md", "guide/models.md", "guide/results-files.md")
# pages whose Python blocks are shown but not run here, and why
SHOWN = {
    "getting-started.md": "the paper's full 10 s scenario, over a minute of compiling on 2 cores; "
    "python-api.md runs the same call over 2 s"
}


def _blocks(page: Path) -> list[tuple[str, str]]:
    return FENCE.findall(page.read_text(encoding="utf-8"))


def _name(page: Path) -> str:
    return page.relative_to(DOCS).as_posix() if page.is_relative_to(DOCS) else page.name


def test_every_python_block_is_run_or_said_why_not():
    with_python = {_name(p) for p in PAGES if any(lang == "python" for lang, _ in _blocks(p))}
    assert with_python == set(RUN) | set(SHOWN), "a page's Python blocks are neither run nor listed in SHOWN"
    assert sum(lang == "python" for page in RUN for lang, _ in _blocks(DOCS / page)) >= 7


def test_every_python_block_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sweeps").symlink_to(ROOT / "sweeps")
    namespace: dict = {}
    try:
        for page in RUN:
            for i, (lang, code) in enumerate(_blocks(DOCS / page)):
                if lang == "python":
                    exec(compile(code, f"docs/{page} python block {i}", "exec"), namespace)  # noqa: S102
    finally:
        from mmjax.core.law import CONTROLLERS
        from mmjax.core.models import MODELS

        MODELS.pop("pendulum", None)  # the pages register a model and a law; leave the registries as they were
        CONTROLLERS.pop("pid_i", None)
    assert (tmp_path / "results" / "tour" / "mc" / "mc.h5").exists()
    assert namespace["est"].n == 64
    assert namespace["run"].config.model.name == "pendulum"  # the user model of models.md ran


def _commands():
    for page in PAGES:
        for lang, code in _blocks(page):
            if lang != "bash":
                continue
            for line in code.replace("\\\n", " ").splitlines():  # a line continued with a backslash: one command
                line = line.split("#", 1)[0].strip()
                for part in line.split("&&"):
                    words = shlex.split(part)
                    if words and words[0] == "mmjax":
                        yield _name(page), words[1:]


COMMANDS = list(_commands())


def test_the_pages_have_commands():
    assert len(COMMANDS) >= 40 and {page for page, _ in COMMANDS} >= {"README.md", "guide/monte-carlo.md"}


@pytest.mark.parametrize("argv", [a for _, a in COMMANDS], ids=[f"{p}: {' '.join(a)[:50]}" for p, a in COMMANDS])
def test_every_shell_command_parses(argv):
    build_parser().parse_args(argv)  # SystemExit (exit 2) on an unknown command or option
