"""ctx.map and the choice of executor, without Ray (tests/test_ray_executor.py runs Ray)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from kg.errors import InputError
from pipeline.executor import ExecutorChoice, ExecutorError, LocalExecutor, choose_executor
from pipeline.executors import open_executor
from pipeline.stage import StageContext
from tests.support.engine import clean_env
from tests.support.mapped import Counted, dies_on, fails_on, refuses, scaled, where


def context(tmp_path: Path) -> StageContext:
    return StageContext(tmp_path, {}, {})


@pytest.mark.parametrize("workers", [1, 4])
def test_map_gives_results_in_item_order(tmp_path, workers):
    items = list(range(8))
    got = context(tmp_path).map(scaled, items, shared={"factor": 3, "delay": 0.05}, workers=workers)
    assert got == [3 * i for i in items]


def test_map_wraps_progress_and_accepts_any_iterable(tmp_path):
    seen: list[int] = []

    def progress(results):
        for r in results:
            seen.append(r)
            yield r

    got = context(tmp_path).map(scaled, iter([2, 1]), shared={"factor": 10}, workers=2, progress=progress)
    assert got == seen == [20, 10]


def test_map_raises_the_items_own_error(tmp_path):
    with pytest.raises(ValueError, match="item 2 is bad"):
        context(tmp_path).map(fails_on, range(4), shared={"bad": 2}, workers=2)


def test_map_wants_a_module_level_function(tmp_path):
    def inner(item: int) -> int:
        return item

    for fn in (lambda item: item, inner):
        with pytest.raises(ExecutorError, match="module-level function"):
            context(tmp_path).map(fn, [1])


def test_processes_keep_item_order_and_get_the_shared_inputs_once_each(tmp_path):
    got = context(tmp_path).map(where, range(12), shared={"box": Counted(3)}, workers=2, processes=True)
    assert [value for value, _, _ in got] == [3 * i for i in range(12)]
    pids = {pid for _, pid, _ in got}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2  # other processes, at most `workers` of them
    assert {loads for _, _, loads in got} == {1}  # unpickled once per process, not once per item


def test_one_worker_or_one_item_runs_here_even_with_processes(tmp_path):
    for items, workers in (([1, 2], 1), ([5], 4)):
        got = context(tmp_path).map(where, items, shared={"box": Counted(2)}, workers=workers, processes=True)
        assert [v for v, _, _ in got] == [2 * i for i in items] and {p for _, p, _ in got} == {os.getpid()}


def test_process_errors_reach_the_stage_as_themselves(tmp_path):
    with pytest.raises(ValueError, match="item 2 is bad"):
        context(tmp_path).map(fails_on, range(4), shared={"bad": 2}, workers=2, processes=True)
    with pytest.raises(InputError, match="scene 1: bad input"):
        context(tmp_path).map(refuses, range(4), shared={"bad": 1}, workers=2, processes=True)


def test_a_process_killed_mid_map_fails_it_clearly(tmp_path):
    with pytest.raises(ExecutorError, match="a process of the local pool died .* tests.support.mapped.dies_on"):
        context(tmp_path).map(dies_on, range(6), shared={"bad": 3}, workers=2, processes=True)
    assert context(tmp_path).map(dies_on, range(3), shared={"bad": -1}, workers=2, processes=True) == [0, 1, 2]


def test_unpicklable_shared_inputs_are_named(tmp_path):
    with pytest.raises(ExecutorError, match="the shared inputs cannot be sent to other processes"):
        context(tmp_path).map(scaled, [1, 2], shared={"factor": lambda: 1}, workers=2, processes=True)


def test_choice_defaults_environment_and_command_line():
    one = {"PIPELINE_WORKERS": "1"}
    assert choose_executor(environ=one) == ExecutorChoice("local")
    assert choose_executor(environ={**one, "PIPELINE_EXECUTOR": "ray"}) == ExecutorChoice("ray")
    env = {**one, "PIPELINE_EXECUTOR": "ray", "PIPELINE_RAY_ADDRESS": "10.0.0.5:6379"}
    assert choose_executor(environ=env) == ExecutorChoice("ray", "10.0.0.5:6379")
    assert choose_executor("local", environ=env) == ExecutorChoice("local")  # the command line wins
    assert choose_executor(address="h:1", environ=one) == ExecutorChoice("ray", "h:1")  # an address means ray
    assert choose_executor(environ={**one, "PIPELINE_RAY_ADDRESS": "h:1"}) == ExecutorChoice("local")


def test_workers_come_from_the_command_line_the_environment_or_the_machine():
    assert choose_executor(workers=3, environ={"PIPELINE_WORKERS": "2"}).workers == 3
    assert choose_executor(environ={"PIPELINE_WORKERS": "2"}).workers == 2
    assert choose_executor(environ={}).workers == len(os.sched_getaffinity(0))


@pytest.mark.parametrize(("kind", "address", "env", "message"), [
    ("nope", None, {}, "--executor: unknown executor 'nope'"),
    (None, None, {"PIPELINE_EXECUTOR": "dask"}, "PIPELINE_EXECUTOR: unknown executor 'dask'"),
    ("local", "h:1", {}, "--address h:1 is for the ray executor"),
    ("ray", "no-port", {}, "--address: 'no-port' is not a Ray cluster address HOST:PORT"),
    (None, None, {"PIPELINE_EXECUTOR": "ray", "PIPELINE_RAY_ADDRESS": "h:99999"}, "PIPELINE_RAY_ADDRESS: 'h:99999'"),
    (None, None, {"PIPELINE_WORKERS": "two"}, "PIPELINE_WORKERS: 'two' is not a number of workers"),
    (None, None, {"PIPELINE_WORKERS": "0"}, "PIPELINE_WORKERS: 0 workers: expected 1 to 256"),
])
def test_bad_choices_name_what_set_them(kind, address, env, message):
    env = {"PIPELINE_WORKERS": "1", **env}
    with pytest.raises(ExecutorError, match=message.replace("(", r"\(")):
        choose_executor(kind, address, environ=env)


def test_local_is_the_default_executor(tmp_path):
    assert isinstance(open_executor(ExecutorChoice(), tmp_path), LocalExecutor)


def _pipeline_without_ray(project: Path, *args: str, **env: str) -> subprocess.CompletedProcess[str]:
    # sys.modules["ray"] = None: Python's own way of a package that is not installed.
    code = "import sys; sys.modules['ray'] = None; from pipeline.cli import main; main(sys.argv[1:])"
    return subprocess.run([sys.executable, "-c", code, "--project", str(project), *args],
                          env=clean_env(**env), capture_output=True, text=True, timeout=120)


def test_ray_executor_without_ray_says_how_to_install_it(toy: Path):
    for args, env in ((("run", "--executor", "ray"), {}), (("run",), {"PIPELINE_EXECUTOR": "ray"})):
        proc = _pipeline_without_ray(toy, *args, **env)
        assert proc.returncode == 2, proc.stderr
        assert "needs Ray, which is not installed: pip install '.[ray]'" in proc.stderr
    assert not (toy / "pipeline.lock").exists()  # refused before any stage ran
    assert _pipeline_without_ray(toy, "run").returncode == 0  # the default needs no Ray


def test_bad_executor_on_the_command_line_and_in_the_environment(toy: Path):
    base = [sys.executable, "-m", "pipeline", "--project", str(toy), "run"]
    click = subprocess.run([*base, "--executor", "spark"], env=clean_env(), capture_output=True, text=True,
                           timeout=60)
    assert click.returncode == 2 and "spark" in click.stderr
    fast = subprocess.run(base, env=clean_env(PIPELINE_EXECUTOR="spark"), capture_output=True, text=True, timeout=60)
    assert fast.returncode == 2 and "PIPELINE_EXECUTOR: unknown executor 'spark'" in fast.stderr


def test_a_ray_version_mismatch_names_both_versions():
    """Ray's own version check (its message over six lines) becomes one line with both pairs."""
    pytest.importorskip("ray")
    import platform

    import ray
    from ray._private.utils import check_version_info

    from pipeline.ray_executor import connect_error

    with pytest.raises(RuntimeError) as raised:
        check_version_info({"ray_version": "2.40.0", "python_version": "3.10.12"}, "127.0.0.1:6379")
    line = connect_error("127.0.0.1:6379", raised.value)
    assert "\n" not in line
    assert "the cluster runs Ray 2.40.0 on Python 3.10.12" in line
    assert f"this process Ray {ray.__version__} on Python {platform.python_version()}" in line
    assert "pip install 'ray==2.40.0'" in line


