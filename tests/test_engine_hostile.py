"""The engine under hostile state and input: its own caches edited or damaged, its
state folder replaced, params.yaml with a duplicate key, undecodable bytes on the
command line. Each case: one line naming what is wrong (or, for a cache, no error at
all: a bad cache is only slower), no traceback, nothing changed or left behind."""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

from pipeline.codedeps import CACHE_VERSION, PackageVersions
from pipeline.testing import write_toy_project
from tests.support.engine import clean_env, pipeline_process

CACHES = ("parsed.json", "codedeps.json", "state.json")


def _age(root: Path) -> None:
    """Every file of the project written a minute ago (outside the caches' racy window)."""
    past = time.time() - 60
    for path in root.rglob("*"):
        if path.is_file():
            os.utime(path, (past, past))


@pytest.fixture
def toy(tmp_path: Path) -> Path:
    root = write_toy_project(tmp_path / "toy")
    _age(root)
    assert pipeline_process(root, "run").returncode == 0
    assert pipeline_process(root, "status").returncode == 0  # the no-op path fills parsed.json too
    return root


def _outputs(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and ".pipeline" not in p.parts}


def _retype(data: dict, how: str) -> dict:
    for name, section in list(data.items()):
        if isinstance(section, dict) and section:
            if how == "entry":
                data[name] = {key: 5 for key in section}
            elif how == "section":
                data[name] = 5
            else:  # an entry of the right outer shape holding the wrong types
                data[name] = {key: ([None, "x", {}, 5] if isinstance(v, list) else {"stat": 5, "data": {}})
                              for key, v in section.items()}
    return data


@pytest.mark.parametrize("how", ["entry", "section", "inner"])
@pytest.mark.parametrize("cache", CACHES)
@pytest.mark.slow
def test_a_wrongly_typed_cache_entry_is_only_slower(toy: Path, cache: str, how: str):
    path = toy / ".pipeline" / cache
    data = json.loads(path.read_text())
    before = _outputs(toy)
    path.write_text(json.dumps(_retype(data, how)))
    for args in (("status",), ("status", "--json"), ("run",), ("dag",), ("run", "--dry-run")):
        proc = pipeline_process(toy, *args)
        assert proc.returncode == 0 and "Traceback" not in proc.stderr, (args, proc.stdout, proc.stderr)
        assert "fresh" in proc.stdout or args[0] != "status", proc.stdout
    assert _outputs(toy) == before
    # ... and the cache is whole again after a command that saves it.
    _age(toy)
    assert pipeline_process(toy, "status").returncode == 0
    assert json.loads(path.read_text()) != _retype(json.loads(path.read_text()), how)


def test_a_parsed_value_edited_in_the_cache_is_parsed_again(toy: Path):
    path = toy / ".pipeline" / "parsed.json"
    data = json.loads(path.read_text())
    params = next(k for k in data["files"] if k.endswith("params.yaml"))
    data["files"][params]["data"]["seed"] = 8  # the stat still matches params.yaml
    path.write_text(json.dumps(data))
    proc = pipeline_process(toy, "params", "seed")
    assert proc.returncode == 0 and proc.stdout.strip() == "seed: 7"
    assert pipeline_process(toy, "status").returncode == 0  # and seed=8 was not taken for a change


@pytest.mark.slow
def test_a_wrongly_typed_package_entry_is_looked_up_again(tmp_path: Path):
    cache = tmp_path / "packages.json"
    key = PackageVersions._environment_key()
    for bad in (5, "x", [1, 2], ["pyyaml"], {"a": 1}):
        cache.write_text(json.dumps({"version": CACHE_VERSION, "key": key, "modules": {"yaml": bad}}))
        assert "PyYAML" in {d.lower().replace("pyyaml", "PyYAML") for d in
                            PackageVersions(cache).versions(("yaml",))}
    cache.write_text(json.dumps({"version": CACHE_VERSION, "key": key, "modules": 5}))
    assert PackageVersions(cache).versions(("yaml",))


