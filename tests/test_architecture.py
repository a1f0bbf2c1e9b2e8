"""The import graph of the vdusd package: no cycle, and nothing points back up the layers.

Every module under vdusd/ is parsed with ``ast``; every ``import`` and ``from ... import``
statement counts, wherever it is (module level, inside functions, methods, ``if`` or ``try``
blocks), relative ones (``from . import x``, ``from ..eval import query``) resolved against the
module's package. An import names the most specific vdusd module it loads: ``from vdusd.eval
import query`` is an edge to ``vdusd.eval.query`` (a module), ``from vdusd.eval import
Evaluator`` an edge to the package ``vdusd.eval`` (its ``__init__``), and ``import a.b.c`` an
edge to ``a.b.c``. The layers (docs: README "Layout"):

    schema, camera      the bottom: what a view space is, image formation through P
    eval                queries, blending, bake
    authoring, preview  pipelines that write view spaces; seeing them
    demo                demo data
    commands, cli       the console on top

Asserted: the graph has no cycle; vdusd.schema, vdusd.camera and vdusd.eval import nothing from
vdusd.authoring, vdusd.preview, vdusd.demo or vdusd.commands (nor vdusd.cli); no module outside
vdusd.commands and vdusd/cli.py imports vdusd.commands or vdusd.cli; no module imports a
layer above its own (LEVELS); library code never calls print. Failures list every
offending import as ``module (file:line) -> module``.
"""

from __future__ import annotations

import ast
import textwrap
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "vdusd"

LOWER = ("vdusd.schema", "vdusd.camera", "vdusd.eval")
UPPER = ("vdusd.authoring", "vdusd.preview", "vdusd.demo", "vdusd.commands", "vdusd.cli")
CONSOLE = ("vdusd.commands", "vdusd.cli")
#: Every layer's height, bottom up: the package's own top-level modules (errors, atomic,
#: stage_io, progress, layer_metadata, mesh_topology, _plugin) sit below everything.
LEVELS = {"schema": 1, "camera": 1, "eval": 2, "authoring": 3, "preview": 3, "demo": 4,
          "commands": 5, "cli": 6}


@dataclass(frozen=True)
class Edge:
    """`source` imports `target` at `file`:`line` (both dotted module names)."""

    source: str
    target: str
    file: str
    line: int

    def __str__(self) -> str:
        return f"{self.source} ({self.file}:{self.line}) -> {self.target}"


