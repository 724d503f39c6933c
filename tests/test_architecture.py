"""The package's structure as docs/architecture.md draws it: imports point down the
layers, no module imports itself round a circle, modules stay small, and imports sit
at the top of a module unless the CLI must start without torch."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "reloc_cli"

LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "geometry", "grid", "progress", "signals", "atomic", "filekind", "devices",
     "options", "outputs", "stage_cache", "__init__"),
    ("data", "model", "losses", "solver"),
    ("synth", "scene"),
    ("mapping", "training", "demo_scene"),
    ("localization",),
    ("export",),
    ("evaluation",),
    ("cli", "__main__"),
)  # fmt: skip
"""Bottom to top: a module may import its own layer's and the layers below."""

MAX_LINES = 400
MAX_LOCAL_IMPORTS = 30


def _modules() -> dict[str, Path]:
    found = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(SRC).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        found[name] = path
    return found


MODULES = _modules()


def _resolve(target: str) -> str | None:
    while target and target not in MODULES:
        target = target.rpartition(".")[0]
    return target or None


def _imports(path: Path) -> tuple[set[str], int]:
    """The package's modules a module imports at run time (not under TYPE_CHECKING),
    and how many of its import statements sit inside a function."""
    tree = ast.parse(path.read_text())
    type_only = {
        id(n)
        for node in ast.walk(tree)
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING"
        for n in ast.walk(node)
    }
    in_functions = {
        id(n)
        for node in ast.walk(tree)
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        for n in ast.walk(node)
    }
    targets: set[str] = set()
    local = 0
    for node in ast.walk(tree):
        if not isinstance(node, ast.Import | ast.ImportFrom):
            continue
        local += id(node) in in_functions
        if id(node) in type_only:
            continue
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            names = [f"{base}.{a.name}" for a in node.names] if base else []
            candidates = [n for n in names if n in MODULES] or [base]
        else:
            candidates = [a.name for a in node.names]
        for name in candidates:
            module = _resolve(name) if name.startswith("reloc_cli") else None
            if module is not None:
                targets.add(module)
    return targets, local


GRAPH = {name: _imports(path) for name, path in MODULES.items()}


def _layer(module: str) -> int:
    top = module.split(".")[1] if "." in module else "__init__"
    (index,) = (i for i, layer in enumerate(LAYERS) if top in layer)
    return index


def test_every_module_has_a_layer() -> None:
    for module in MODULES:
        _layer(module)


def test_imports_point_down_the_layers() -> None:
    up = [
        f"{module} -> {target}"
        for module, (targets, _) in GRAPH.items()
        for target in targets
        if _layer(target) > _layer(module)
    ]
    assert up == []


def test_no_import_circle() -> None:
    edges = {
        m: {t for t in targets if t != m and t != "reloc_cli"} for m, (targets, _) in GRAPH.items()
    }
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in edges:
        if v not in index:
            visit(v)
    assert circles == []


def test_modules_are_small() -> None:
    big = {m: n for m, p in MODULES.items() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert big == {}


def test_imports_sit_at_the_top() -> None:
    local = {m: n for m, (_, n) in GRAPH.items() if n}
    assert sum(local.values()) <= MAX_LOCAL_IMPORTS, local
