"""The package's layering, read from the source: who may import whom, and no cycles.

Every import statement counts, including those inside functions (a lazy import is still
a dependency). The rules are the table of docs/README's "Layout" section.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: Import-name prefix → folder of the repository.
FOLDERS = {
    "platoon.protocol": "protocol",
    "platoon.world": "world",
    "platoon.agents": "agents",
    "platoon.tools": "tools",
    "platoon": "src/platoon",
}


def _module_name(path: Path) -> str:
    prefix, folder = next((p, f) for p, f in FOLDERS.items() if path.is_relative_to(ROOT / f))
    rel = path.relative_to(ROOT / folder)
    rest = [*rel.parts[:-1], rel.stem] if rel.stem != "__init__" else list(rel.parts[:-1])
    return ".".join([prefix, *rest])


def _modules() -> dict[str, Path]:
    out = {}
    for folder in FOLDERS.values():
        for path in (ROOT / folder).rglob("*.py"):
            out[_module_name(path)] = path
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The module of ours that importing ``name`` loads (a name in a package: the package)."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            if name.startswith("platoon") and (mod := _resolve(name)) is not None:
                found.add(mod)
    return found


GRAPH = {mod: _imports(path) - {mod} for mod, path in MODULES.items()}


def _layer(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else "platoon"


def test_the_modules_were_found() -> None:
    # A rule that checks no module checks nothing.
    for layer in ("protocol", "world", "agents", "tools"):
        assert sum(_layer(m) == layer for m in MODULES) >= 5, layer


def test_protocol_imports_only_protocol() -> None:
    bad = {
        (m, d)
        for m, deps in GRAPH.items()
        if _layer(m) == "protocol"
        for d in deps
        if _layer(d) != "protocol" and d != "platoon"
    }
    assert not bad


def test_world_and_agents_never_import_each_other_or_tools() -> None:
    allowed = {"world": {"world", "protocol"}, "agents": {"agents", "protocol"}}
    bad = {
        (m, d)
        for m, deps in GRAPH.items()
        if _layer(m) in allowed
        for d in deps
        if _layer(d) not in allowed[_layer(m)] and d != "platoon"
    }
    assert not bad


def test_no_module_imports_the_cli_or_a_command() -> None:
    bad = {
        (m, d)
        for m, deps in GRAPH.items()
        for d in deps
        if (d == "platoon.tools.cli" or d.startswith("platoon.tools.commands."))
        and not m.startswith("platoon.tools.commands.")
        and not (m == "platoon.tools.cli")
    }
    assert not bad
    # Commands may share the options module, and nothing else of each other.
    cross = {
        (m, d)
        for m, deps in GRAPH.items()
        if m.startswith("platoon.tools.commands.")
        for d in deps
        if d.startswith("platoon.tools.commands.") and d != "platoon.tools.commands.options"
    }
    assert not cross


def test_no_import_cycle() -> None:
    # Tarjan's strongly connected components; any component of two or more is a cycle.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(GRAPH[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    assert not cycles, cycles


def test_the_verdict_layer_builds_the_summary_and_nothing_below_imports_upward() -> None:
    # The summary and the true errors belong to the verdict (docs/verdicts.md): the log
    # tools and the launcher take them from there, not from the runner or the report.
    upward = (
        "platoon.tools.inprocess",
        "platoon.tools.runner",
        "platoon.tools.report",
        "platoon.tools.api",
    )
    below = ("platoon.tools.log.", "platoon.tools.launch.", "platoon.tools.verdict.")
    bad = {
        (m, d)
        for m, deps in GRAPH.items()
        if m.startswith(below)
        for d in deps
        if d.startswith(upward)
    }
    assert not bad
    verdict_deps = {
        d for m, deps in GRAPH.items() if m.startswith("platoon.tools.verdict.") for d in deps
    }
    assert {d for d in verdict_deps if _layer(d) == "tools"} <= {
        m for m in MODULES if m.startswith("platoon.tools.verdict")
    }
