"""The import graph of Canary's packages: no loops, no arrow from a lower floor to a higher one.

Every module of rl (with rl.collapse), web, server, workers and canary is parsed with `ast`; an import
anywhere in it counts (top level or inside a function, and `importlib.import_module("a.literal")`), except
one under `if TYPE_CHECKING:`, which never runs. The floors, lowest first, each importing only from its own
floor or below:

    rl (and rl.collapse)  <  web  <  server  <  the SDK (canary, but not its CLI)  <  workers  <  the CLI
                                                                          (canary.cli, canary.commands)

so rl never imports server, workers or canary; the server never imports workers or canary, nor torch (not
even through the rl modules it uses). And no module of the canary package imports workers, which imports
the SDK: the CLI starts workers as processes (`python -m workers`) instead.

Known violations that remain are in ALLOWED, one commented edge each, removed from the graph before it is
checked: any new loop or upward arrow fails, and an allowed edge that no longer exists fails too, so the
list only shrinks.
"""

from __future__ import annotations

import ast
from collections import deque
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("rl", "web", "server", "canary", "workers")
CLI = ("canary.cli", "canary.commands")
FLOORS = {"rl": 0, "web": 1, "server": 2, "sdk": 3, "workers": 4, "cli": 5}

# (importer, imported): each a known violation, to be removed by the change that fixes it.
ALLOWED: dict[tuple[str, str], str] = {}


def module_files() -> dict[str, Path]:
    """Every module of the project's packages, by dotted name (a package is its __init__)."""
    modules: dict[str, Path] = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def imported_names(source: str, module: str, *, is_package: bool) -> set[str]:
    """The dotted names `source` (the text of `module`) imports, as written: `from a import b` gives a.b."""
    names: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                package = module.split(".") if is_package else module.split(".")[:-1]
                package = package[: len(package) - (node.level - 1)]
                base = ".".join([*package, base] if base else package)
            names.update(f"{base}.{alias.name}" for alias in node.names)
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            names.add(node.args[0].value)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(source))
    return names


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The project module an imported name lands in (`rl.envs.make_envs` -> rl.envs), or None if outside."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in modules:
            return candidate
        parts.pop()
    return None


def import_graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """Each module's imports of project modules, and the top-level names of everything else it imports."""
    modules = module_files()
    graph: dict[str, set[str]] = {}
    external: dict[str, set[str]] = {}
    for module, path in modules.items():
        names = imported_names(path.read_text(), module, is_package=path.name == "__init__.py")
        inside = {_resolve(name, modules) for name in names}
        graph[module] = {m for m in inside if m is not None and m != module}
        external[module] = {name.split(".")[0] for name in names if _resolve(name, modules) is None}
    return graph, external


def floor_of(module: str) -> str:
    """The floor a module sits on (see the module docstring)."""
    top = module.split(".")[0]
    if top == "canary":
        return "cli" if any(module == c or module.startswith(c + ".") for c in CLI) else "sdk"
    return top


def _without_allowed(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    return {m: {d for d in deps if (m, d) not in ALLOWED} for m, deps in graph.items()}


def _strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's components with more than one module: each holds at least one import loop."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                connect(w)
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
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return found


def _a_loop(graph: dict[str, set[str]], component: list[str]) -> list[str]:
    """One loop through the component's first module, as the chain of imports to print."""
    start = component[0]
    inside = set(component)
    came_from: dict[str, str] = {}
    queue = deque([start])
    while queue:
        v = queue.popleft()
        for w in sorted(graph[v] & inside):
            if w == start:
                chain = [v]
                while chain[-1] != start:
                    chain.append(came_from[chain[-1]])
                return [*reversed(chain), start]
            if w not in came_from:
                came_from[w] = v
                queue.append(w)
    return component  # pragma: no cover - a component of two or more always holds a loop


def test_no_import_loops_among_the_projects_modules() -> None:
    graph = _without_allowed(import_graph()[0])
    loops = [" -> ".join(_a_loop(graph, c)) for c in _strongly_connected(graph)]
    assert not loops, "import loops (break them, or name a known one in ALLOWED):\n" + "\n".join(loops)


def test_no_import_points_up_a_floor() -> None:
    graph = _without_allowed(import_graph()[0])
    upward = sorted(
        f"{m} ({floor_of(m)}) imports {d} ({floor_of(d)})"
        for m, deps in graph.items()
        for d in deps
        if FLOORS[floor_of(d)] > FLOORS[floor_of(m)]
    )
    assert not upward, "imports from a lower floor to a higher one:\n" + "\n".join(upward)


def test_canary_never_imports_workers_not_even_its_cli() -> None:
    """workers/ imports the SDK, so the package beside it never imports workers/ back: the CLI starts them."""
    graph = import_graph()[0]
    back = sorted(
        f"{m} imports {d}"
        for m, deps in graph.items()
        if m.split(".")[0] == "canary"
        for d in deps
        if d.split(".")[0] == "workers"
    )
    assert not back, "\n".join(back)


def test_the_server_never_imports_torch_not_even_through_rl() -> None:
    graph, external = import_graph()
    offenders = []
    for module in sorted(m for m in graph if m.split(".")[0] == "server"):
        reached, todo = {module}, [module]
        while todo:
            for dep in graph[todo.pop()]:
                if dep not in reached:
                    reached.add(dep)
                    todo.append(dep)
        offenders += [
            f"{module} reaches torch through {m}" for m in sorted(reached) if "torch" in external[m]
        ]
    assert not offenders, "\n".join(offenders)


def test_every_allowed_violation_still_happens_so_the_list_only_shrinks() -> None:
    graph = import_graph()[0]
    gone = [f"{a} -> {b}" for a, b in ALLOWED if b not in graph.get(a, set())]
    assert not gone, "fixed, so remove from ALLOWED: " + ", ".join(gone)


def test_the_graph_counts_function_level_imports_and_skips_type_checking_ones() -> None:
    source = """
from typing import TYPE_CHECKING
from . import sibling
import rl.sink
if TYPE_CHECKING:
    from server.app import create_app
else:
    from canary import errors
def later():
    from workers.loop import Worker
    importlib.import_module("server.series")
"""
    names = imported_names(source, "rl.envs.factory", is_package=False)
    assert {"rl.envs.sibling", "rl.sink", "canary.errors", "workers.loop.Worker", "server.series"} <= names
    assert "server.app.create_app" not in names
    assert _resolve("rl.envs.make_envs", module_files()) == "rl.envs"
    assert floor_of("canary.commands.up") == "cli"
    assert floor_of("canary.client") == "sdk"
