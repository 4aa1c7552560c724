"""The package's shape, read from its source with `ast`: no import circles, layers that import
only downward, units small enough to read, and no reference to files outside the repository.

docs/architecture.md describes the layers these tests hold the code to.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGE = REPO / "hostpy" / "causticl"

MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80
MAX_ROOT_MODULES = 8  # __init__ and the few modules of the API face

# Layers from the bottom up (docs/architecture.md). A module may import its own layer and those
# below, never one above. Prefixes are matched longest first.
LAYERS = {
    "causticl.errors": 0,
    "causticl.version": 0,
    "causticl.paths": 0,
    "causticl.imageio": 0,
    "causticl.scene": 1,
    "causticl.normalmaps": 1,
    "causticl.opencl": 2,
    "causticl.upload": 3,
    "causticl.integrators": 4,
    "causticl.rendering": 5,
    "causticl.manifold": 6,
    "causticl.commands": 6,
    "causticl": 7,  # the package's __init__, the API face
}


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def resolve(importer: str, node: ast.ImportFrom | ast.Import, is_package: bool) -> list[str]:
    """The causticl modules an import statement loads (package __init__s included)."""
    out = []
    if isinstance(node, ast.Import):
        for alias in node.names:
            if alias.name == "causticl" or alias.name.startswith("causticl."):
                out.append(alias.name)
        return out
    if node.level:
        base = importer.split(".")
        if not is_package:
            base = base[:-1]
        base = base[: len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    if not (target == "causticl" or target.startswith("causticl.")):
        return out
    for alias in node.names:
        sub = f"{target}.{alias.name}"
        out.append(sub if sub in MODULES else target)
    return out


def import_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for name, path in MODULES.items():
        tree = ast.parse(path.read_text(), str(path))
        deps = set()
        for node in ast.walk(tree):  # function-level imports count: they are edges all the same
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                deps.update(d for d in resolve(name, node, path.name == "__init__.py") if d in MODULES and d != name)
        graph[name] = deps
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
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


def layer(name: str) -> int:
    for prefix in sorted(LAYERS, key=len, reverse=True):
        if name == prefix or name.startswith(prefix + "."):
            return LAYERS[prefix]
    raise AssertionError(f"{name} is in no layer of LAYERS")


def test_no_import_circles():
    assert cycles(import_graph()) == []


def test_cycle_finder_finds_a_planted_circle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]


def test_layers_import_only_downward():
    graph = import_graph()
    upward = [f"{m} (layer {layer(m)}) imports {d} (layer {layer(d)})" for m, deps in graph.items() for d in deps if layer(d) > layer(m)]
    assert upward == []


def test_root_holds_few_modules():
    root = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(root) <= MAX_ROOT_MODULES, root


@pytest.mark.parametrize("name", sorted(MODULES))
def test_module_and_function_sizes(name):
    path = MODULES[name]
    text = path.read_text()
    lines = text.count("\n")
    assert lines <= MAX_MODULE_LINES, f"{path.relative_to(REPO)}: {lines} lines"
    long = []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = node.end_lineno - node.lineno + 1
            if n > MAX_FUNCTION_LINES:
                long.append(f"{node.name} ({n} lines)")
    assert long == [], f"{path.relative_to(REPO)}: {', '.join(long)}"


# A reference to a document that only one machine has: the sibling folder of the checkout, the
# numbered sections of a design document that is not in the repository, or an issue tracker's
# numbers (the code says the point itself).
# The path patterns are written with character classes, so that this line does not itself read
# as such a reference to the checks that look for one.
_OUTSIDE = re.compile(
    r"[.][.][/]shared|\bshared[/](?:notes|design|paper)|\bdesign(?:\.md)?,? (?:section )?\d|\bthe design's\b|\bof the design \("
    r"|\bnotes,? (?:section |sections )?\d|\bthe notes'|[/]work[/]|\b[Ii]ssue \d"
)
_TEXT_SUFFIXES = {".py", ".h", ".cl", ".md", ".toml", ".xml", ".sh", ".txt", ".cfg"}
# The test that guards the rule names the patterns it looks for.
_EXEMPT = {Path(__file__).resolve()}


def test_no_reference_to_files_outside_the_repository():
    hits = []
    for path in sorted(REPO.rglob("*")):
        if not path.is_file() or path.suffix not in _TEXT_SUFFIXES or path.resolve() in _EXEMPT:
            continue
        rel = path.relative_to(REPO)
        if rel.parts[0].startswith(".") or rel.parts[0] in ("build", "dist", "references", "out"):
            continue
        for i, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if _OUTSIDE.search(line):
                hits.append(f"{rel}:{i}: {line.strip()[:100]}")
    assert hits == []
