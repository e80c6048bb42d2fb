"""The package layering (README, "Layout"): pipelines → {planning, docking} → mapping, never upward;
planning/docking never import open3d, rerun, click or torch; inside pipelines/, the command line is
on top and the benchmark's definitions at the bottom; the method modules (`pipelines.methods`) sit
above the episode layer, which finds them through its registry, never by name; the Gymnasium
environment (env/) sits beside the methods, over the episode's step, and so does the false-positive
handling (evidence/), which the methods use; figures and recordings (viz/)
never import the evaluation. No module imports itself through others (no import
circle, counting imports inside functions too). And the size rules that keep modules
readable: no module over 400 lines, no function in pipelines/ over 80 lines."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "common": {"mapping", "planning", "docking", "pipelines", "numpy", "open3d", "rerun", "click", "torch"},
    "mapping": {"planning", "docking", "pipelines", "rerun", "click"},
    "planning": {"docking", "pipelines", "open3d", "rerun", "click", "torch"},
    "docking": {"planning", "pipelines", "open3d", "rerun", "click", "torch"},
}
#: Sub-packages of pipelines/ and the sibling sub-packages each must not import.
PIPELINES_FORBIDDEN = {
    "avdb": {"cli", "env", "episode", "evaluation", "mapbuild", "viz"},
    "episode": {"cli", "env", "evaluation", "mapbuild", "methods"},
    # the Gymnasium environment drives the episode's step; the methods (outside policies) use its observation
    "env": {"cli", "evaluation", "mapbuild", "methods", "viz"},
    "methods": {"cli", "evaluation", "mapbuild", "viz"},
    # the false-positive handling extends the paper's policy (methods.search_then_dock) for the methods
    # that use it; it knows nothing of commands, reports, builds or recordings
    "evidence": {"cli", "env", "evaluation", "mapbuild", "viz"},
    "evaluation": {"cli", "env", "mapbuild"},
    "mapbuild": {"cli", "env", "episode", "evaluation", "avdb"},
    "viz": {"cli", "env", "mapbuild", "evaluation"},
}
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 80


def _modules_imported(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _imports(path: Path) -> set[str]:
    return {name.split(".")[0] for name in _modules_imported(path)}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_upward_or_forbidden_imports(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"{package}/ has no modules"
    bad = {str(f.relative_to(ROOT)): sorted(_imports(f) & FORBIDDEN[package]) for f in files}
    bad = {k: v for k, v in bad.items() if v}
    assert not bad, f"forbidden imports: {bad}"


@pytest.mark.parametrize("sub", sorted(PIPELINES_FORBIDDEN))
def test_pipelines_sub_packages_keep_their_layer(sub):
    files = sorted((ROOT / "pipelines" / sub).rglob("*.py"))
    assert files, f"pipelines/{sub}/ has no modules"
    bad = {}
    for f in files:
        hits = sorted(m for m in _modules_imported(f) if m.startswith("pipelines.") and m.split(".")[1] in PIPELINES_FORBIDDEN[sub])
        if hits:
            bad[str(f.relative_to(ROOT))] = hits
    assert not bad, f"imports against the layering of pipelines/: {bad}"


def _project_modules() -> list[Path]:
    return sorted(p for pkg in ("common", "mapping", "planning", "docking", "pipelines", "data_manifests") for p in (ROOT / pkg).rglob("*.py"))


def test_no_module_is_too_long():
    long = {str(p.relative_to(ROOT)): n for p in _project_modules() if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not long, f"modules over {MAX_MODULE_LINES} lines (split them by job): {long}"


def test_no_function_in_pipelines_is_too_long():
    long = {}
    for p in sorted((ROOT / "pipelines").rglob("*.py")):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES:
                long[f"{p.relative_to(ROOT)}:{node.name}"] = node.end_lineno - node.lineno + 1
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines: {long}"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _type_checking_only(tree: ast.AST) -> set[int]:
    """ids of the nodes under ``if TYPE_CHECKING:`` (imports for annotations, never run)."""
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            skip |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return skip


def _import_graph() -> dict[str, set[str]]:
    """Project module → the project modules it imports when run (anywhere in it, ``if
    TYPE_CHECKING:`` blocks aside; ``from P import m`` of a module ``m`` counts as importing ``P.m``)."""
    paths = {_module_name(p): p for p in _project_modules()}
    graph: dict[str, set[str]] = {}
    for name, path in paths.items():
        out = set()
        tree = ast.parse(path.read_text(), filename=str(path))
        skip = _type_checking_only(tree)
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            out |= {m for m in targets if m in paths and m != name}
        graph[name] = out
    return graph


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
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


def test_no_import_circles():
    circles = _circles(_import_graph())
    assert not circles, f"modules that import themselves through others: {circles}"


def test_circle_detection_finds_a_planted_circle():
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
