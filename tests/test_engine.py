"""Engine behaviour on a throwaway 6-stage project (pipeline.testing)."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.engine import RunOptions, run
from pipeline.errors import ParamsError, ProjectError, RunLockedError
from pipeline.hashing import HashCache
from pipeline.lock import read_lock
from pipeline.project import load_project
from pipeline.status import compute_status
from pipeline.testing import write_toy_project
from tests.support.engine import clean_env

ALL = ["prepare", "split", "count", "other", "report", "summary"]


def actions(report) -> dict[str, str]:
    return {r.name: r.action for r in report.results}


def status_of(root: Path, overrides=()) -> dict:
    project = load_project(root, overrides)
    return compute_status(project, HashCache(root), read_lock(project.lock_path))


def snapshot(root: Path, skip_state: bool = False) -> dict[str, bytes]:
    """Every file under root (bytes), optionally without the engine's state dir."""
    files = {}
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root).as_posix()
        if "__pycache__" in rel or (skip_state and rel.startswith(".pipeline")):
            continue
        if path.is_file():
            files[rel] = path.read_bytes()
    return files


def outputs(root: Path) -> dict[str, bytes]:
    return {k: v for k, v in snapshot(root).items() if k.split("/")[0] in ("data", "reports", "summary.txt")}


def test_first_run_runs_everything_then_skips_fresh_stages(toy: Path):
    report = run(load_project(toy))
    assert actions(report) == {n: "ran" for n in ALL}
    assert (toy / "summary.txt").read_text() == "total 15 seed 7\n"  # (2+4+6) + 3 offsets
    assert json.loads((toy / "data/split/metrics.json").read_text()) == {"parts": 3}
    lock = read_lock(toy / "pipeline.lock")
    assert list(lock) == ALL
    assert lock["prepare"].params == {"a.scale": 2}
    assert lock["split"].params == {"b": {"offset": 1}}
    assert lock["split"].outs["data/split/"].endswith(".dir")
    # derived from the imports: the module, what it imports, and the package's __init__
    assert set(lock["count"].code) == {"toystages/__init__.py", "toystages/count.py", "toystages/common.py"}
    assert not list((toy / ".pipeline" / "tmp").iterdir())

    again = run(load_project(toy))
    assert actions(again) == {n: "fresh" for n in ALL}
    assert all(s.fresh for s in status_of(toy).values())


def test_code_change_reruns_the_stage_but_not_unaffected_downstream(toy: Path):
    run(load_project(toy))
    code = toy / "toystages" / "count.py"
    code.write_text(code.read_text() + "\n# a comment changes the hash, not the output\n")
    st = status_of(toy)
    assert st["count"].reasons == ("code toystages/count.py changed",)
    assert st["report"].reasons == ("upstream count is stale",)
    assert st["prepare"].fresh and st["other"].fresh
    report = run(load_project(toy))
    # count's output is byte-identical, so its consumers' inputs did not change.
    assert actions(report) == {"prepare": "fresh", "split": "fresh", "count": "ran", "other": "fresh",
                               "report": "fresh", "summary": "fresh"}


def test_shared_code_file_change_marks_every_stage_using_it(toy: Path):
    run(load_project(toy))
    common = toy / "toystages" / "common.py"
    common.write_text(common.read_text() + "\n# touched\n")
    assert all("code toystages/common.py changed" in s.reasons for s in status_of(toy).values())


def test_param_change_propagates_downstream_and_is_recorded(toy: Path):
    run(load_project(toy))
    st = status_of(toy, ["a.scale=3"])
    assert st["prepare"].reasons == ("param a.scale changed (2 -> 3)",)
    assert not st["summary"].fresh and st["other"].fresh
    report = run(load_project(toy, ["a.scale=3"]))
    assert actions(report) == {"prepare": "ran", "split": "ran", "count": "ran", "other": "fresh",
                               "report": "ran", "summary": "ran"}
    assert (toy / "summary.txt").read_text() == "total 21 seed 7\n"
    assert read_lock(toy / "pipeline.lock")["prepare"].params == {"a.scale": 3}
    # Without the override the recorded value differs again.
    assert status_of(toy)["prepare"].reasons == ("param a.scale changed (3 -> 2)",)


def test_param_outside_declared_keys_does_not_matter(toy: Path):
    run(load_project(toy))
    st = status_of(toy, ["a.unused=y"])
    assert all(s.fresh for s in st.values())
    st = status_of(toy, ["b.offset=5"])
    assert st["split"].reasons == ("param b.offset changed (1 -> 5)",)


