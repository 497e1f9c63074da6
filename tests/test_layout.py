"""The package's layout: imports flow one way, bottom-up, and are all at module top level.

Read from the source (nothing is imported): every ``import`` of ``sb3_marlsec`` in the package is an arrow
from the importing module to the imported one. The layers below are the architecture, lowest first; a
module may import only from its own layer or a lower one, never in a circle, and only at module top level
(so an arrow cannot hide in a function). ``cli.py`` is the exception: it imports each command's code when
that command runs, so that ``marlsec --help`` stays fast.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "sb3_marlsec"

#: Lowest first; a module belongs to the first entry that is it or a package above it.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("_paths", "type_aliases", "seeds", "progress", "serialization", "hyperparams", "zoo_manifest"),
    ("nn",),
    ("envs",),
    ("teams",),
    ("marl",),
    ("wrappers", "__init__"),  # the package's face: G_m and the gymnasium id
    ("evaluation", "testing"),
    ("blackbox",),
    ("attacks",),
    ("zoo",),
    ("resolve",),
    ("registration",),
    ("runs",),
    ("report", "enjoy", "demo"),
    ("cli", "train"),
)

#: Function-level imports of the package that are allowed, with why: (module, imported module).
LATE_IMPORTS: dict[tuple[str, str], str] = {
    (
        "__init__",
        "wrappers.compromised",
    ): "`import sb3_marlsec` stays cheap: G_m (torch, SB3) loads on first use",
    ("envs", "envs.smax"): "JAX is the optional `smax` extra: imported only when SMAX is asked for",
    ("marl.qmix", "envs.smax_vector"): "the same: QMIX's module loads without JAX, its envs need it",
}

#: Import circles that exist for type checkers only (``if TYPE_CHECKING:``), with why.
TYPE_ONLY_CIRCLES: dict[frozenset[str], str] = {
    frozenset({"wrappers.compromised", "wrappers.objectives"}): (
        "an objective's hooks receive the G_m that calls them; the annotation names its class"
    ),
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE).with_suffix("").parts)
    if parts[-1] == "__init__" and len(parts) > 1:
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


MODULES = _modules()


def _target(name: str) -> str | None:
    """The package module an absolute import names (its longest known prefix), or None if outside."""
    if name != "sb3_marlsec" and not name.startswith("sb3_marlsec."):
        return None
    parts = name.split(".")[1:] or ["__init__"]
    while parts:
        candidate = ".".join(parts)
        if candidate in MODULES:
            return candidate
        parts.pop()
    return "__init__"


class _Imports(ast.NodeVisitor):
    """Every package import of one module: (target, line, where), where is "top", "type" or "function"."""

    def __init__(self) -> None:
        self.found: list[tuple[str, int, str]] = []
        self._where = ["top"]

    def _add(self, names: list[str], line: int) -> None:
        for name in names:
            target = _target(name)
            if target is not None:
                self.found.append((target, line, self._where[-1]))

    def visit_Import(self, node: ast.Import) -> None:
        self._add([a.name for a in node.names], node.lineno)

    def visit_Call(self, node: ast.Call) -> None:
        """``importlib.import_module("sb3_marlsec....")``: an import all the same, wherever it stands."""
        name = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
        first = node.args[0] if node.args else None
        if name == "import_module" and isinstance(first, ast.Constant) and isinstance(first.value, str):
            self._add([first.value], node.lineno)
        self.generic_visit(node)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        assert node.level == 0, f"relative import at line {node.lineno}: the package imports absolutely"
        base = node.module or ""
        self._add([f"{base}.{a.name}" for a in node.names], node.lineno)

    def _scoped(self, node: ast.AST, where: str) -> None:
        self._where.append(where)
        self.generic_visit(node)
        self._where.pop()

    def visit_FunctionDef(self, node: ast.FunctionDef) -> None:
        self._scoped(node, "function")

    visit_AsyncFunctionDef = visit_FunctionDef  # noqa: N815 - ast.NodeVisitor's naming

    def visit_If(self, node: ast.If) -> None:
        if "TYPE_CHECKING" in ast.unparse(node.test):
            self._scoped(node, "type" if self._where[-1] == "top" else self._where[-1])
        else:
            self.generic_visit(node)


def _imports() -> dict[str, list[tuple[str, int, str]]]:
    out = {}
    for name, path in MODULES.items():
        visitor = _Imports()
        visitor.visit(ast.parse(path.read_text(), str(path)))
        out[name] = [(t, line, where) for t, line, where in visitor.found if t != name]
    return out


IMPORTS = _imports()


def _layer(module: str) -> int:
    for index, members in enumerate(LAYERS):
        for member in members:
            if module == member or module.startswith(member + "."):
                return index
    raise AssertionError(f"module {module!r} is in no layer of LAYERS: place it")


def _circles(include_type_only: bool) -> list[set[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    graph = {
        m: {t for t, _, where in found if where == "top" or (include_type_only and where == "type")}
        for m, found in IMPORTS.items()
    }
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(component)

    for v in graph:
        if v not in index:
            visit(v)
    return circles


def test_every_module_has_a_layer():
    for module in MODULES:
        _layer(module)


def test_no_import_circle():
    assert _circles(include_type_only=False) == []
    type_only = [c for c in _circles(include_type_only=True) if frozenset(c) not in TYPE_ONLY_CIRCLES]
    assert type_only == [], "import circles (counting `if TYPE_CHECKING:` imports)"


def test_no_arrow_climbs_a_layer():
    upward = [
        f"{m} (layer {_layer(m)}) imports {t} (layer {_layer(t)}) at line {line}"
        for m, found in IMPORTS.items()
        for t, line, where in found
        if where != "type" and _layer(t) > _layer(m)
    ]
    assert upward == []


def test_no_function_level_import_outside_the_cli():
    late = [
        f"{m}:{line} imports {t} inside a function"
        for m, found in IMPORTS.items()
        for t, line, where in found
        if where == "function" and m != "cli" and (m, t) not in LATE_IMPORTS
    ]
    assert late == []
    stale = [pair for pair in LATE_IMPORTS if not any(t == pair[1] for t, _, _ in IMPORTS.get(pair[0], ()))]
    assert stale == [], "exceptions that no longer exist: remove them from LATE_IMPORTS"


@pytest.mark.parametrize(
    "source, problem",
    [
        ("def f():\n    from sb3_marlsec.zoo import load_team\n", "function"),
        ("from sb3_marlsec.zoo import load_team\n", "top"),
        ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from sb3_marlsec import zoo\n", "type"),
        ("import importlib\n\ndef f():\n    return importlib.import_module('sb3_marlsec.zoo')\n", "function"),
    ],
)
def test_the_reader_sees_where_an_import_is(source, problem):
    """The checks above can fail: the reader finds an import and tells where it sits."""
    visitor = _Imports()
    visitor.visit(ast.parse(source))
    assert visitor.found == [("zoo", len(source.splitlines()), problem)]
