"""The layering of docs/ARCHITECTURE.md, checked on the imports (parsed, as the engine
derives stage code: function-local and ``TYPE_CHECKING`` imports count, except in
the import-circle test, which counts what runs at import).

Floors, lowest first: ``pipeline`` (the engine) | ``kg`` (the base library) |
``models`` and ``nav_eval`` side by side (each may use only kg's base modules, never
the other) | ``stages`` (the glue the engine runs) | ``app`` (the adapters: the HTTP
service and the CLI commands; it may use every library, and nothing but itself uses it).
"""
from __future__ import annotations

import ast
import tomllib
from collections.abc import Callable
from pathlib import Path

import pytest

from pipeline.codedeps import module_imports

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pipeline", "kg", "models", "nav_eval", "stages", "app")
#: The base modules of kg/ that the other libraries may share.
KG_BASE = ("kg.vocabulary", "kg.errors", "kg.files", "kg.params")
#: The stage contract of the engine, and the schema language params_schema declares params.yaml in
#: (the package itself first: ``from pipeline import stage``).
STAGE_CONTRACT = ("pipeline", "pipeline.stage", "pipeline.schema")


def module_name(path: Path) -> tuple[str, bool]:
    rel = path.relative_to(ROOT).with_suffix("")
    is_package = rel.name == "__init__"
    return ".".join(rel.parent.parts if is_package else rel.parts), is_package


class WithoutFunctionBodies(ast.NodeTransformer):
    """A module as it runs when imported: each function's body and each ``if
    TYPE_CHECKING:`` block left out (its decorators, defaults and annotations stay)."""

    def visit_If(self, node: ast.If) -> ast.AST:
        self.generic_visit(node)
        test = node.test
        if (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
                isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"):
            node.body = [ast.Pass()]
        return node

    def visit_FunctionDef(self, node: ast.FunctionDef | ast.AsyncFunctionDef) -> ast.AST:
        self.generic_visit(node)
        node.body = [ast.Pass()]
        return node

    visit_AsyncFunctionDef = visit_FunctionDef  # type: ignore[assignment]


def parse_imports(import_time_only: bool = False) -> dict[str, set[str]]:
    """module -> the names it imports from the project (top-level package among PACKAGES);
    ``import_time_only``: leaving out the imports inside functions."""
    out: dict[str, set[str]] = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            module, is_package = module_name(path)
            tree = ast.parse(path.read_bytes())
            if import_time_only:
                tree = WithoutFunctionBodies().visit(tree)
            found = module_imports(tree, module, is_package)
            out[module] = {m for m in found if m.split(".")[0] in PACKAGES}
    return out


IMPORTS = parse_imports()


def package_of(name: str) -> str:
    return name.split(".")[0]


def within(name: str, modules: tuple[str, ...]) -> bool:
    """Whether ``name`` is one of ``modules`` or a name inside one of them."""
    return any(name == m or name.startswith(m + ".") for m in modules)


def offenders(package: str, allowed: Callable[[str], bool]) -> list[str]:
    return [f"{mod} imports {target}" for mod, targets in IMPORTS.items() if package_of(mod) == package
            for target in sorted(targets) if not allowed(target)]


def nothing(_target: str) -> bool:
    return False


def anything(_target: str) -> bool:
    return True


#: What each floor may import besides itself.
RULES: dict[str, Callable[[str], bool]] = {
    "pipeline": nothing,
    "kg": nothing,
    "models": lambda t: t == "kg" or within(t, KG_BASE),
    "nav_eval": lambda t: t == "kg" or within(t, KG_BASE),
    "stages": lambda t: (package_of(t) in ("kg", "models", "nav_eval")
                         or t in STAGE_CONTRACT or t.rpartition(".")[0] in STAGE_CONTRACT[1:]),
    "app": anything,
}


def test_every_package_has_a_floor():
    """Every package the distribution ships (pyproject.toml) is on one floor."""
    shipped = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]["include"]
    assert sorted(p.removesuffix("*") for p in shipped) == sorted(PACKAGES) == sorted(RULES)


