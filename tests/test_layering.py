"""Layering rules checked on the source (see docs/architecture.md): library code never imports the CLI, and the
package's import graph has no cycles, counting the imports inside functions that would otherwise hide them."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "pointglip_data"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    """ids of the import nodes inside `if TYPE_CHECKING:` blocks (annotations only, never executed)."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            name = test.id if isinstance(test, ast.Name) else test.attr if isinstance(test, ast.Attribute) else ""
            if name == "TYPE_CHECKING":
                skip.update(id(n) for child in node.body for n in ast.walk(child))
    return skip


@functools.cache
def import_graph() -> dict[str, set[str]]:
    """Module -> the package modules it imports anywhere in its body (top level or inside functions)."""
    files = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        skip = _type_checking_nodes(tree)
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        deps: set[str] = set()
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(anchor + ([base] if base else []))
                # `from pkg import submodule` depends on the submodule; `from pkg import name` on pkg.
                subs = {f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in files}
                deps |= subs or ({base} if base in files else set())
            elif isinstance(node, ast.Import):
                deps |= {a.name for a in node.names if a.name in files}
        graph[name] = deps - {name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_library_code_never_imports_the_cli():
    graph = import_graph()
    offenders = sorted(
        f"{mod} imports {dep}"
        for mod, deps in graph.items()
        if not (mod == "pointglip_data.cli" or mod.startswith("pointglip_data.cli."))
        and mod != "pointglip_data.__main__"
        for dep in deps
        if dep == "pointglip_data.cli" or dep.startswith("pointglip_data.cli.")
    )
    assert not offenders, "library modules import the CLI (move the logic into the library):\n" + "\n".join(offenders)


# Cycles reported to their stage's owner and not yet broken. Each entry must still be a cycle (the test below fails
# once it is gone, so the list cannot go stale); add nothing here: break the cycle instead.
KNOWN_CYCLES: list[list[str]] = []  # none today; an entry must name why it cannot be broken yet


def test_the_package_has_no_import_cycles():
    found = cycles(import_graph())
    new = [c for c in found if c not in KNOWN_CYCLES]
    assert not new, "import cycles (use a leaf module for the shared records):\n" + "\n".join(map(str, new))
    gone = [c for c in KNOWN_CYCLES if c not in found]
    assert not gone, f"no longer a cycle, remove it from KNOWN_CYCLES: {gone}"


def test_the_checks_see_a_planted_violation():
    # The graph and the cycle search on a known graph, so a broken parser cannot pass the checks above vacuously.
    graph = import_graph()
    assert "pointglip_data.cli.detector" in graph["pointglip_data.cli.main"] or any(
        "pointglip_data.cli" in d for d in graph["pointglip_data.__main__"]
    )
    assert "pointglip_data.detector.records" in graph["pointglip_data.detector.depthgeom"]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