def module_names(root: Path, package: str = PACKAGE) -> dict[str, Path]:
    """Dotted name -> file of every module of `package` found under `root` (packages by their
    __init__.py)."""
    out: dict[str, Path] = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _in(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def import_edges(root: Path, package: str = PACKAGE) -> list[Edge]:
    """Every import between modules of `package` under `root`, function-local ones included."""
    modules = module_names(root, package)
    edges: list[Edge] = []
    for name, path in modules.items():
        is_pkg = path.name == "__init__.py"
        here = name if is_pkg else name.rpartition(".")[0]  # the package relative imports use
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        rel = str(path.relative_to(root))
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base_parts = here.split(".")
                    if node.level - 1 > len(base_parts) - 1:
                        raise AssertionError(f"{rel}:{node.lineno}: relative import beyond the "
                                             "top-level package")
                    base = ".".join(base_parts[:len(base_parts) - (node.level - 1)])
                    base = f"{base}.{node.module}" if node.module else base
                else:
                    base = node.module or ""
                for a in node.names:
                    sub = f"{base}.{a.name}"
                    targets.append(sub if sub in modules else base)
            for t in targets:
                # the most specific module of the package the dotted name loads
                while t and t not in modules:
                    t = t.rpartition(".")[0]
                if t and t != name:
                    edges.append(Edge(name, t, rel, node.lineno))
    return list(dict.fromkeys(edges))  # one edge per (source, target, line)


def components(edges: list[Edge]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm), each
    sorted: every module of one can reach every other, so each is one tangle of cycles."""
    return _tarjan(_graph(edges))


def _graph(edges: list[Edge]) -> dict[str, dict[str, Edge]]:
    graph: dict[str, dict[str, Edge]] = {}
    for e in edges:
        graph.setdefault(e.source, {}).setdefault(e.target, e)
        graph.setdefault(e.target, {})
    return graph


def _tarjan(graph: dict[str, dict[str, Edge]]) -> list[list[str]]:
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0

    def connect(v: str) -> None:  # recursion depth is bounded by the number of modules
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                connect(w)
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
            connect(v)
    return found


def cycles(edges: list[Edge]) -> list[list[Edge]]:
    """One shortest cycle (its edges, in order) through the first module of every strongly
    connected component, so each tangle is reported once."""
    graph = _graph(edges)
    out = []
    for comp in _tarjan(graph):
        members = set(comp)
        start = comp[0]
        # breadth-first search inside the component for the shortest way back to `start`
        prev: dict[str, Edge] = {}
        frontier = [start]
        found = None
        while frontier and found is None:
            nxt = []
            for v in frontier:
                for w, e in sorted(graph[v].items()):
                    if w not in members:
                        continue
                    if w == start:
                        found = e
                        break
                    if w not in prev:
                        prev[w] = e
                        nxt.append(w)
                if found is not None:
                    break
            frontier = nxt
        assert found is not None
        path = [found]
        while path[0].source != start:
            path.insert(0, prev[path[0].source])
        out.append(path)
    return out


def layer_violations(edges: list[Edge]) -> list[Edge]:
    """Imports from the lower layers (schema, camera, eval) into the upper ones."""
    return [e for e in edges if _in(e.source, LOWER) and _in(e.target, UPPER)]


def _level(name: str) -> int:
    parts = name.split(".")
    return LEVELS.get(parts[1], 0) if len(parts) > 1 else 0


def upward_imports(edges: list[Edge]) -> list[Edge]:
    """Imports of a module in a higher layer than the importer's (LEVELS)."""
    return [e for e in edges if _level(e.target) > _level(e.source)]


def console_violations(edges: list[Edge]) -> list[Edge]:
    """Imports of the console (commands, cli) from anywhere else."""
    return [e for e in edges if _in(e.target, CONSOLE) and not _in(e.source, CONSOLE)]


def _report(title: str, lines: list[str]) -> str:
    return f"{title} ({len(lines)}):\n  " + "\n  ".join(lines)


# ------------------------------------------------------------------------------ the package


EDGES = import_edges(REPO)


def test_every_module_is_parsed() -> None:
    modules = module_names(REPO)
    files = sorted((REPO / PACKAGE).rglob("*.py"))
    assert len(modules) == len(files) and set(modules.values()) == set(files)
    assert {"vdusd.eval.query", "vdusd.schema", "vdusd.cli"} <= set(modules)


def test_import_graph_has_no_cycle() -> None:
    found = cycles(EDGES)
    lines = []
    for cycle, comp in zip(found, components(EDGES), strict=True):
        lines.append("cycle: " + " -> ".join(
            [cycle[0].source] + [f"{e.target} [{e.file}:{e.line}]" for e in cycle]))
        members = set(comp)
        lines += [f"    {e}" for e in EDGES if e.source in members and e.target in members]
    assert not found, _report("import cycles, each with every import inside its tangle", lines)


def test_schema_camera_eval_import_nothing_above_them() -> None:
    bad = layer_violations(EDGES)
    assert not bad, _report("imports from schema/camera/eval into authoring, preview, demo, "
                            "commands or cli", [str(e) for e in bad])


def test_nothing_imports_a_layer_above_its_own() -> None:
    bad = upward_imports(EDGES)
    assert not bad, _report("imports of a higher layer", [str(e) for e in bad])


def _script_main(tree: ast.Module) -> ast.FunctionDef | None:
    """The ``main`` function of a module run as ``python -m`` (it has an
    ``if __name__ == "__main__":`` block): a console tool of its own, allowed to print."""
    guarded = any(isinstance(n, ast.If) and isinstance(n.test, ast.Compare)
                  and isinstance(n.test.left, ast.Name) and n.test.left.id == "__name__"
                  for n in tree.body)
    mains = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "main"]
    return mains[0] if guarded and mains else None


