"""The import structure of the package: no cycle between modules, and every import goes down the layers of
``docs/architecture.md``.

Read statically (``ast``, nothing is imported): every ``import`` and ``from ... import`` anywhere in a module,
function-level ones included, except those under ``if TYPE_CHECKING:`` (never run).
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
#: source folder -> the module prefix it installs as (setup.py)
SOURCES = {"v2g": "v2g", "adapters": "v2g.adapters", "reference_pipelines": "v2g.reference_pipelines"}
PIPELINE = "v2g.reference_pipelines"

#: What each unit may import besides itself. A unit is the core (``v2g`` without the two mapped folders), the
#: adapters, or a top-level module or package of the reference pipeline. Keep in step with docs/architecture.md.
ALLOWED: dict[str, set[str]] = {
    "core": set(),
    "adapters": {"core"},
    "pipeline": {"core"},  # v2g.reference_pipelines/__init__.py
    "config": {"core"},
    "files": {"core"},
    "viz": {"core", "files"},
    "render": {"core"},
    "data": {"core"},
    "restorers": {"core", "data"},
    "gs": {"core", "config", "files", "render"},
    "g2v": {"core", "data", "restorers"},
    "loop": {"core", "config", "data", "files", "gs", "render", "restorers", "viz"},
    "demo_scene": {"core", "data", "loop"},
    "session": {"core", "data", "demo_scene", "g2v", "render", "restorers"},
    "runs": {"core", "config", "gs", "session"},
    "evaluate": {"core", "data", "files", "gs", "loop", "restorers", "runs", "session", "viz"},
    "bench": {
        "core",
        "config",
        "data",
        "evaluate",
        "files",
        "gs",
        "loop",
        "restorers",
        "runs",
        "session",
        "viz",
    },
}
ALLOWED["cli"] = set(ALLOWED) - {"adapters", "pipeline"}  # the leaf: every layer of the pipeline


def _modules() -> dict[str, tuple[Path, bool]]:
    """``{module name: (file, is_package)}`` of every source module."""
    out = {}
    for folder, prefix in SOURCES.items():
        for f in sorted((REPO / folder).rglob("*.py")):
            parts = list(f.relative_to(REPO / folder).with_suffix("").parts)
            is_pkg = parts[-1] == "__init__"
            parts = parts[:-1] if is_pkg else parts
            out[".".join([prefix, *parts])] = (f, is_pkg)
    return out


def _runtime_imports(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    found: list[ast.Import | ast.ImportFrom] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            found.append(node)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def _known(name: str, modules: dict[str, tuple[Path, bool]]) -> str | None:
    """The longest prefix of ``name`` that is a source module (None for third-party modules)."""
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def import_graph() -> dict[str, set[str]]:
    """``{module: modules of the package it imports}``."""
    modules = _modules()
    graph: dict[str, set[str]] = {}
    for mod, (path, is_pkg) in modules.items():
        targets: set[str] = set()
        for node in _runtime_imports(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                base = mod if is_pkg else mod.rpartition(".")[0]
                for _ in range(max(node.level - 1, 0)):
                    base = base.rpartition(".")[0]
                target = (
                    (base + ("." + node.module if node.module else "")) if node.level else str(node.module)
                )
                # ``from pkg import sub`` imports the submodule ``pkg.sub`` when there is one
                names = [
                    f"{target}.{a.name}" if f"{target}.{a.name}" in modules else target for a in node.names
                ]
            targets |= {k for n in names if (k := _known(n, modules)) is not None and k != mod}
        graph[mod] = targets
    return graph


def unit(module: str) -> str:
    if module == PIPELINE:
        return "pipeline"
    if module.startswith(PIPELINE + "."):
        return module[len(PIPELINE) + 1 :].split(".")[0]
    if module == "v2g.adapters" or module.startswith("v2g.adapters."):
        return "adapters"
    return "core"


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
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
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_graph_sees_known_imports() -> None:
    """The reader finds relative, absolute, function-level and ``from pkg import submodule`` imports."""
    g = import_graph()
    assert (
        "v2g.reference_pipelines.gs.gaussians" in g["v2g.reference_pipelines.gs.trainer"]
    )  # from .gaussians
    assert "v2g.reference_pipelines.config" in g["v2g.reference_pipelines.gs.trainer"]  # from ..config
    assert "v2g.reference_pipelines.loop.corefine" in g["v2g.reference_pipelines.cli.train"]  # in a function
    assert "v2g.errors" in g["v2g.reference_pipelines.session"]  # absolute
    assert "v2g.reference_pipelines.cli.train" in g["v2g.reference_pipelines.cli"]


def test_cycle_finder_on_a_known_graph() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"e"}}
    assert cycles(graph) == [["a", "b", "c"]]


def test_the_allowed_layers_are_acyclic() -> None:
    assert cycles(ALLOWED) == []


def test_no_import_cycle() -> None:
    found = cycles(import_graph())
    assert found == [], f"import cycles (break them; see docs/architecture.md): {found}"


def test_imports_go_down_the_layers() -> None:
    graph = import_graph()
    units = {unit(m) for m in graph}
    assert units <= set(ALLOWED), f"units without a layer in ALLOWED: {sorted(units - set(ALLOWED))}"
    wrong = sorted(
        f"{m} imports {t} ({unit(m)} may import only {sorted(ALLOWED[unit(m)])})"
        for m, targets in graph.items()
        for t in targets
        if unit(t) != unit(m) and unit(t) not in ALLOWED[unit(m)]
    )
    assert wrong == [], "\n".join(wrong)


def test_nothing_imports_the_cli() -> None:
    graph = import_graph()
    users = sorted(
        m for m, targets in graph.items() if unit(m) != "cli" and any(unit(t) == "cli" for t in targets)
    )
    assert users == [], f"the CLI is a leaf; move what these need into session.py or runs.py: {users}"