def test_a_file_where_the_state_folder_has_tmp_fails_in_one_line(toy: Path):
    tmp = toy / ".pipeline" / "tmp"
    if tmp.is_dir():
        tmp.rmdir()
    tmp.write_text("not a folder")
    before = _outputs(toy)
    proc = pipeline_process(toy, "run", "report", "--force")
    assert proc.returncode != 0 and "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if "error" in line]
    assert lines and str(tmp) in lines[0] and "not a folder" in lines[0], proc.stderr
    assert _outputs(toy) == before and tmp.read_text() == "not a folder"


def test_a_duplicate_key_in_params_yaml_names_both_lines(toy: Path):
    params = toy / "params.yaml"
    text = params.read_text()
    params.write_text(text + "seed: 34\n")
    first = 1 + next(i for i, line in enumerate(text.splitlines()) if line.startswith("seed:"))
    last = len(text.splitlines()) + 1
    before = _outputs(toy)
    for args in (("status",), ("run",), ("params",)):
        proc = pipeline_process(toy, *args)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        assert "duplicate key 'seed'" in proc.stderr and f"line {first}" in proc.stderr \
            and f"line {last}" in proc.stderr and str(params) in proc.stderr, proc.stderr
    assert _outputs(toy) == before


def test_a_duplicate_nested_key_is_refused_too(toy: Path):
    params = toy / "params.yaml"
    params.write_text(params.read_text().replace("b:\n", "  scale: 3\nb:\n"))
    proc = pipeline_process(toy, "status")
    assert proc.returncode == 2 and "duplicate key 'a.scale'" in proc.stderr, proc.stderr


def test_a_non_utf8_override_fails_in_one_line(toy: Path):
    import subprocess
    import sys

    before = _outputs(toy)
    proc = subprocess.run([sys.executable, "-m", "pipeline", "--project", str(toy), "run", "-P", b"seed=\xff"],
                          env=clean_env(), capture_output=True)
    err = proc.stderr.decode("utf-8", "replace")
    assert proc.returncode == 2 and "Traceback" not in err, err
    assert "-P" in err and "UTF-8" in err and len(err.strip().splitlines()) == 1, err
    assert _outputs(toy) == before


@pytest.mark.parametrize("switch, message", [
    ("TOY_DISK_FULL", "split: no space left on the device"),
    ("TOY_HUGE", "split: ran out of memory (MemoryError)"),
])
def test_a_stage_out_of_disk_or_memory_fails_in_one_line_and_keeps_its_outputs(toy: Path, switch: str, message: str):
    before = _outputs(toy)
    lock = (toy / "pipeline.lock").read_text()
    proc = pipeline_process(toy, "run", "split", "--force", env=clean_env(**{switch: "split"}))
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert message in proc.stderr and "old outputs and lock entry are unchanged" in proc.stderr, proc.stderr
    assert _outputs(toy) == before and (toy / "pipeline.lock").read_text() == lock
    assert not (toy / ".pipeline" / "tmp" / "split").exists()
    assert pipeline_process(toy, "status").returncode == 0


@pytest.mark.parametrize("how", ["symlink from outside", "/proc/self/cwd"])
def test_the_open_check_follows_links_into_the_project(toy: Path, tmp_path: Path, how: str):
    link = tmp_path / "outside-link"
    link.symlink_to(toy / "params.yaml")
    path = str(link) if how == "symlink from outside" else "/proc/self/cwd/params.yaml"
    other = toy / "toystages" / "other.py"
    other.write_text(other.read_text().replace('ctx.dep("raw/input.txt").read_text()', f'open({path!r}).read()'))
    before = _outputs(toy)
    proc = pipeline_process(toy, "run", "other", cwd=toy)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert f"opened 'params.yaml' (through {path}), which it does not declare" in proc.stderr, proc.stderr
    assert _outputs(toy) == {**before, "toystages/other.py": other.read_bytes()}
    # A link out of the project to a file outside it is no project file.
    (tmp_path / "words.txt").write_text("outside\n")
    link.unlink()
    link.symlink_to(tmp_path / "words.txt")
    other.write_text(other.read_text().replace(f'open({path!r}).read()', f'open({str(link)!r}).read()'))
    proc = pipeline_process(toy, "run", "other", cwd=toy)
    assert proc.returncode == 0, proc.stderr
    assert (toy / "data" / "other.txt").read_text() == "OUTSIDE\n"