def test_library_code_never_prints() -> None:
    bad = []
    for name, path in module_names(REPO).items():
        if _in(name, CONSOLE):
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        allowed = _script_main(tree)
        skip = set(ast.walk(allowed)) if allowed is not None else set()
        bad += [f"{path.relative_to(REPO)}:{node.lineno}: print(" for node in ast.walk(tree)
                if node not in skip and isinstance(node, ast.Call)
                and isinstance(node.func, ast.Name) and node.func.id == "print"]
    assert not bad, _report("print( in library code", bad)


def test_only_the_console_imports_the_console() -> None:
    bad = console_violations(EDGES)
    assert not bad, _report("imports of vdusd.commands / vdusd.cli from outside them",
                            [str(e) for e in bad])


# ------------------------------------------------------------------- the checker itself


def _package(tmp: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp / "vdusd" / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(textwrap.dedent(text), encoding="utf-8")
    return tmp


def test_checker_sees_local_relative_and_package_imports(tmp_path: Path) -> None:
    root = _package(tmp_path, {
        "__init__.py": "from vdusd.errors import VdError\n",
        "errors.py": "",
        "cli.py": "",
        "eval/__init__.py": "from vdusd.eval.blend import Evaluator\n",
        "eval/blend.py": "import numpy as np\n",
        "eval/query.py": (
            "from . import blend\n"
            "from .blend import Evaluator\n"
            "def f():\n"
            "    from vdusd.authoring import layers\n"
            "    return layers\n"),
        "authoring/__init__.py": "",
        "authoring/layers.py": (
            "import vdusd.eval.query\n"
            "class A:\n"
            "    def m(self):\n"
            "        if True:\n"
            "            from ..commands.console import warn\n"),
        "commands/__init__.py": "",
        "commands/console.py": "from vdusd import cli\n",
    })
    got = {(e.source, e.target, e.line) for e in import_edges(root)}
    assert got == {
        ("vdusd", "vdusd.errors", 1),
        ("vdusd.eval", "vdusd.eval.blend", 1),
        ("vdusd.eval.query", "vdusd.eval.blend", 1),
        ("vdusd.eval.query", "vdusd.eval.blend", 2),
        ("vdusd.eval.query", "vdusd.authoring.layers", 4),
        ("vdusd.authoring.layers", "vdusd.eval.query", 1),
        ("vdusd.authoring.layers", "vdusd.commands.console", 5),
        ("vdusd.commands.console", "vdusd.cli", 1),
    }
    edges = import_edges(root)
    [cycle] = cycles(edges)
    assert components(edges) == [["vdusd.authoring.layers", "vdusd.eval.query"]]
    assert {(e.source, e.target) for e in cycle} == {
        ("vdusd.authoring.layers", "vdusd.eval.query"),
        ("vdusd.eval.query", "vdusd.authoring.layers")}
    assert [str(e) for e in layer_violations(edges)] == [
        "vdusd.eval.query (vdusd/eval/query.py:4) -> vdusd.authoring.layers"]
    assert [(e.source, e.target) for e in console_violations(edges)] == [
        ("vdusd.authoring.layers", "vdusd.commands.console")]


def test_checker_finds_no_cycle_in_a_layered_package(tmp_path: Path) -> None:
    root = _package(tmp_path, {
        "__init__.py": "",
        "schema/__init__.py": "",
        "schema/tokens.py": "",
        "eval/__init__.py": "from vdusd.schema import tokens\n",
        "eval/query.py": "def f():\n    from vdusd.schema.tokens import X\n",
        "commands/__init__.py": "",
        "commands/bake.py": "from vdusd.eval import query\n",
        "cli.py": "from vdusd.commands import bake\n",
    })
    edges = import_edges(root)
    assert len(edges) == 4
    assert cycles(edges) == [] and components(edges) == [] and layer_violations(edges) == []
    assert console_violations(edges) == []
