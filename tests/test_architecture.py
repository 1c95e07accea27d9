"""The layering of docs/ARCHITECTURE.md, checked on the imports (parsed, as the engine
derives stage code: function-local imports count)."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from pipeline.codedeps import module_imports

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pipeline", "stages", "kg", "models", "nav_eval")
#: The base modules of kg/ that the other libraries may share.
KG_BASE = ("kg.vocabulary", "kg.errors", "kg.files")


def imports_of(package: str) -> dict[str, set[str]]:
    """module -> the project modules it imports (top-level package among PACKAGES)."""
    out: dict[str, set[str]] = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        is_package = rel.name == "__init__"
        module = ".".join(rel.parent.parts if is_package else rel.parts)
        found = module_imports(ast.parse(path.read_bytes()), module, is_package)
        out[module] = {m for m in found if m.split(".")[0] in PACKAGES}
    return out


#: Adapter packages: glue like a ``cli`` module. ``models.serve`` is the HTTP service
#: (`pipeline serve`): it adapts the KG library (kg.graph), the embedding store and the
#: policy's ranking (nav_eval.agents) to HTTP, as the command modules adapt them to the CLI.
ADAPTERS = ("models.serve",)


def is_glue(module: str) -> bool:
    return module.rpartition(".")[2] == "cli" or any(module == a or module.startswith(a + ".") for a in ADAPTERS)


def offenders(package: str, allowed) -> list[str]:
    """Imports that break the rule. A package's ``cli`` module is command glue (as a
    stage is): it adapts the libraries to the `pipeline` command and may use them all;
    so are the modules of the adapter packages (:data:`ADAPTERS`)."""
    return [f"{mod} imports {target}" for mod, targets in imports_of(package).items()
            if not is_glue(mod) for target in sorted(targets) if not allowed(target)]


def test_nothing_but_glue_imports_an_adapter():
    users = [f"{mod} imports {target}" for package in PACKAGES for mod, targets in imports_of(package).items()
             if not is_glue(mod) for target in sorted(targets) if is_glue(target) and target.startswith(ADAPTERS)]
    assert users == []


def test_the_engine_imports_nothing_of_the_application():
    assert offenders("pipeline", lambda t: t.startswith("pipeline")) == []


def test_kg_is_the_base_layer():
    assert offenders("kg", lambda t: t.startswith("kg")) == []


@pytest.mark.parametrize("package", ["models", "nav_eval"])
def test_models_and_nav_eval_share_only_kg_base_modules(package: str):
    def allowed(target: str) -> bool:
        in_base = any(target == b or target.startswith(b + ".") for b in KG_BASE)
        return target.startswith(package) or target == "kg" or in_base

    assert offenders(package, allowed) == []


def test_stages_use_only_the_stage_contract_of_the_engine():
    def allowed(target: str) -> bool:
        # The stage contract, and the schema language params_schema declares params.yaml in.
        contract = ("pipeline", "pipeline.stage", "pipeline.schema")
        return not target.startswith("pipeline") or target.rpartition(".")[0] in contract or target in contract

    assert offenders("stages", allowed) == []


def test_package_init_files_are_empty_but_the_store_api():
    non_empty = [str(p.relative_to(ROOT)) for pkg in PACKAGES for p in (ROOT / pkg).rglob("__init__.py")
                 if p.read_text().strip() and p.relative_to(ROOT).as_posix() != "models/store/__init__.py"]
    assert non_empty == []
