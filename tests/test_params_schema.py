"""params.yaml is checked against stages/params_schema.py before any stage runs."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.errors import ParamsError
from pipeline.params import apply_overrides, check_params
from pipeline.schema import Bool, Choice, Float, Int, List, OneOf, Section, Str, validate
from stages.params_schema import SCHEMA, default_params

ROOT = Path(__file__).resolve().parents[1]
PARAMS = default_params()


def test_the_projects_params_yaml_satisfies_its_schema():
    assert validate(PARAMS, SCHEMA) == []


@pytest.mark.parametrize("override, message", [
    ("sight.image_size=0", "sight.image_size: expected an integer in [1, 4096], got 0"),
    ("nav.step_multiple=0", "nav.step_multiple: expected an integer in [1, 100], got 0"),
    ("nav.visible_area_threshold=-1", "nav.visible_area_threshold: expected a number in [0.0, 1.0], got -1"),
    ("kg.relations=[near, up]", "kg.relations[1]: expected one of 'on', 'in', 'near', 'in_room', got 'up'"),
    ("kg.relations=[true, in]", "quote it"),
    ("nav.models=[]", "nav.models: expected one of 'all' or a list (at least 1 item) of a string, got []"),
    ("kg.relations=near", "kg.relations: expected a list (at least 1 item) of one of 'on', 'in', 'near', 'in_room', "
                          "got 'near' (str) (write a list: [a, b])"),
    ("deepwalk=5", "deepwalk: expected a section (mapping) with keys num_walks, walk_length"),
    ("deepwalk.dim=abc", "deepwalk.dim: expected an integer in [1, 4096], got 'abc' (str)"),
    ("deepwalk.p=0", "deepwalk.p: expected a number > 0.0, got 0"),
    ("deepwalk.q=-2.5", "deepwalk.q: expected a number > 0.0, got -2.5"),
    ("analogy.optimizer=sgd", "analogy.optimizer: expected one of 'adagrad', 'adam', got 'sgd'"),
    ("data.scenes=[FloorPlan1, FloorPlan1]", "data.scenes: items must be distinct"),
])
def test_bad_values_are_refused_naming_the_key_and_the_override(override: str, message: str):
    with pytest.raises(ParamsError) as err:
        check_params(apply_overrides(PARAMS, [override], check_kinds=False), SCHEMA, [override])
    assert str(err.value).startswith(f"-P {override}: ") and message in str(err.value)


def test_overrides_of_unknown_keys_are_refused_with_a_suggestion():
    with pytest.raises(ParamsError, match=r"has no key 'deepwalk\.dimm' \(did you mean 'deepwalk\.dim'\?\)"):
        apply_overrides(PARAMS, ["deepwalk.dimm=3"], check_kinds=False)
    assert apply_overrides(PARAMS, ["nav.models=[deepwalk]"], check_kinds=False)["nav"]["models"] == ["deepwalk"]


def test_errors_in_the_file_are_attributed_to_it_and_listed_together():
    bad = {**PARAMS, "seed": -1, "extract": {**PARAMS["extract"], "near_gap": "far", "typo_key": 1}}
    with pytest.raises(ParamsError) as err:
        check_params(bad, SCHEMA, [], source="params.yaml")
    text = str(err.value)
    assert "params.yaml: seed: expected an integer in [0, 4294967295], got -1" in text
    assert "params.yaml: extract.near_gap: expected a number in [0.0, 10.0], got 'far' (str)" in text
    assert "params.yaml: extract.typo_key: unknown key" in text


def test_schema_language():
    s = Section({"n": Int(min=1, nullable=True), "f": Float(min=0.0, min_open=True), "b": Bool(), "s": Str(),
                 "c": Choice("x", "y"), "l": List(Int(), min_len=1), "o": OneOf(Choice("all"), List(Str()))},
                optional=frozenset({"o"}))
    assert validate({"n": None, "f": 0.5, "b": False, "s": "a", "c": "y", "l": [3]}, s) == []
    errors = validate({"n": 0, "f": 0.0, "b": 1, "s": "", "c": "z", "l": [], "o": 5, "extra": 1}, s)
    assert [e.split(":")[0] for e in errors] == ["n", "f", "b", "s", "c", "l", "o", "extra"]
    assert validate({"n": True, "f": float("nan"), "b": True, "s": "a", "c": "x", "l": ["1"]}, s) == [
        "n: expected an integer >= 1 or null, got True (bool)",
        "f: expected a number > 0.0, got nan (float)",
        "l[0]: expected an integer, got '1' (str)",
    ]


def _ints(field, key: str):
    """Every Int field of a schema with its dotted key (list items and alternatives included)."""
    if isinstance(field, Int):
        yield key, field
    elif isinstance(field, Section):
        for name, sub in field.fields.items():
            yield from _ints(sub, f"{key}.{name}" if key else name)
    elif isinstance(field, List):
        yield from _ints(field.item, f"{key}[]")
    elif isinstance(field, OneOf):
        for option in field.options:
            yield from _ints(option, key)


def test_every_integer_param_is_bounded_on_both_sides():
    unbounded = [key for key, field in _ints(SCHEMA, "") if field.min is None or field.max is None]
    assert unbounded == []
    assert len(list(_ints(SCHEMA, ""))) > 30


@pytest.mark.parametrize("override, message", [
    ("seed=99999999999999999999999999", "seed: expected an integer in [0, 4294967295], got 99999999999999999999999999"),
    ("seed=" + "9" * 4000, "got an integer of about 4000 digits"),
    ("seed=" + "9" * 5000, "a value cannot be read"),
    ("deepwalk.num_walks=100000000", "deepwalk.num_walks: expected an integer in [1, 1000], got 100000000"),
])
def test_huge_integers_fail_in_one_line_before_any_stage(override: str, message: str):
    proc = subprocess.run([sys.executable, "-m", "pipeline", "--project", str(ROOT), "run", "train_deepwalk", "-P",
                           override], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and message in proc.stderr and len(proc.stderr) < 400, \
        proc.stderr


def test_the_engine_refuses_integers_past_64_bits_even_unbounded():
    assert validate({"n": 1 << 63}, Section({"n": Int()})) == ["n: expected a 64-bit integer, got 9223372036854775808"]
    assert validate({"n": (1 << 63) - 1}, Section({"n": Int()})) == []


def test_a_bad_override_fails_before_any_stage_runs(tmp_path: Path):
    proc = subprocess.run([sys.executable, "-m", "pipeline", "--project", str(ROOT), "run", "all", "-P",
                           "nav.step_multiple=0"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip() == \
        "error: -P nav.step_multiple=0: nav.step_multiple: expected an integer in [1, 100], got 0"
    assert "Traceback" not in proc.stderr and "running" not in proc.stderr


def test_a_remembered_check_is_redone_when_params_or_schema_change(tmp_path: Path):
    import os
    import time

    from tests.support.engine import pipeline_process

    project = tmp_path / "p"
    (project / "sch").mkdir(parents=True)
    (project / "sch" / "__init__.py").write_text("")
    (project / "sch" / "schema.py").write_text(
        "from pipeline.schema import Int, Section\nSCHEMA = Section({'n': Int(min=1)})\n")
    (project / "sch" / "registry.py").write_text("STAGES = []\n")
    (project / "pyproject.toml").write_text(
        '[project]\nname = "p"\nversion = "0"\n[tool.pipeline]\nstages = "sch.registry:STAGES"\n'
        'params-schema = "sch.schema:SCHEMA"\n')
    (project / "params.yaml").write_text("n: 3\n")
    old = time.time() - 30
    for path in project.rglob("*"):
        os.utime(path, (old, old))
    assert pipeline_process(project, "status").returncode == 0
    assert pipeline_process(project, "status").returncode == 0  # now from the remembered check
    (project / "params.yaml").write_text("n: 0\n")
    refused = pipeline_process(project, "status")
    assert refused.returncode == 2 and "n: expected an integer >= 1, got 0" in refused.stderr
    (project / "params.yaml").write_text("n: 5\n")
    for path in project.rglob("*"):
        os.utime(path, (old + 5, old + 5))  # older than the racy window, newer than before
    assert pipeline_process(project, "status").returncode == 0
    (project / "sch" / "schema.py").write_text(
        "from pipeline.schema import Int, Section\nSCHEMA = Section({'n': Int(min=10)})\n")
    refused = pipeline_process(project, "status")
    assert refused.returncode == 2 and "n: expected an integer >= 10, got 5" in refused.stderr
