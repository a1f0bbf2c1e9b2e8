"""The package's layering, read from the source with ast (function-local imports included):
library code never prints and never imports the CLI, nothing imports a layer above its own, and
the import graph has no cycle."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO

PACKAGE = REPO / "vdusd"

#: Layers, bottom up (docs: DESIGN.md "Layout"): schema and camera at the bottom, eval above
#: them, authoring and preview above eval, the demo above those, commands on top, then the
#: console script. The package's own top-level modules (errors, atomic, stage_io, progress,
#: _plugin) sit below everything.
LEVELS = {"schema": 1, "camera": 1, "eval": 2, "authoring": 3, "preview": 3, "demo": 4,
          "commands": 5, "cli": 6}


def _modules() -> dict[str, tuple[Path, ast.Module]]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        name = ".".join(path.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
        out[name] = (path, ast.parse(path.read_text(encoding="utf-8"), filename=str(path)))
    return out


MODULES = _modules()


def _imports(tree: ast.Module) -> list[tuple[int, str]]:
    """(line, vdusd module) of every import in `tree`, at any depth; ``from vdusd.x import y``
    counts as vdusd.x.y when that is a module, else vdusd.x."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
                and node.module.split(".")[0] == "vdusd":
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                found.append((node.lineno, sub if sub in MODULES else node.module))
        elif isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "vdusd"]
    return found


def _is_console(name: str) -> bool:
    return name == "vdusd.cli" or name.startswith("vdusd.commands")


def _script_main(tree: ast.Module) -> ast.FunctionDef | None:
    """The ``main`` function of a module run as ``python -m`` (it has an
    ``if __name__ == "__main__":`` block): a console tool of its own, allowed to print."""
    guarded = any(isinstance(n, ast.If) and isinstance(n.test, ast.Compare)
                  and isinstance(n.test.left, ast.Name) and n.test.left.id == "__name__"
                  for n in tree.body)
    mains = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "main"]
    return mains[0] if guarded and mains else None


def test_the_scan_sees_every_module_and_its_local_imports() -> None:
    assert {"vdusd.cli", "vdusd.commands.pose", "vdusd.eval.bake",
            "vdusd.authoring.deform.pairs"} <= set(MODULES)
    # function-local imports are found (the commands import their library inside run())
    _, tree = MODULES["vdusd.commands.pose"]
    local = [m for line, m in _imports(tree)
             if line > next(n.lineno for n in tree.body if isinstance(n, ast.FunctionDef)
                            and n.name == "run")]
    assert "vdusd.authoring.posing.key_pose" in local


def test_library_code_never_prints_or_imports_the_cli() -> None:
    bad = []
    for name, (path, tree) in MODULES.items():
        if _is_console(name):
            continue
        allowed = _script_main(tree)
        skip = set(ast.walk(allowed)) if allowed is not None else set()
        for node in ast.walk(tree):
            if node in skip:
                continue
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) \
                    and node.func.id == "print":
                bad.append(f"{path.relative_to(REPO)}:{node.lineno}: print(")
        bad += [f"{path.relative_to(REPO)}:{line}: imports {mod}"
                for line, mod in _imports(tree) if _is_console(mod)]
    assert bad == [], "\n".join(bad)


def _level(name: str) -> int:
    parts = name.split(".")
    return LEVELS.get(parts[1], 0) if len(parts) > 1 else 0


def test_nothing_imports_a_layer_above_its_own() -> None:
    bad = [f"{path.relative_to(REPO)}:{line}: {name} imports {mod}"
           for name, (path, tree) in MODULES.items()
           for line, mod in _imports(tree) if _level(mod) > _level(name)]
    assert bad == [], "\n".join(bad)


def test_the_import_graph_has_no_cycle() -> None:
    graph = {name: sorted({m for _, m in _imports(tree) if m in MODULES and m != name})
             for name, (_, tree) in MODULES.items()}
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    cycles = []

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in graph[node]:
            if state.get(nxt) == 1:
                cycles.append(" -> ".join([*path[path.index(nxt):], nxt]))
            elif nxt not in state:
                visit(nxt, [*path, nxt])
        state[node] = 2

    for name in graph:
        if name not in state:
            visit(name, [name])
    assert cycles == [], "\n".join(cycles)