GUARDED = """
import os, sys
from pathlib import Path
from pipeline.ray_executor import RayExecutor
root = Path(sys.argv[1])
ex = RayExecutor("127.0.0.1:6379", root)
ex._start_guard()
(root / ".pipeline" / "tmp" / "visibility" / "new").mkdir(parents=True)
(root / ".pipeline" / "tmp" / "visibility" / "new" / "part.parquet").write_bytes(b"half")
if sys.argv[2] == "dies":
    os._exit(1)  # as Ray ends a driver that lost its node: no Python cleanup runs
ex._stop_guard()
"""


@pytest.mark.parametrize("how", ["dies", "closes"])
def test_the_guard_of_a_ray_driver_speaks_and_cleans_up_only_when_it_dies(toy: Path, how: str):
    proc = subprocess.run([sys.executable, "-c", GUARDED, str(toy), how], env=clean_env(), capture_output=True,
                          text=True, timeout=60)
    tmp = toy / ".pipeline" / "tmp" / "visibility"
    if how == "dies":
        assert proc.returncode == 1
        assert proc.stderr.strip().splitlines() == [
            f"error: Ray ended this `pipeline` process (PID {proc.stderr.split('PID ')[1].split(')')[0]}) while "
            "running visibility: it lost its node at 127.0.0.1:6379 (the head was killed or went away); the stage "
            "failed, none of its outputs was replaced and its temporary outputs were removed"]
        assert not tmp.exists()
    else:
        assert proc.returncode == 0 and proc.stderr == "" and (tmp / "new" / "part.parquet").exists()
