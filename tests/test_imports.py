"""The project's modules import each other without cycles (function-level imports included)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("aeroground_env", "agents", "shields", "train", "benchmarks")


def project_modules() -> dict[str, Path]:
    """Dotted name -> file of every module of the project's packages."""
    modules = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


def import_graph(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the project modules it imports anywhere in its file (``import a.b``,
    ``from a import b`` where b is a module or a name of a)."""

    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        targets: set[str | None] = set()
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets.update(resolve(alias.name) for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*parent, *([node.module] if node.module else [])])
                for alias in node.names:
                    submodule = f"{base}.{alias.name}"
                    targets.add(submodule if submodule in modules else resolve(base))
        graph[name] = {t for t in targets if t is not None and t != name}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle (a list of modules, first repeated at the end), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt):], nxt]
            if nxt not in state and (cycle := visit(nxt)) is not None:
                return cycle
        state[node] = 2
        path.pop()
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)) is not None:
            return cycle
    return None


def test_the_graph_sees_the_project_imports() -> None:
    graph = import_graph(project_modules())
    assert "train.ppo_config" in graph["train.ppo"]
    assert "shields.qp.problem" in graph["shields.qp._common"]
    assert "train.run" in graph["train.cli"]  # a function-level import counts


def test_a_cycle_is_found() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle_between_project_modules() -> None:
    cycle = find_cycle(import_graph(project_modules()))
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


LAYERS = ("aeroground_env", "shields", "agents", "train", "benchmarks", "train.cli")
"""The layers, bottom first: a module imports only from its own layer and the ones below. The
command line sits on top of everything it dispatches to (the speed benchmarks included)."""
FACES = ("shields.step", "shields.wrapper", "shields.vec", "shields.flat")
"""The shielded step and its faces: the top of ``shields``, above the shield's core (filter,
Watcher, rows, QP, telemetry), which imports none of them."""


def _layer(module: str) -> int:
    return max(i for i, name in enumerate(LAYERS)
               if module == name or module.startswith(name + "."))


def test_layers_point_one_way() -> None:
    upward = {(module, LAYERS[_layer(target)])
              for module, targets in import_graph(project_modules()).items()
              for target in targets if _layer(target) > _layer(module)}
    assert upward == set()


def test_the_shields_core_does_not_import_its_faces() -> None:
    graph = import_graph(project_modules())
    core = [m for m in graph if m.startswith("shields.") and m not in FACES]
    assert "shields.filter" in core and "shields.watcher" in core
    assert {(m, t) for m in core for t in graph[m] if t in FACES} == set()


def test_only_the_products_packages_are_installed() -> None:
    """``pip install`` puts the four packages into site-packages, not the speed benchmarks
    (developer scripts of the checkout) under a generic top-level name."""
    import tomllib

    found = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert sorted(found["packages"]["find"]["include"]) == [
        "aeroground_env*", "agents*", "shields*", "train*"]
