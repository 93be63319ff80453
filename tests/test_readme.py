"""The README cannot rot: every Python code block runs (in order, in one namespace, in a scratch
folder beside the ready configs), and every `mmjax ...` command of its shell blocks parses."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from mmjax.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
BLOCKS = re.findall(r"^```(\w*)\n(.*?)^```", README, flags=re.S | re.M)


def test_readme_has_python_blocks():
    assert sum(1 for lang, _ in BLOCKS if lang == "python") >= 4


def test_every_python_block_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sweeps").symlink_to(ROOT / "sweeps")
    namespace: dict = {}
    try:
        for i, (lang, code) in enumerate(BLOCKS):
            if lang == "python":
                exec(compile(code, f"README.md python block {i}", "exec"), namespace)  # noqa: S102
    finally:
        from mmjax.core.models import MODELS

        MODELS.pop("pendulum", None)  # the README registers a model; leave the registry as it was
    assert (tmp_path / "results" / "tour" / "mc" / "mc.h5").exists()
    assert namespace["est"].n == 64


def _commands():
    for lang, code in BLOCKS:
        if lang != "bash":
            continue
        for line in code.splitlines():
            line = line.split("#", 1)[0].strip()
            for part in line.split("&&"):
                words = shlex.split(part)
                if words and words[0] == "mmjax":
                    yield words[1:]


@pytest.mark.parametrize("argv", list(_commands()), ids=lambda a: " ".join(a)[:60])
def test_every_shell_command_parses(argv):
    build_parser().parse_args(argv)  # SystemExit (exit 2) on an unknown command or option
