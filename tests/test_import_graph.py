"""The import graph of hil/ and firmware_sim/, drawn from the source (ast, nothing imported): no circle anywhere.

Every import counts, at module level or inside a function (a deferred import is still a dependency: the rig's
process start-up imported the service through one). A circle means neither module can be read, tested or moved
without the other; issue 23 found two (firmware_sim/main.py → hil/warmup.py → hil/service/closed_loop.py →
firmware_sim/main.py, and hil/leg/feasibility.py ↔ hil/leg/kinematics.py).

The floors (README "What is where"), lowest first: the model and its parts (hil.leg, hil.energy, hil.codec,
hil.eiknn, ..., hil.cli's UsageError), the simulated rig (firmware_sim), the pure control cycle (hil.cycle), the
service shell (hil.service), the in-process tools (hil.sim), the benches, identification and viewer (hil.bench,
hil.identify, hil.view). A module imports its own floor and those below, never one above.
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
    assert "hil.service.config" in edges["hil.cycle.controller"]  # under TYPE_CHECKING: still drawn


def test_no_import_circle_in_hil_or_firmware_sim() -> None:
    found = circles(graph())
    assert found == [], "import circles: " + "; ".join(" ↔ ".join(c) for c in found)


def test_the_rig_never_imports_the_service() -> None:
    """firmware_sim stands below the service: it may use the leg model, the codec, the bus and the numba cache, never
    hil.cycle, hil.service or hil.sim (or what imports them), at module level or deferred."""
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
            above = sorted(m for m in reachable(name) if m.startswith(("hil.cycle", "hil.service", "hil.sim")))
            assert above == [], f"{name} imports {above}"


# lowest first; a module belongs to the floor of its longest matching prefix, hil's others to the floor 0
FLOORS: tuple[tuple[str, ...], ...] = (
    ("hil",),
    ("firmware_sim",),
    ("hil.cycle",),
    ("hil.service",),
    ("hil.sim",),
    ("hil.bench", "hil.identify", "hil.view"),
)
# The cycle names two of the service's types in its signatures (the configuration it is built from, the energy
# comparison job the service hands it), under TYPE_CHECKING only: nothing of the shell is imported at run time.
# Each such edge is listed here; a new one, or one of these imported at run time, fails.
TYPE_ONLY_UP = {
    ("hil.cycle.controller", "hil.service.config"),
    ("hil.cycle.controller", "hil.service.path_energy"),
    ("hil.cycle.trajectory_source", "hil.service.config"),
}


def floor(name: str) -> int:
    best, level = "", 0
    for i, prefixes in enumerate(FLOORS):
        for prefix in prefixes:
            if (name == prefix or name.startswith(prefix + ".")) and len(prefix) > len(best):
                best, level = prefix, i
    return level


def upward(edges: dict[str, set[str]]) -> list[str]:
    """Every import from a lower floor to a higher one, as 'a (floor) -> b (floor)'."""
    return sorted(f"{a} ({floor(a)}) -> {b} ({floor(b)})" for a, targets in edges.items() for b in targets
                  if floor(b) > floor(a))  # fmt: skip


def type_only(path: Path) -> set[str]:
    """The modules imported under ``if TYPE_CHECKING:`` in a file (absolute imports: the package uses no others)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            for inner in node.body:
                if isinstance(inner, ast.ImportFrom) and inner.module:
                    found.add(inner.module)
    return found


def test_the_floor_checker_finds_an_upward_import() -> None:
    assert floor("hil.leg.params") == 0 and floor("firmware_sim.main") == 1 and floor("hil.cycle.servo") == 2
    assert floor("hil.service.control.core") == 3 and floor("hil.sim.demo") == 4 and floor("hil.view.cli") == 5
    assert upward({"hil.cycle.servo": {"hil.service.runner"}, "hil.sim.demo": {"hil.cycle.servo"}}) == [
        "hil.cycle.servo (2) -> hil.service.runner (3)"]  # fmt: skip
    assert upward({"firmware_sim.main": {"hil.sim.demo", "hil.leg.params"}}) == [
        "firmware_sim.main (1) -> hil.sim.demo (4)"]  # fmt: skip


def test_no_import_from_a_lower_floor_to_a_higher_one() -> None:
    edges = graph()
    known = modules()
    for a, b in TYPE_ONLY_UP:
        assert b in type_only(known[a]), f"{a} imports {b} at run time: the cycle must not need the shell"
        edges[a] = edges[a] - {b}
    found = upward(edges)
    assert found == [], "upward imports (floors in tests/test_import_graph.py): " + "; ".join(found)


def unresolved(path: Path, known: dict[str, Path]) -> list[str]:
    """The imports of ours in a file that name no module (a module moved and an import left behind: after a merge
    of a branch written before the move, say); relative imports are the package's own and resolve by construction."""
    missing = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            names = [node.module]
        else:
            continue
        missing += [f"{path.relative_to(ROOT)}:{node.lineno} {n}" for n in names
                    if n.split(".")[0] in PACKAGES and n not in known]  # fmt: skip
    return missing


def test_every_import_of_ours_names_a_module() -> None:
    known = modules()
    files = [*known.values(), *sorted((ROOT / "tests").rglob("*.py")), *sorted((ROOT / "ops").glob("*.py"))]
    found = [line for path in files for line in unresolved(path, known)]
    assert found == [], "imports of no module: " + "; ".join(found)
