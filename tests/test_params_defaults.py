"""Each params key is defined once, on its config dataclass: params.yaml and its copy are
the rendering of the dataclasses, the schema is derived from them, and no stage keeps a
default of its own."""
from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from kg.params import field_types, from_section, param_fields
from pipeline.errors import ParamsError
from pipeline.params import apply_overrides, check_params, load_params
from pipeline.schema import Section
from pipeline.stage import StageContext
from stages.params_schema import PARAMS_FILES, SCHEMA, Params, default_params, render_params_yaml, schema_of
from tests.support.engine import clean_env

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("numpy", "torch", "pandas", "pyarrow", "scipy", "networkx", "gensim", "matplotlib", "yaml")
SECTIONS = [f.name for f in param_fields(Params) if dataclasses.is_dataclass(field_types(Params)[f.name])]


def test_params_yaml_and_its_copy_are_the_rendering_of_the_dataclasses():
    text = render_params_yaml()
    for path in PARAMS_FILES:
        assert path.read_text(encoding="utf-8") == text, (
            f"{path.relative_to(ROOT)} is stale: run `python -m stages.params_schema --write`")
    check = subprocess.run([sys.executable, "-m", "stages.params_schema"], cwd=ROOT, env=clean_env(),
                           capture_output=True, text=True, timeout=60)
    assert check.returncode == 0, check.stderr


def test_params_yaml_holds_the_dataclass_defaults_value_for_value():
    loaded = load_params(ROOT / "params.yaml")
    # json keeps 10 and 10.0 apart: the types are the dataclasses' too
    assert json.dumps(loaded) == json.dumps(default_params())
    assert SCHEMA.check(loaded, "") == []


@pytest.mark.parametrize("name", SECTIONS)
def test_each_section_built_from_params_yaml_is_its_dataclass_at_its_defaults(name: str):
    kind = field_types(Params)[name]
    assert from_section(kind, load_params(ROOT / "params.yaml")[name], name) == kind()


def test_a_key_documented_changed_or_bounded_on_its_dataclass_reaches_the_schema():
    from models.deepwalk.config import DeepWalkConfig

    derived = schema_of(DeepWalkConfig)
    assert list(derived.fields) == [f.name for f in param_fields(DeepWalkConfig)]
    assert "seed" not in derived.fields and "workers" not in derived.fields  # fixed fields are no keys
    walks = dataclasses.fields(DeepWalkConfig)[0]
    assert derived.fields["num_walks"].describe() == f"an integer in [{walks.metadata['min']}, {walks.metadata['max']}]"
    assert derived.fields["num_walks"].doc == walks.metadata["doc"]
    assert isinstance(SCHEMA.fields["nav"], Section) and "multi" in SCHEMA.fields["nav"].fields  # type: ignore[attr-defined]


def test_an_unknown_key_fails_once_up_front_with_a_suggestion():
    with pytest.raises(ParamsError, match=r"nav\.multi\.enabeld: unknown key \(did you mean 'enabled'\?\)"):
        bad = default_params()
        bad["nav"]["multi"]["enabeld"] = bad["nav"]["multi"].pop("enabled")
        check_params(bad, SCHEMA, [], source="params.yaml")
    with pytest.raises(ParamsError, match=r"has no key 'nav\.workers'"):  # a machine setting, not a param
        apply_overrides(default_params(), ["nav.workers=2"], check_kinds=False)


def test_no_stage_or_engine_keeps_a_default_of_a_params_key():
    assert list(inspect.signature(StageContext.param).parameters) == ["self", "dotted"]
    fallback = re.compile(r"ctx\.param\([^()]*,")
    offenders = [f"{path.relative_to(ROOT)}:{n}" for folder in ("stages", "pipeline", "benchmarks", "app")
                 for path in sorted((ROOT / folder).rglob("*.py"))
                 for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1) if fallback.search(line)]
    assert offenders == []


def test_the_schema_imports_no_heavy_library():
    code = ("import sys, json\nimport stages.params_schema\n"
            "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=clean_env(), capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert [m for m in json.loads(proc.stdout) if m in HEAVY] == []


def _built_from_the_owner():
    from nav_eval.benchmark.strata import StrataConfig
    from nav_eval.benchmark.summary import BenchmarkConfig
    from nav_eval.choices import PROTOCOLS
    from nav_eval.config import NavConfig
    from nav_eval.core.agents import PolicyConfig
    from nav_eval.core.task import TaskConfig
    from nav_eval.sight.camera import CameraSpec
    from nav_eval.sight.config import SightConfig
    from nav_eval.sight.table import SightParams

    nav = NavConfig.from_params(default_params()["nav"], default_params()["seed"])
    sight = from_section(SightConfig, default_params()["sight"], "sight")
    pairs = [(PolicyConfig(), nav.policy()), (StrataConfig(), nav.strata()), (BenchmarkConfig(), nav.benchmark()),
             (CameraSpec(), sight.camera()), (SightParams(), sight.params())]
    return pairs + [(TaskConfig(p), nav.task(p)) for p in PROTOCOLS]


#: fields of the settings above that are no params key (a safety cap, a nested setting)
OWN_DEFAULTS = {("PolicyConfig", "max_iterations"), ("SightParams", "camera")}


def test_the_settings_a_config_builds_default_to_that_configs_defaults():
    for bare, built in _built_from_the_owner():
        assert bare == built, type(bare).__name__


def test_the_settings_a_config_builds_write_no_default_of_their_own():
    """Their defaults are read from the owner's fields (``kg.params.default_of``), so a
    literal copy of a params default fails here even while it still agrees."""
    copies = []
    for bare, _ in _built_from_the_owner():
        kind = type(bare)
        tree = ast.parse(inspect.getsource(kind))
        for node in tree.body[0].body:  # type: ignore[attr-defined]
            if not isinstance(node, ast.AnnAssign) or node.value is None or not isinstance(node.target, ast.Name):
                continue
            names = {n.id for n in ast.walk(node.value) if isinstance(n, ast.Name)}
            if "default_of" not in names and (kind.__name__, node.target.id) not in OWN_DEFAULTS:
                copies.append(f"{kind.__name__}.{node.target.id} = {ast.unparse(node.value)}")
    assert copies == []


@pytest.mark.parametrize("name", SECTIONS)
def test_a_sections_derived_seed_defaults_to_the_global_seed(name: str):
    from kg.params import default_of

    kind = field_types(Params)[name]
    if "seed" in {f.name for f in dataclasses.fields(kind)}:
        assert default_of(kind, "seed") == default_params()["seed"]
