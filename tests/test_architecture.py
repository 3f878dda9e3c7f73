"""The layout is the architecture: the import graph of otm/ has no circle and no arrow that runs up.

Floors, from the ground up: checks, errors, registry, stopping and settings (they import nothing above);
the library (manifolds, distributions, metrics, networks, transport, filtering, api, resources);
the figures (plots), imported only by the commands and the scripts; the commands; the CLI.
Every import counts, those inside functions too, and importing ``a.b.c`` also runs ``a.b``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "otm"

GROUND = {"otm", "otm.checks", "otm.errors", "otm.registry", "otm.stopping", "otm.settings"}
LIBRARY = ("otm.manifolds", "otm.distributions", "otm.metrics", "otm.networks", "otm.transport", "otm.filtering",
           "otm.api", "otm.resources")
FLOORS = ("ground", "library", "plots", "commands", "cli")


def floor(module: str) -> int:
    if module in GROUND:
        return 0
    if module.startswith(LIBRARY):
        return 1
    if module.startswith("otm.plots"):
        return 2
    if module.startswith("otm.commands"):
        return 3
    if module in ("otm.cli", "otm.__main__"):
        return 4
    raise AssertionError(f"{module}: on no floor (add it to test_architecture.py)")


def modules() -> dict[str, Path]:
    out = {}
    for path in PKG.rglob("*.py"):
        parts = path.relative_to(PKG.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def imports(name: str, path: Path, known: dict) -> set[str]:
    """The otm modules ``name`` imports (with the packages that importing them runs)."""
    tree = ast.parse(path.read_text())
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([node.module] if node.module else []))
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            parts = t.split(".") if t else []
            found.update(".".join(parts[:i]) for i in range(1, len(parts) + 1))
    found.discard(name)
    return {m for m in found if m in known}


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imports(name, path, known) for name, path in known.items()}


def test_every_module_is_on_a_floor_and_imports_none_above_it(graph):
    up = [f"{m} ({FLOORS[floor(m)]}) imports {t} ({FLOORS[floor(t)]})"
          for m, targets in graph.items() for t in sorted(targets) if floor(t) > floor(m)]
    assert not up, "\n".join(up)


def test_the_ground_imports_only_the_ground_below_it(graph):
    assert graph["otm.checks"] <= {"otm"} and graph["otm.stopping"] <= {"otm"}
    assert graph["otm.registry"] <= {"otm", "otm.checks"}
    assert graph["otm.settings"] <= {"otm", "otm.checks"}


def test_the_import_graph_has_no_circle(graph):
    # a package importing its own submodules is the one allowed loop (``otm.filtering`` <-> its files)
    def edges(m):
        return {t for t in graph[m] if not (t == m.rpartition(".")[0] and m in graph[t]) and not m.startswith(t + ".")}

    state, stack, circles = {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in sorted(edges(m)):
            if state.get(t) == 1:
                circles.append(" -> ".join(stack[stack.index(t):] + [t]))
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not circles, "\n".join(circles)


def test_no_two_modules_share_a_name():
    names = {}
    for path in PKG.rglob("*.py"):
        if path.name in ("__init__.py", "__main__.py"):
            continue
        names.setdefault(path.stem, []).append(str(path.relative_to(PKG)))
    packages = {p.name for p in PKG.rglob("*") if p.is_dir() and (p / "__init__.py").exists()}
    shared = {k: v for k, v in names.items() if len(v) > 1 or k in packages}
    assert not shared, shared