@pytest.mark.parametrize(("package", "target"), [
    ("models", "nav_eval.core.agents"), ("nav_eval", "models.store"), ("models", "kg.graph.io"),
    ("kg", "models.vectors"),
    ("kg", "pipeline.stage"), ("pipeline", "stages.registry"), ("stages", "app.serve.rank"),
    ("stages", "pipeline.engine"), ("models", "app.serve.client"), ("nav_eval", "stages.nav_eval"),
])
def test_the_rules_refuse_a_sideways_or_upward_import(package: str, target: str):
    assert not RULES[package](target)


@pytest.mark.parametrize("package", PACKAGES)
def test_each_package_imports_only_itself_and_the_floors_below(package: str):
    rule = RULES[package]
    assert offenders(package, lambda t: package_of(t) == package or rule(t)) == []


def test_kg_base_modules_are_modules_of_kg():
    modules = set(IMPORTS)
    assert [m for m in KG_BASE if m not in modules] == []


def test_models_and_nav_eval_stand_side_by_side():
    crossing = [f"{mod} imports {target}" for mod, targets in IMPORTS.items() for target in targets
                if {package_of(mod), package_of(target)} == {"models", "nav_eval"}]
    assert crossing == []


def test_nothing_but_the_app_imports_the_app():
    users = [f"{mod} imports {target}" for mod, targets in IMPORTS.items() if package_of(mod) != "app"
             for target in sorted(targets) if package_of(target) == "app"]
    assert users == []


def module_graph(imports: dict[str, set[str]]) -> dict[str, set[str]]:
    """module -> the project modules it imports: a name imported from a module (``kg.errors.InputError``)
    stands for that module (the longest prefix that is one)."""
    modules = set(imports)

    def owner(name: str) -> str | None:
        parts = name.split(".")
        for n in range(len(parts), 0, -1):
            if ".".join(parts[:n]) in modules:
                return ".".join(parts[:n])
        return None

    return {mod: {o for t in targets if (o := owner(t)) is not None and o != mod}
            for mod, targets in imports.items()}


def import_circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, targets = work[-1]
            for target in targets:
                if target not in index:
                    index[target] = low[target] = len(index)
                    stack.append(target)
                    on_stack.add(target)
                    work.append((target, iter(sorted(graph[target]))))
                    break
                if target in on_stack:
                    low[node] = min(low[node], index[target])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        circles.append(sorted(component))
    return sorted(circles)


def test_import_circles_are_found():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a", "e"}, "e": {"d"}, "f": {"f"}, "g": set()}
    assert import_circles(graph) == [["a", "b", "c"], ["d", "e"]]
    assert module_graph({"p.a": {"p.b.X", "p.a.Y"}, "p.b": {"q"}}) == {"p.a": {"p.b"}, "p.b": set()}
    code = "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import kg.a\nelse:\n    import kg.b\n"
    runs = WithoutFunctionBodies().visit(ast.parse(code))
    found = set(module_imports(runs, "kg.c", False))
    assert "kg.b" in found and "kg.a" not in found


def test_no_import_circle_between_modules_of_the_project():
    """No two modules import each other, directly or round a longer circle, when they are
    imported. An import inside a function runs at its first call, one under ``if
    TYPE_CHECKING:`` never, and both are left out here (the layering tests above count
    them): a config's method builds the settings of the code it configures, whose
    defaults are the config's (``nav_eval.config`` and ``nav_eval.core.task``);
    ``models.store.versions`` reaches ``models.store.integrity`` so (a writer whose index
    is damaged rebuilds it from the version folders), while integrity builds on versions'
    folder reading."""
    assert import_circles(module_graph(parse_imports(import_time_only=True))) == []


def test_the_engine_has_no_import_circle_even_inside_functions():
    engine = {mod: targets for mod, targets in IMPORTS.items() if package_of(mod) == "pipeline"}
    assert import_circles(module_graph(engine)) == []


def test_package_init_files_are_empty_but_the_store_api():
    non_empty = [str(p.relative_to(ROOT)) for pkg in PACKAGES for p in (ROOT / pkg).rglob("__init__.py")
                 if p.read_text().strip() and p.relative_to(ROOT).as_posix() != "models/store/__init__.py"]
    assert non_empty == []
