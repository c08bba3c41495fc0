"""The package's shape: no import cycle between hebbvision's modules (the layers themselves are checked by
import-linter's contract in pyproject.toml, run as ``lint-imports`` by .ci/run), and small files: no
Python file of the checkout (package, tests, benchmarks, reproduce, docs) over MAX_LINES lines."""

from pathlib import Path

import grimp

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("hebbvision", "tests", "benchmarks", "reproduce", "docs")
MAX_LINES = 400
"""Files up to 400 lines: one that grows past it is split by what its parts do."""


def _cycles(graph) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.find_modules_directly_imported_by(v):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for module in sorted(graph.modules):
        if module not in index:
            visit(module)
    return out


def test_no_import_cycles():
    graph = grimp.build_graph("hebbvision", cache_dir=None)  # no .grimp_cache in the working directory
    assert _cycles(graph) == []


def test_a_cycle_is_found():
    """The detector itself: a two-module cycle in a toy graph."""
    graph = grimp.ImportGraph()
    for name in ("p", "p.a", "p.b", "p.c"):
        graph.add_module(name)
    graph.add_import(importer="p.a", imported="p.b")
    graph.add_import(importer="p.b", imported="p.a")
    graph.add_import(importer="p.c", imported="p.a")
    assert _cycles(graph) == [["p.a", "p.b"]]


def test_no_file_is_long():
    long = {
        str(p.relative_to(ROOT)): n
        for folder in FOLDERS
        for p in (ROOT / folder).rglob("*.py")
        if (n := len(p.read_text().splitlines())) > MAX_LINES
    }
    assert long == {}