def test_dep_change_reruns_its_readers(toy: Path):
    run(load_project(toy))
    (toy / "raw" / "input.txt").write_text("1\n2\n4\n")  # same size, new content
    st = status_of(toy)
    assert st["prepare"].reasons == ("dep raw/input.txt changed",)
    assert st["other"].reasons == ("dep raw/input.txt changed",)
    report = run(load_project(toy))
    assert set(actions(report).values()) == {"ran"}
    assert (toy / "summary.txt").read_text() == "total 17 seed 7\n"


def test_changed_or_missing_output_is_rebuilt(toy: Path):
    run(load_project(toy))
    good = (toy / "data/other.txt").read_bytes()
    (toy / "data/other.txt").write_text("tampered")
    shutil.rmtree(toy / "data" / "split")
    st = status_of(toy)
    assert st["other"].reasons == ("out data/other.txt changed",)
    assert st["split"].reasons == ("out data/split/ missing",)
    report = run(load_project(toy))
    assert actions(report)["other"] == "ran" and actions(report)["split"] == "ran"
    assert actions(report)["count"] == "fresh"  # the rebuilt folder has the same content
    assert (toy / "data/other.txt").read_bytes() == good
    (toy / "data/split/extra.txt").write_text("a new file inside a folder output")
    assert status_of(toy)["split"].reasons == ("out data/split/ changed",)


def test_dry_run_changes_nothing(toy: Path):
    run(load_project(toy))
    (toy / "raw" / "input.txt").write_text("5\n6\n")
    before = snapshot(toy)
    report = run(load_project(toy, ["seed=8"]), RunOptions(dry_run=True))
    assert snapshot(toy) == before
    result = {r.name: r for r in report.results}
    assert result["prepare"].action == "would run"
    assert result["prepare"].reasons == ("dep raw/input.txt changed",)
    assert result["report"].reasons == ("param seed changed (7 -> 8)", "upstream count will run",
                                        "upstream other will run")
    assert {r.action for r in report.results} == {"would run"}


def test_selection_upstream_downstream_and_force(toy: Path):
    run(load_project(toy))
    project = load_project(toy)
    fresh = {"prepare": "fresh", "split": "fresh", "count": "fresh"}
    assert actions(run(project, RunOptions(targets=("count",)))) == fresh
    forced = run(project, RunOptions(targets=("count",), force=True))
    assert actions(forced) == {"prepare": "fresh", "split": "fresh", "count": "ran"}
    down = run(project, RunOptions(targets=("split",), force=True, downstream=True))
    assert actions(down) == {"prepare": "fresh", "split": "ran", "count": "ran", "report": "ran", "summary": "ran"}
    alone = run(project, RunOptions(targets=("report",), upstream=False, force=True))
    assert actions(alone) == {"report": "ran"}
    (toy / "raw" / "input.txt").write_text("9\n")
    # A named stage pulls in its stale upstream, not unrelated stale stages.
    assert actions(run(project, RunOptions(targets=("other",)))) == {"other": "ran"}
    assert not status_of(toy)["prepare"].fresh
    assert actions(run(project, RunOptions(force=True))) == {n: "ran" for n in ALL}
    assert actions(run(project, RunOptions(targets=("other", "all"), force=True))) == {n: "ran" for n in ALL}
    with pytest.raises(ProjectError, match="no stage named 'nope'"):
        run(project, RunOptions(targets=("nope",)))


def test_exception_in_stage_leaves_old_outputs_and_lock(toy: Path, monkeypatch):
    run(load_project(toy))
    before_outs, before_lock = outputs(toy), (toy / "pipeline.lock").read_bytes()
    monkeypatch.setenv("TOY_FAIL", "split")
    report = run(load_project(toy, ["b.offset=2"]))
    assert actions(report) == {"prepare": "fresh", "split": "failed", "count": "not run", "other": "fresh",
                               "report": "not run", "summary": "not run"}
    failed = next(r for r in report.results if r.action == "failed")
    assert "failed on purpose" in failed.error
    assert outputs(toy) == before_outs
    assert (toy / "pipeline.lock").read_bytes() == before_lock
    assert not list((toy / ".pipeline" / "tmp").iterdir())
    monkeypatch.delenv("TOY_FAIL")
    assert actions(run(load_project(toy, ["b.offset=2"])))["split"] == "ran"
    assert (toy / "data/split/part-0.txt").read_text() == "4\n"


