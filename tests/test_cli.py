"""The `pipeline` command line, in-process (click's runner) and as whole processes."""
from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from pipeline.cli import cli
from pipeline.testing import write_toy_project
from tests.support.engine import clean_env

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("numpy", "torch", "pandas", "pyarrow", "scipy", "networkx", "gensim", "matplotlib")


@pytest.fixture(autouse=True)
def _keep_logging():
    """The CLI configures the root logger; give pytest its own back afterwards."""
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


def invoke(toy: Path, *args: str, env: dict[str, str] | None = None):
    return CliRunner().invoke(cli, ["--project", str(toy), *args], env=env, catch_exceptions=False)


def test_status_exit_codes_and_reasons(toy: Path):
    stale = invoke(toy, "status")
    assert stale.exit_code == 1
    assert "prepare: stale\n    never run\n" in stale.output
    assert "6 of 6 stages stale" in stale.output
    ran = invoke(toy, "run", "all")
    assert ran.exit_code == 0, ran.output
    fresh = invoke(toy, "status")
    assert fresh.exit_code == 0 and "everything is fresh" in fresh.output
    (toy / "raw" / "input.txt").write_text("7\n")
    listed = invoke(toy, "status", "--json", "prepare", "summary")
    assert listed.exit_code == 1
    assert json.loads(listed.stdout) == {
        "prepare": {"fresh": False, "reasons": ["dep raw/input.txt changed"]},
        "summary": {"fresh": False, "reasons": ["upstream report is stale"]},
    }
    over = invoke(toy, "status", "report", "-P", "seed=9")
    assert "param seed changed (7 -> 9)" in over.output


def test_run_prints_a_timing_table_and_quiet_hides_it(toy: Path):
    result = invoke(toy, "run")
    assert result.exit_code == 0
    assert "running prepare (never run)" in result.stderr  # progress goes to stderr
    lines = result.stdout.splitlines()
    assert lines[0].split() == ["stage", "result", "seconds"]
    assert [line.split()[:2] for line in lines[2:8]] == [[n, "ran"] for n in
                                                          ["prepare", "split", "count", "other", "report", "summary"]]
    assert lines[8].startswith("total")
    quiet = invoke(toy, "-q", "run")
    assert quiet.exit_code == 0 and quiet.output == ""


def test_run_dry_run_and_overrides_are_recorded(toy: Path):
    invoke(toy, "run")
    dry = invoke(toy, "run", "--dry-run", "-P", "b.offset=4")
    assert dry.exit_code == 0
    assert "would run split: param b.offset changed (1 -> 4)" in dry.output
    assert "fresh     prepare" in dry.output and "nothing was changed" in dry.output
    assert "offset: 1" in (toy / "pipeline.lock").read_text()
    assert invoke(toy, "run", "-P", "b.offset=4").exit_code == 0
    assert "offset: 4" in (toy / "pipeline.lock").read_text()


def test_failing_stage_exits_1_with_a_clear_message(toy: Path):
    result = CliRunner().invoke(cli, ["--project", str(toy), "run"], env=clean_env(TOY_BAD_INPUT="count"))
    assert result.exit_code == 1
    assert "stage count failed: raw/input.txt: stage 'count' cannot read it" in result.output
    assert "Traceback" not in result.output
    table = {line.split()[0]: line.split()[1] for line in result.stdout.splitlines()[2:8]}
    assert table == {"prepare": "ran", "split": "ran", "count": "failed", "other": "ran", "report": "not",
                     "summary": "not"}


def test_usage_errors_exit_2(toy: Path, tmp_path: Path):
    unknown = invoke(toy, "run", "nope")
    assert unknown.exit_code == 2 and "no stage named 'nope'" in unknown.output
    bad_key = invoke(toy, "params", "-P", "a.nope=1")
    assert bad_key.exit_code == 2 and "has no key 'a.nope'" in bad_key.output
    empty = tmp_path / "empty"
    empty.mkdir()
    nowhere = invoke(empty, "status")
    assert nowhere.exit_code == 2 and "needs params.yaml and pyproject.toml" in nowhere.output
    (toy / "pyproject.toml").write_text("[tool.pipeline]\nstages = 'nomodule.registry:STAGES'\n")
    broken = invoke(toy, "status")
    assert broken.exit_code == 2 and "cannot import module 'nomodule.registry'" in broken.output


def test_dag_text_and_dot(toy: Path):
    text = invoke(toy, "dag").stdout.splitlines()
    assert text[0].split() == ["prepare", "(source)"]
    assert text[4].split() == ["report", "<-", "count,", "other"]
    dot = invoke(toy, "dag", "--dot").output
    assert dot.startswith("digraph pipeline {") and '"split" -> "count";' in dot and dot.rstrip().endswith("}")


def test_params_prints_effective_values(toy: Path):
    whole = invoke(toy, "params", "-P", "a.scale=5")
    assert "a:\n  scale: 5\n" in whole.output
    refused = invoke(toy, "params", "-P", "a.scale=[1, 2]")
    assert refused.exit_code == 2 and "-P a.scale=[1, 2]" in refused.output and "same kind (a number)" in refused.output
    key = invoke(toy, "params", "b.offset", "seed", "-P", "seed=3")
    assert key.stdout == "b.offset: 1\nseed: 3\n"
    missing = invoke(toy, "params", "b.nope")
    assert missing.exit_code == 2 and "has no key 'b.nope'" in missing.output


