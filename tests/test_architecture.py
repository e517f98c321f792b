"""The floors of the code (docs/architecture.md): no import circle inside ``reconstruct/``, the simulator
independent of the estimator, and each floor importing only from its own floor or below.

Imports are read from the source with ``ast`` (every ``import`` statement, also those inside functions),
so the test needs no import to succeed and sees the lazy imports too. Imports under ``if TYPE_CHECKING:``
are annotations only and are not counted.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: floor of each sub-package of reconstruct/; a module may import from its own floor or a lower one.
#: features and output share a floor: either may use the other (the circle test keeps them apart).
FLOORS = {"geometry": 0, "engine": 1, "features": 2, "output": 2, "scan": 3}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _import_nodes(tree: ast.AST):
    """Every Import / ImportFrom node except those in an ``if TYPE_CHECKING:`` body."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _is_type_checking(node):
            stack.extend(node.orelse)
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def imports_of(path: Path, known: set[str]) -> set[str]:
    """The project modules ``path`` imports: ``from a.b import c`` counts as ``a.b.c`` when that is a
    module, else as ``a.b``; relative imports are resolved against the module's package."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in _import_nodes(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        else:
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[:len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base
                       for alias in node.names]
        out.update(t for t in targets if t.split(".")[0] in ("reconstruct", "calib", "turntable_sim"))
    return out


def project_graph() -> dict[str, set[str]]:
    paths = [p for pkg in ("reconstruct", "calib", "turntable_sim") for p in (ROOT / pkg).rglob("*.py")]
    known = {module_name(p) for p in paths}
    return {module_name(p): imports_of(p, known) for p in paths}


GRAPH = project_graph()


def floor_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "reconstruct" and len(parts) > 1 and parts[1] in FLOORS else None


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``graph`` (a list of modules, first == last) or None (depth-first search)."""
    state, path = {}, []

    def visit(node):
        state[node] = "open"
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == "open":
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        state[node] = "done"
        path.pop()
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_the_graph_is_read():
    # guards the other tests against a parser that silently finds nothing
    assert "reconstruct.engine.api" in GRAPH["reconstruct.engine"]
    assert "reconstruct.geometry.problem" in GRAPH["reconstruct.geometry.model"]      # a relative import
    assert "reconstruct.output.files" in GRAPH["calib.io"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_circle_inside_reconstruct():
    inside = {m: {t for t in ts if t.startswith("reconstruct")} for m, ts in GRAPH.items()
              if m.startswith("reconstruct")}
    cycle = find_cycle(inside)
    assert cycle is None, "import circle: " + " -> ".join(cycle or [])


def test_every_reconstruct_module_sits_on_a_floor():
    loose = [m for m in GRAPH if m.startswith("reconstruct.") and floor_of(m) is None]
    assert not loose, f"modules outside the floors {sorted(FLOORS)}: {loose}"


def test_simulator_imports_nothing_of_ours():
    bad = {m: sorted(t for t in ts if not t.startswith("turntable_sim"))
           for m, ts in GRAPH.items() if m.startswith("turntable_sim")}
    bad = {m: ts for m, ts in bad.items() if ts}
    assert not bad, f"turntable_sim must import neither reconstruct nor calib: {bad}"


@pytest.mark.parametrize("floor", sorted(FLOORS))
def test_floor_imports_only_its_floor_or_below(floor):
    bad = {m: sorted(t for t in ts if floor_of(t) and FLOORS[floor_of(t)] > FLOORS[floor])
           for m, ts in GRAPH.items() if floor_of(m) == floor}
    bad = {m: ts for m, ts in bad.items() if ts}
    assert not bad, f"{floor} (floor {FLOORS[floor]}) imports from a higher floor: {bad}"


def test_calib_uses_geometry_engine_features_and_output_only():
    bad = {m: sorted(t for t in ts if t.startswith("reconstruct") and floor_of(t) == "scan")
           for m, ts in GRAPH.items() if m.startswith("calib")}
    bad = {m: ts for m, ts in bad.items() if ts}
    assert not bad, f"calib must not import the scan driver: {bad}"
    assert not [m for ts in GRAPH.values() for m in ts if m == "reconstruct"], \
        "import from a floor, not from the bare reconstruct package"