def test_keyboard_interrupt_leaves_old_outputs_and_lock(toy: Path, monkeypatch):
    run(load_project(toy))
    before_outs, before_lock = outputs(toy), (toy / "pipeline.lock").read_bytes()
    monkeypatch.setenv("TOY_INTERRUPT", "report")
    report = run(load_project(toy, ["seed=1"]))
    assert report.interrupted and actions(report)["report"] == "interrupted"
    assert actions(report)["summary"] == "not run"
    assert outputs(toy) == before_outs
    assert (toy / "pipeline.lock").read_bytes() == before_lock


def test_a_stage_refusing_its_input_fails_clearly_and_writes_nothing(toy: Path, monkeypatch):
    monkeypatch.setenv("TOY_BAD_INPUT", "prepare")
    report = run(load_project(toy))
    result = report.results[0]
    assert (result.name, result.action) == ("prepare", "failed")
    assert result.error == "raw/input.txt: stage 'prepare' cannot read it"
    assert not (toy / "data" / "prepared.txt").exists()
    assert "prepare" not in read_lock(toy / "pipeline.lock")
    # Only what depends on the failed stage is skipped; the independent branch ran.
    assert actions(report) == {"prepare": "failed", "split": "not run", "count": "not run", "other": "ran",
                               "report": "not run", "summary": "not run"}
    assert report.results[1].reasons == ("upstream prepare failed",)
    assert not report.ok


def test_stage_that_skips_a_declared_output_fails(toy: Path, monkeypatch):
    monkeypatch.setenv("TOY_SKIP_OUT", "prepare")
    report = run(load_project(toy))
    assert report.results[0].action == "failed"
    assert "without writing its declared output 'data/prepared.txt'" in report.results[0].error
    assert not (toy / "data" / "prepared.txt").exists()


def test_undeclared_param_or_output_is_refused(toy: Path):
    body = (toy / "toystages" / "other.py").read_text()
    (toy / "toystages" / "other.py").write_text(body.replace('ctx.out("data/other.txt")', 'ctx.out("data/sneaky.txt")'))
    report = run(load_project(toy), RunOptions(targets=("other",)))
    assert "not among its declared outs" in report.results[0].error
    sneaky = body.replace("out.write_text(", "ctx.param('b.offset'); out.write_text(")
    (toy / "toystages" / "other.py").write_text(sneaky)
    for mod in [m for m in sys.modules if m.startswith("toystages")]:
        del sys.modules[mod]  # in-process the old module would still be imported
    report = run(load_project(toy), RunOptions(targets=("other",)))
    assert "reads param 'b.offset', which it does not declare" in report.results[0].error


def test_bad_override_and_missing_declared_param_are_clear_errors(toy: Path):
    with pytest.raises(ParamsError, match="has no key 'a.scal'"):
        load_project(toy, ["a.scal=3"])
    with pytest.raises(ParamsError, match="expected KEY=VALUE"):
        load_project(toy, ["a.scale"])
    (toy / "params.yaml").write_text("seed: 1\na: {scale: 2}\n")
    with pytest.raises(ParamsError, match="stage 'split' declares param 'b'"):
        load_project(toy)


def _start_sleeper(toy: Path, stage: str, seconds: str = "60", *args: str) -> tuple[subprocess.Popen, Path]:
    marker = toy.parent / f"started-{stage}"
    marker.unlink(missing_ok=True)
    env = clean_env(TOY_SLEEP=stage, TOY_MARKER=str(marker), TOY_SLEEP_SECONDS=seconds)
    proc = subprocess.Popen([sys.executable, "-m", "pipeline", "-q", "run", *args], cwd=toy, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 30
    while not marker.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"sleeper never started: {proc.communicate()}")
        time.sleep(0.05)
    return proc, marker


def test_sigkill_mid_stage_leaves_old_outputs_and_lock_and_next_run_redoes_it(toy: Path):
    run(load_project(toy))
    (toy / "raw" / "input.txt").write_text("4\n5\n6\n")
    before_outs, before_lock = outputs(toy), (toy / "pipeline.lock").read_bytes()
    proc, _ = _start_sleeper(toy, "split")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    # prepare finished before the kill and is installed; split was cut mid-write.
    assert (toy / "data/prepared.txt").read_text() == "8\n10\n12\n"
    after = outputs(toy)
    assert {k: v for k, v in after.items() if k != "data/prepared.txt"} == \
           {k: v for k, v in before_outs.items() if k != "data/prepared.txt"}
    lock = read_lock(toy / "pipeline.lock")
    assert lock["split"] == read_lock_bytes(before_lock, toy)["split"]
    assert (toy / ".pipeline/tmp/split/new/data/split/part-0.txt").read_text() == "half-written"
    assert status_of(toy)["split"].reasons == ("dep data/prepared.txt changed",)
    report = run(load_project(toy))
    assert actions(report)["split"] == "ran" and actions(report)["prepare"] == "fresh"
    assert not (toy / ".pipeline/tmp/split").exists()
    assert (toy / "summary.txt").read_text() == "total 33 seed 7\n"