def test_dvc_command_writes_and_checks(toy: Path):
    assert invoke(toy, "dvc", "--check").exit_code == 1
    assert invoke(toy, "dvc").output.startswith("wrote")
    assert invoke(toy, "dvc", "--check").exit_code == 0
    assert "cmd: pipeline run summary --force --no-upstream" in (toy / "dvc.yaml").read_text()


def test_registered_commands_load_on_use_and_absent_ones_say_so(toy: Path):
    help_text = invoke(toy, "--help").output
    assert "toy-hello" in help_text and "ghost" in help_text
    hello = invoke(toy, "toy-hello", "you")
    assert hello.exit_code == 0 and hello.output == f"hello you from {toy.name}\n"
    ghost = invoke(toy, "ghost", "--anything")
    assert ghost.exit_code == 1 and "command 'ghost' is not available" in ghost.output
    assert "toystages.no_such_module" in ghost.output
    # Outside a project only the engine's own commands exist.
    alone = CliRunner().invoke(cli, ["--project", str(toy.parent), "--help"])
    assert "toy-hello" not in alone.output and "status" in alone.output


def _modules_after(argv: list[str], cwd: Path) -> dict:
    code = (
        "import sys, json\n"
        "from pipeline.cli import main\n"
        f"try:\n    main({argv!r})\nexcept SystemExit as e:\n    code = e.code\n"
        "print(json.dumps({'code': code, 'modules': sorted(m for m in sys.modules)}))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=clean_env(), capture_output=True, text=True,
                          timeout=60)
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_no_op_path_imports_no_heavy_library(toy: Path):
    assert invoke(toy, "run").exit_code == 0
    # Age the inputs past the caches' racy window, as after any pause, then warm the caches.
    old = time.time() - 60
    for path in [p for p in toy.rglob("*") if p.is_file() and ".pipeline" not in p.parts]:
        os.utime(path, (old, old))
    assert _modules_after(["status"], toy)["code"] in (0, None)
    for argv in (["status"], ["run", "all"], ["--help"]):
        result = _modules_after(argv, toy)
        assert result["code"] in (0, None), argv
        heavy = [m for m in result["modules"] if m.split(".")[0] in HEAVY]
        assert heavy == [], (argv, heavy)
        assert not any(m.startswith("pipeline.commands.") for m in result["modules"]), argv
        if argv != ["--help"]:
            # Unchanged params.yaml / pipeline.lock / pyproject.toml come from the parse cache,
            # and plain status/run are parsed without click.
            assert not [m for m in result["modules"] if m.split(".")[0] in ("yaml", "tomllib", "click")], argv
    # The real project's registry and registered commands must keep these light, too.
    for argv in (["status"], ["--help"]):
        real = _modules_after(argv, ROOT)
        assert [m for m in real["modules"] if m.split(".")[0] in HEAVY] == [], argv


def test_python_dash_m_and_root_discovery_from_a_subfolder(toy: Path):
    sub = toy / "raw"
    proc = subprocess.run([sys.executable, "-m", "pipeline", "dag"], cwd=sub, env=clean_env(), capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split()[0] == "prepare"


def _process(args: list[str], cwd: Path, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipeline", *args], cwd=cwd, env=clean_env(**env), capture_output=True,
                          text=True, timeout=60)


@pytest.mark.parametrize("args", [
    ["status"], ["status", "count", "other"], ["-q", "status"], ["status", "nope"], ["run", "nope"],
])
def test_fast_path_and_click_path_agree(toy: Path, args):
    """`pipeline status`/`run` without options skip click; the result must be the same."""
    assert invoke(toy, "run").exit_code == 0
    (toy / "raw" / "input.txt").write_text("8\n")
    fast = _process(["--project", str(toy), *args], toy)
    slow = CliRunner().invoke(cli, ["--project", str(toy), *args])
    assert (fast.returncode, fast.stdout, fast.stderr.strip()) == (slow.exit_code, slow.stdout, slow.stderr.strip())


def test_fast_path_run_matches_click_run(tmp_path: Path):
    a, b = write_toy_project(tmp_path / "a"), write_toy_project(tmp_path / "b")
    fast = _process(["run", "count"], a)
    slow = CliRunner().invoke(cli, ["--project", str(b), "run", "count"])
    assert fast.returncode == slow.exit_code == 0
    assert [line.split()[:2] for line in fast.stdout.splitlines()[:5]] == \
           [line.split()[:2] for line in slow.stdout.splitlines()[:5]]
    assert (a / "pipeline.lock").read_text() == (b / "pipeline.lock").read_text()
    failing = _process(["run"], a, TOY_BAD_INPUT="report")
    assert failing.returncode == 1
    assert "stage report failed: raw/input.txt: stage 'report' cannot read it" in failing.stderr


def test_version_and_did_you_mean_for_stages(toy: Path):
    version = invoke(toy, "--version")
    assert version.exit_code == 0 and version.output.startswith("pipeline, from ")
    typo = invoke(toy, "run", "sumary")
    assert typo.exit_code == 2 and "no stage named 'sumary' (did you mean 'summary'?)" in typo.output


def test_a_registered_command_that_changes_an_output_holds_the_run_lock(toy: Path, capsys):
    from pipeline.cli_app import run_click
    from pipeline.engine import root_lock

    assert invoke(toy, "run").exit_code == 0
    with root_lock(toy):
        code = run_click(["--project", str(toy), "toy-touch"])
    assert code == 2 and "another `pipeline run` is already running" in capsys.readouterr().err
    assert (toy / "data" / "other.txt").read_text() != "touched\n"
    assert invoke(toy, "toy-touch").exit_code == 0
    assert invoke(toy, "status").exit_code == 1  # the engine sees the hand-made change
