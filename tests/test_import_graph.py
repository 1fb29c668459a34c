"""The import graph of hil/ and firmware_sim/, drawn from the source (ast, nothing imported): no circle anywhere.

Every import counts, at module level or inside a function (a deferred import is still a dependency: the rig's
process start-up imported the service through one). A circle means neither module can be read, tested or moved
without the other; issue 23 found two (firmware_sim/main.py → hil/warmup.py → hil/service/closed_loop.py →
firmware_sim/main.py, and hil/leg/feasibility.py ↔ hil/leg/kinematics.py).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.compute  # reads files only (tests/conftest.py)

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("hil", "firmware_sim")


def modules() -> dict[str, Path]:
    """Dotted name → file, for every module of the packages."""
    out = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The modules of ours that ``name`` imports: ``from a.b import c`` is a.b.c where that is a module, else a.b."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base for alias in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:  # `import a.b.c` of a name inside a module: its module
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imports(name, path, known) for name, path in known.items()}


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected set of more than one module (Tarjan), each as a sorted list."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def test_the_checker_finds_a_circle_and_reads_relative_imports() -> None:
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": set()}) == []
    edges = graph()
    assert "hil.leg.params" in edges["hil.leg.kinematics"]  # absolute
    assert "hil.service.runner" in edges["hil.service.run"]  # inside a function
    assert "firmware_sim.warmup" in edges["firmware_sim.main"]


def test_no_import_circle_in_hil_or_firmware_sim() -> None:
    found = circles(graph())
    assert found == [], "import circles: " + "; ".join(" ↔ ".join(c) for c in found)


def test_the_rig_never_imports_the_service() -> None:
    """firmware_sim stands below the service: it may use the leg model, the codec, the bus and the numba cache, never
    hil.service (or what imports it), at module level or deferred."""
    edges = graph()
    reach: dict[str, set[str]] = {}

    def reachable(v: str) -> set[str]:
        if v not in reach:
            reach[v] = set()
            for w in edges[v]:
                reach[v] |= {w} | reachable(w)
        return reach[v]

    for name in edges:
        if name.startswith("firmware_sim"):
            above = sorted(m for m in reachable(name) if m.startswith(("hil.service", "hil.warmup")))
            assert above == [], f"{name} imports {above}"