def read_lock_bytes(data: bytes, tmp: Path):
    path = tmp.parent / "old.lock"
    path.write_bytes(data)
    return read_lock(path)


@pytest.mark.slow
def test_concurrent_run_is_refused_or_waits(toy: Path):
    proc, _ = _start_sleeper(toy, "prepare", "2.5")
    try:
        with pytest.raises(RunLockedError, match="already running"):
            run(load_project(toy))
        t0 = time.monotonic()
        report = run(load_project(toy), RunOptions(wait=True))
        assert time.monotonic() - t0 > 0.5  # it queued behind the other run
        # The other run did all the work; the waiting one found everything fresh.
        assert actions(report) == {n: "fresh" for n in ALL}
    finally:
        proc.kill()
        proc.wait()


def test_half_swapped_folder_output_is_restored_at_next_run(toy: Path):
    run(load_project(toy))
    good = outputs(toy)
    # As if killed between parking the old folder and moving the new one in.
    parked = toy / ".pipeline/tmp/split/old/data/split"
    parked.parent.mkdir(parents=True)
    os.replace(toy / "data/split", parked)
    report = run(load_project(toy))
    assert actions(report) == {n: "fresh" for n in ALL}
    assert outputs(toy) == good


def test_two_projects_with_the_same_stage_package_in_one_process(tmp_path: Path):
    a = write_toy_project(tmp_path / "a")
    b = write_toy_project(tmp_path / "b")
    (b / "raw" / "input.txt").write_text("10\n")
    run(load_project(a))
    run(load_project(b))
    assert (a / "summary.txt").read_text() == "total 15 seed 7\n"
    assert (b / "summary.txt").read_text() == "total 21 seed 7\n"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_or_sigterm_of_a_whole_process_run_cleans_up(toy: Path, sig):
    run(load_project(toy))
    (toy / "raw" / "input.txt").write_text("4\n5\n6\n")
    proc, _ = _start_sleeper(toy, "split")
    os.kill(proc.pid, sig)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert b"split: interrupted" in err
    assert (toy / "data/split/part-0.txt").read_text() == "3\n"  # the old output
    assert not (toy / ".pipeline/tmp/split").exists()  # cleaned on the way out
    assert status_of(toy)["split"].reasons == ("dep data/prepared.txt changed",)


def _forget_toy_modules() -> None:
    """In-process, an edited stage module would otherwise still be the imported one."""
    for mod in [m for m in sys.modules if m.startswith("toystages")]:
        del sys.modules[mod]


def test_undeclared_dep_and_undeclared_file_opens_are_refused(toy: Path):
    run(load_project(toy))
    before = outputs(toy)
    other = toy / "toystages" / "other.py"
    body = other.read_text()
    other.write_text(body.replace('ctx.dep("raw/input.txt")', 'ctx.dep("data/prepared.txt")'))
    _forget_toy_modules()
    report = run(load_project(toy), RunOptions(targets=("other",), force=True))
    assert "reads 'data/prepared.txt', which is not among its declared deps" in report.results[0].error
    # Opening a project file around ctx.dep() is caught too, by the engine's open check.
    other.write_text(body.replace('ctx.dep("raw/input.txt").read_text()', '(ctx.root / "params.yaml").read_text()'))
    _forget_toy_modules()
    report = run(load_project(toy), RunOptions(targets=("other",), force=True))
    assert report.results[0].action == "failed"
    assert "opened 'params.yaml', which it does not declare" in report.results[0].error
    assert outputs(toy) == before  # nothing replaced
    # Declared data files, the stage's own code and files outside the project are fine.
    (toy / "toystages" / "words.txt").write_text("data\n")
    registry = toy / "toystages" / "registry.py"
    registry.write_text(registry.read_text().replace(
        'outs=("data/other.txt",)', 'outs=("data/other.txt",), data=("toystages/words.txt",)'))
    other.write_text(body.replace(
        'out.write_text(ctx.dep("raw/input.txt").read_text().upper())',
        'import tempfile\n    tempfile.TemporaryFile().close()\n'
        '    out.write_text((ctx.root / "toystages/words.txt").read_text() + ctx.dep("raw/input.txt").read_text())'))
    _forget_toy_modules()
    report = run(load_project(toy), RunOptions(targets=("other",), force=True))
    assert report.results[0].action == "ran", report.results[0].error
    assert (toy / "data/other.txt").read_text() == "data\n1\n2\n3\n"
