"""The package's layers (docs/architecture.md), kept by reading every import of topto.

Each module of topto belongs to a layer; a module may import its own layer and the
layers below, never one above, and two packages of one layer never import each other.
Imports inside functions count: they are how cycles hide. The check reads the source
(AST), so it holds whatever is installed.
"""

from __future__ import annotations

import ast
import os

import pytest

ROOT = os.path.join(os.path.dirname(__file__), os.pardir, "topto")

#: Package (first component under topto) → layer rank; higher may import lower.
LAYERS = {
    "core": 0,
    "robots": 1,
    "paths": 2, "learners": 2,
    "baselines": 3, "plants": 3, "updates": 3,
    "method": 4,
    "runs": 5,
    "plugins": 6,
    "app": 7, "testing": 7,
}


def _modules():
    for folder, _, files in os.walk(ROOT):
        for name in files:
            if name.endswith(".py"):
                file = os.path.join(folder, name)
                rel = os.path.relpath(file, ROOT)[:-3].split(os.sep)
                if rel[-1] == "__init__":
                    rel = rel[:-1]
                yield file, rel


def _imports(file: str, rel: list[str]):
    """Every topto module ``file`` imports, as component lists under topto, with line numbers."""
    tree = ast.parse(open(file, encoding="utf-8").read(), file)
    package = rel if file.endswith("__init__.py") else rel[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == "topto":
                    yield parts[1:], node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                parts = base + (node.module.split(".") if node.module else [])
            elif node.module and node.module.split(".")[0] == "topto":
                parts = node.module.split(".")[1:]
            else:
                continue
            # ``from topto.pkg import name``: the submodule ``name`` if there is one, else the package
            # (the cycle test takes the longest prefix that is a module).
            for alias in node.names:
                yield parts + [alias.name], node.lineno


def _layer(parts: list[str]) -> str | None:
    if not parts:
        return None
    top = parts[0]
    if top in LAYERS:
        return top
    return None


def test_every_module_has_a_layer():
    loose = ["/".join(rel) for _, rel in _modules() if rel and rel[0] not in LAYERS]
    assert not loose, f"modules outside the layers: {loose}"


def test_no_module_imports_a_higher_layer_or_a_sibling_package():
    wrong = []
    for file, rel in _modules():
        if not rel:             # topto/__init__.py: the façade, lazy
            continue
        mine = rel[0]
        for parts, line in _imports(file, rel):
            theirs = _layer(parts)
            if theirs is None or theirs == mine:
                continue
            if LAYERS[theirs] >= LAYERS[mine]:
                wrong.append(f"topto/{'/'.join(rel)}:{line} imports topto.{'.'.join(parts)} "
                             f"({mine}, layer {LAYERS[mine]} → {theirs}, layer {LAYERS[theirs]})")
    assert not wrong, "\n".join(wrong)


def test_the_facade_imports_only_the_core_and_the_hookspecs_eagerly():
    tree = ast.parse(open(os.path.join(ROOT, "__init__.py"), encoding="utf-8").read())
    eager = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    names = {n.module for n in eager if isinstance(n, ast.ImportFrom) and n.module}
    assert names <= {"__future__", "importlib", "topto.core.errors", "topto.plugins.hookspecs"}, names


@pytest.mark.parametrize("layer", ["core", "robots", "paths", "learners", "updates", "plants", "method", "runs"])
def test_lower_layers_never_import_the_cli_or_the_registry(layer):
    for file, rel in _modules():
        if rel and rel[0] == layer:
            for parts, line in _imports(file, rel):
                assert parts[:1] not in (["app"], ["plugins"]), f"{file}:{line} imports topto.{'.'.join(parts)}"


def test_no_import_cycle_between_modules():
    """Module-level graph, imports inside functions included; a package __init__ that only
    re-exports its own modules is part of them."""
    graph: dict[str, set[str]] = {}
    names = {".".join(rel) for _, rel in _modules()}
    for file, rel in _modules():
        me = ".".join(rel)
        for parts, _ in _imports(file, rel):
            # the longest prefix that is a module of topto
            for n in range(len(parts), 0, -1):
                target = ".".join(parts[:n])
                if target in names:
                    break
            else:
                continue
            if target != me and not me.startswith(target + ".") and not target.startswith(me + "."):
                graph.setdefault(me, set()).add(target)
    seen, stack, cycles = set(), [], []

    def visit(node):
        if node in stack:
            cycles.append(stack[stack.index(node):] + [node])
            return
        if node in seen:
            return
        seen.add(node)
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            visit(nxt)
        stack.pop()

    for node in sorted(graph):
        visit(node)
    assert not cycles, "\n".join(" → ".join(c) for c in cycles)
