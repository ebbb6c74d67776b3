"""The package's import graph has no circle, lazy imports inside functions included, and ``sb3_mapd.common`` stays at
the bottom.

Every ``import`` and ``from ... import`` statement of every module is read from its source (wherever it stands: at the
top, inside a function, under ``if TYPE_CHECKING``). ``from a.b import c`` is an arrow to ``a.b`` and, when ``c`` is a
module, to ``a.b.c``; importing ``a.b`` does not count as importing the package ``a`` (its ``__init__`` only hands names
on). The same graph is checked again with the modules of each sub-package taken together, so that two sub-packages
cannot import each other either.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import sb3_mapd

PACKAGE = "sb3_mapd"
ROOT = Path(sb3_mapd.__file__).parent
#: sub-packages that may import nothing else of the package
BOTTOM = ("sb3_mapd.common",)


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(path): path for path in sorted(ROOT.rglob("*.py"))}


def imported_modules(name: str, source: str, is_package: bool = False) -> set[str]:
    """The package modules that the module ``name`` imports anywhere in its source (a statement at any depth).

    :param name: the module's dotted name
    :param source: its source code
    :param is_package: whether it is a package's ``__init__`` (relative imports then start from the package itself)
    """
    targets: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            targets.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_package else name.split(".")[:-1]
                base = base[: len(base) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            submodules = {f"{source}.{alias.name}" for alias in node.names} & MODULES.keys()
            targets.update(submodules)
            if len(submodules) < len(node.names):  # a name defined in ``source`` itself
                targets.add(source)
    return {target for target in targets if target in MODULES and target != name}


GRAPH = {
    name: imported_modules(name, path.read_text(encoding="utf-8"), path.name == "__init__.py")
    for name, path in MODULES.items()
}


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan's algorithm), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in graph.get(node, ()):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def room(name: str) -> str:
    """``sb3_mapd.envs.vec`` -> ``sb3_mapd.envs``; a module at the package root is a room of its own."""
    parts = name.split(".")
    return ".".join(parts[:2]) if len(parts) > 2 or (name in MODULES and MODULES[name].name == "__init__.py") else name


def test_the_graph_reads_lazy_relative_and_conditional_imports():
    source = (
        "from . import slots\n"
        "from .make import make_vec_env\n"
        "if False:\n    import sb3_mapd.ppo\n"
        "def f():\n    from sb3_mapd.envs import smax_vec\n"
        "def h():\n    from sb3_mapd.envs import colored_spread_v0, make_vec_env\n"
        "class C:\n    def g(self):\n        from sb3_mapd.common.validation import checked_int\n"
    )
    assert imported_modules("sb3_mapd.envs.vec", source) == {
        "sb3_mapd.envs",
        "sb3_mapd.envs.slots",
        "sb3_mapd.envs.make",
        "sb3_mapd.envs.smax_vec",
        "sb3_mapd.envs.colored_spread_v0",
        "sb3_mapd.ppo",
        "sb3_mapd.common.validation",
    }
    assert imported_modules("sb3_mapd.envs", "from .vec import MultiAgentVecEnv\n", is_package=True) == {"sb3_mapd.envs.vec"}


def test_circles_are_found():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": set()}) == []


def test_no_two_modules_import_each_other():
    assert circles(GRAPH) == []


def test_no_two_subpackages_import_each_other():
    rooms: dict[str, set[str]] = {}
    for name, targets in GRAPH.items():
        if name == PACKAGE or MODULES[name].name == "__init__.py":
            continue  # a package's face only hands names on
        rooms.setdefault(room(name), set()).update(room(target) for target in targets if room(target) != room(name))
    assert circles(rooms) == []


@pytest.mark.parametrize("bottom", BOTTOM)
def test_the_bottom_imports_nothing_else_of_the_package(bottom):
    outside = {
        name: sorted(target for target in targets if not target.startswith(bottom))
        for name, targets in GRAPH.items()
        if name.startswith(bottom)
    }
    assert {name: targets for name, targets in outside.items() if targets} == {}


def test_commands_share_helpers_only_through_commands_common():
    commands = {name for name in MODULES if name.startswith("sb3_mapd.commands.")}
    allowed = {"sb3_mapd.commands.common"}
    crossing = {
        name: sorted(GRAPH[name] & (commands - allowed) - {name}) for name in commands if GRAPH[name] & (commands - allowed)
    }
    assert crossing == {}
