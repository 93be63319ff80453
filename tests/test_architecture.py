"""The import graph of the package, read with `ast`: one-way layers, no cycles, no private names
across modules, config without JAX, store and analysis without plotting, domain on the standard
library alone. A planted back-import is caught (the checker checks itself)."""

from __future__ import annotations

import ast
import shutil
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

# rank of each part of the package: a module may import a lower rank, or its own part
LAYERS = {
    "mmjax.domain": 0,
    "mmjax.runtime": 0,
    "mmjax.core": 1,
    "mmjax.config": 1,
    "mmjax.analysis": 2,
    "mmjax.store": 3,
    "mmjax.engine": 4,
    "mmjax.search": 5,  # the gradient searches (tuning, worst case) over the engine, below the jobs
    "mmjax.jobs": 6,
    "mmjax.reports": 6,
    "mmjax.results": 7,
    "mmjax.kinds": 8,  # the table of job kinds: each kind's runner, store reader, result, report and summary
    "mmjax.api": 9,
    "mmjax.notebook": 9,  # the tutorials' set-up (notebooks/): stdlib and the domain
    "mmjax.cli": 10,
    "mmjax": 11,  # the package's own __init__: the flat public face
}
NUMERICS = {"jax", "jaxlib", "optax"}
PLOTTING = {"matplotlib"}
# third-party packages each part may import (directly); None: any
THIRD_PARTY = {
    "mmjax.domain": set(),
    "mmjax.runtime": {"jax", "jaxlib", "numpy", "optax", "h5py"},  # provenance records their versions
    "mmjax.config": {"numpy", "scipy"},
    "mmjax.analysis": {"numpy", "scipy", "SALib"},
    "mmjax.store": {"numpy", "h5py"},
}


def part_of(module: str) -> str:
    for name in sorted(LAYERS, key=len, reverse=True):
        if module == name or module.startswith(name + "."):
            return name
    raise AssertionError(f"{module}: not in any layer of LAYERS")


def read_graph(src: Path):
    """(internal edges {module: {(target, line)}}, external {module: {top-level package}}, private imports)."""
    files = {}
    for path in (src / "mmjax").rglob("*.py"):
        rel = path.relative_to(src).with_suffix("")
        name = ".".join(rel.parts)
        files[name[: -len(".__init__")] if name.endswith(".__init__") else name] = path
    internal, external, private = {m: set() for m in files}, {m: set() for m in files}, []
    for module, path in files.items():
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [(a.name, None) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = module.split(".") if is_pkg else module.split(".")[:-1]
                    base = base[: len(base) - node.level + 1]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module
                targets = [(mod, a.name) for a in node.names]
            for mod, name in targets:
                top = mod.split(".")[0]
                if top != "mmjax":
                    if top not in sys.stdlib_module_names:
                        external[module].add(top)
                    continue
                full = f"{mod}.{name}" if name and f"{mod}.{name}" in files else mod
                if full != module:
                    internal[module].add((full, node.lineno))
                if name and name.startswith("_") and full == mod and mod != module:
                    private.append(f"{module}:{node.lineno} imports the private name {name} of {mod}")
    return internal, external, private


def violations(src: Path) -> list[str]:
    internal, external, private = read_graph(src)
    out = list(private)
    for module, edges in internal.items():
        part = part_of(module)
        for target, line in edges:
            tpart = part_of(target)
            if tpart != part and LAYERS[tpart] >= LAYERS[part]:
                out.append(
                    f"{module}:{line} imports {target}: {part} (layer {LAYERS[part]}) may not import "
                    f"{tpart} (layer {LAYERS[tpart]})"
                )
        allowed = THIRD_PARTY.get(part)
        if allowed is not None and external[module] - allowed:
            out.append(f"{module} imports {sorted(external[module] - allowed)}; {part} may import {sorted(allowed)}")
    # what a module pulls in, transitively, inside the package
    reach = {}

    def closure(m):
        if m not in reach:
            reach[m] = set()
            stack = [t for t, _ in internal[m]]
            while stack:
                t = stack.pop()
                if t not in reach[m]:
                    reach[m].add(t)
                    stack.extend(u for u, _ in internal[t])
        return reach[m]

    for module in internal:
        if module in closure(module):
            out.append(f"{module} is on an import cycle")
        pulled = set().union(external[module], *(external[t] for t in closure(module)))
        part = part_of(module)
        if part in ("mmjax.config", "mmjax.domain") and pulled & NUMERICS:
            out.append(f"{module} pulls in {sorted(pulled & NUMERICS)} (config and domain import no JAX or optax)")
        if part in ("mmjax.store", "mmjax.analysis", "mmjax.config", "mmjax.domain") and pulled & PLOTTING:
            out.append(f"{module} pulls in plotting {sorted(pulled & PLOTTING)}")
    return sorted(out)


def test_layers_are_one_way_with_no_cycles_and_no_private_imports():
    assert violations(SRC) == []


def test_the_cli_stands_on_the_api_alone():
    internal, _, _ = read_graph(SRC)
    assert {t for t, _ in internal["mmjax.cli"]} == {"mmjax.api"}


def test_reports_read_labels_from_the_file_not_the_engine():
    """No module under mmjax.reports imports the engine (or the numerics below it), directly or through another:
    drawing a figure from a file needs no JAX engine."""
    internal, _, _ = read_graph(SRC)
    pulled = set()
    stack = [t for m in internal if part_of(m) == "mmjax.reports" for t, _ in internal[m]]
    while stack:
        t = stack.pop()
        if t not in pulled:
            pulled.add(t)
            stack.extend(u for u, _ in internal[t])
    assert not {part_of(t) for t in pulled} & {"mmjax.engine", "mmjax.search", "mmjax.jobs"}


def test_every_module_is_in_a_layer():
    internal, _, _ = read_graph(SRC)
    for module in internal:
        part_of(module)


@pytest.mark.parametrize(
    "file, line, expected",
    [
        ("core/rollout.py", "from mmjax.jobs import montecarlo", "mmjax.core (layer 1) may not import mmjax.jobs"),
        ("search/worst_case.py", "from mmjax.jobs import worst", "mmjax.search (layer 5) may not import mmjax.jobs"),
        ("engine/batch.py", "from mmjax.search import tuning", "mmjax.engine (layer 4) may not import mmjax.search"),
        ("config/schema.py", "import jax", "config and domain import no JAX"),
        ("config/schema.py", "from mmjax.core.svec import SVec", "may not import mmjax.core"),
        ("store/files.py", "from mmjax.reports.style import DPI", "may not import mmjax.reports"),
        ("analysis/failure.py", "from mmjax.analysis.statistics import _channel_names", "private name"),
        ("analysis/statistics.py", "from mmjax.analysis.sweep import best_point", "on an import cycle"),
    ],
)
def test_a_planted_violation_is_caught(tmp_path, file, line, expected):
    shutil.copytree(SRC / "mmjax", tmp_path / "mmjax")
    target = tmp_path / "mmjax" / file
    target.write_text(target.read_text() + f"\n{line}\n")
    found = violations(tmp_path)
    assert any(expected in v for v in found), found
