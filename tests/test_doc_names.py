"""Every dotted `mmjax.x.y` name the docs write resolves, so the docs cannot drift from the code.

Where names are read: the docstrings and comments of every module under src/mmjax, README.md and
every .md under docs/. A name is a dotted run of identifiers starting with `mmjax.` (in backticks or
bare); a call's parentheses and trailing punctuation are not part of it.

The rules, each for something that looks like a name but is not a reference:
- a run preceded by `.`, `/` or `-`, or followed by `/` or `-`, is part of a file name or a longer
  word (`.mmjax.lock`), not a name;
- a run equal to a string constant in the package's code is that string (the file kinds of
  `mmjax.store.files.KINDS` such as "mmjax.mc", the entry-point group `mmjax.cli.ENTRY_POINT_GROUPS`).

A name resolves if importing its longest importable module prefix and getattr-ing the remaining
parts succeeds (`mmjax.core.rollout.System.horizon` through the class's attributes).
"""

import ast
import functools
import importlib
import io
import re
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "mmjax"
NAME = re.compile(r"(?<![\w./-])mmjax(?:\.[A-Za-z_]\w*)+(?![\w/-])")


def _python_docs(path: Path):
    """(line number, text) of every comment and docstring (of a module, class, function or attribute) of one module."""
    source = path.read_text(encoding="utf-8")
    lines = source.splitlines()
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            yield tok.start[0], tok.string
    for node in ast.walk(ast.parse(source)):  # a string standing alone as a statement: a docstring
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
            for n in range(node.lineno, node.end_lineno + 1):
                yield n, lines[n - 1]


def _code_strings() -> set[str]:
    """Every string constant of the package's code."""
    return {
        node.value
        for path in PACKAGE.rglob("*.py")
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
        if isinstance(node, ast.Constant) and isinstance(node.value, str)
    }


def _mentions():
    """(name, file, line) of every name the docs write."""
    texts = [(path, _python_docs(path)) for path in sorted(PACKAGE.rglob("*.py"))]
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        texts.append((path, enumerate(path.read_text(encoding="utf-8").splitlines(), start=1)))
    for path, lines in texts:
        for n, text in lines:
            for name in NAME.findall(text):
                yield name, path.relative_to(ROOT), n


@functools.cache
def _resolves(name: str) -> bool:
    parts = name.split(".")
    for cut in range(len(parts), 1, -1):
        module = ".".join(parts[:cut])
        try:
            obj = importlib.import_module(module)
        except ModuleNotFoundError as e:
            if e.name is not None and (module + ".").startswith(e.name + "."):
                continue  # that prefix is no module: try a shorter one
            raise  # a module that exists but fails to import is an error of its own
        break
    else:
        obj, cut = importlib.import_module("mmjax"), 1
    for part in parts[cut:]:
        if not hasattr(obj, part):
            return False
        obj = getattr(obj, part)
    return True


def test_the_name_pattern():
    text = "see `mmjax.config.ready`, mmjax.configure() and mmjax.core.rollout.System.horizon. (.mmjax.lock)"
    assert NAME.findall(text) == ["mmjax.config.ready", "mmjax.configure", "mmjax.core.rollout.System.horizon"]


def test_every_mmjax_name_in_the_docs_resolves():
    mentions = list(_mentions())
    assert len(mentions) > 100  # the collection itself works: the docs name the package's modules often
    strings = _code_strings()
    bad = sorted((str(path), n, name) for name, path, n in mentions if name not in strings and not _resolves(name))
    if bad:
        pytest.fail(
            f"{len(bad)} names in the docs do not resolve:\n" + "\n".join(f"{p}:{n}: {name}" for p, n, name in bad)
        )
