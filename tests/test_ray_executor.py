"""The ray executor on a real two-node Ray cluster on this machine (loopback only).

The cluster (tests/support/ray_cluster.py) runs in a private network namespace with
only 127.0.0.1; the `pipeline` processes that drive it run there too. On the real
8-scene iTHOR subset of tests/test_e2e.py: `visibility` and `nav_eval` on Ray give
the bytes of a local run (nav_eval's on the local process pool); a Ray worker killed
mid-stage is retried and the bytes stay the same; the head killed mid-stage fails the
stage with the address named, and the previous outputs and the lock stay as they were.
Skipped without Ray or network namespaces.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")

from tests.support.e2e import artifact_hashes, copy_warm  # noqa: E402
from tests.support.engine import clean_env  # noqa: E402
from tests.support.ray_cluster import LoopbackCluster, LoopbackNet, free_port, namespaces_available  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.timeout(420)]

WHY_NOT = namespaces_available()
if WHY_NOT:
    pytest.skip(f"a loopback Ray cluster needs a private network namespace: {WHY_NOT}", allow_module_level=True)

MAPPED = ("data/visibility/", "artifacts/nav_eval/")


def sight_hashes(project: Path) -> dict[str, str]:
    """The outputs of the stages that map their scenes."""
    return {k: v for k, v in artifact_hashes(project).items() if k.startswith(MAPPED)}


def pipeline_argv(project: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "pipeline", "--project", str(project), *args]


def run_in(net: LoopbackNet | LoopbackCluster, project: Path, *args: str, timeout: float = 300,
           **env: str) -> subprocess.CompletedProcess[str]:
    """`pipeline ARGS` as a process inside the cluster's namespace."""
    environ = net.environ(clean_env(XDG_CACHE_HOME=str(project.parent / "cache"), **env))
    return subprocess.run(net.command(pipeline_argv(project, *args)), env=environ, capture_output=True, text=True,
                          timeout=timeout)


def start_in(net: LoopbackCluster, project: Path, *args: str, **env: str) -> subprocess.Popen[str]:
    environ = net.environ(clean_env(XDG_CACHE_HOME=str(project.parent / "cache"), **env))
    return subprocess.Popen(net.command(pipeline_argv(project, *args)), env=environ, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def ok(proc: subprocess.CompletedProcess[str]) -> subprocess.CompletedProcess[str]:
    assert proc.returncode == 0, f"exit {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
    return proc


def wait_for_task(cluster: LoopbackCluster, proc: subprocess.Popen[str], timeout: float = 120) -> list[int]:
    """The worker PIDs running a task of this run, as soon as there is one."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        running = cluster.running_tasks()
        if running:
            return running
        assert proc.poll() is None, f"the run ended before any task ran:\n{proc.communicate()[0]}"
        time.sleep(0.01)
    raise AssertionError("no task started on the cluster")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory) -> LoopbackCluster:
    with LoopbackCluster(tmp_path_factory.mktemp("ray"), nodes=2, cpus=1) as c:
        yield c


@pytest.fixture(scope="module")
def local_run(e2e_warm, tmp_path_factory) -> tuple[Path, dict[str, str], bytes]:
    """A copy of the session's local run of the 8-scene subset (tests/support/e2e.py):
    its mapped stages' outputs and its lock."""
    project = copy_warm(e2e_warm, tmp_path_factory.mktemp("ray-e2e") / "p")
    return project, sight_hashes(project), (project / "pipeline.lock").read_bytes()


DRIVER = """
import json, sys
from pathlib import Path
from kg.errors import InputError
from pipeline.ray_executor import RayExecutor
from tests.support.mapped import fails_on, refuses, scaled
ex = RayExecutor(sys.argv[1], Path(sys.argv[2]))
out = {"order": ex.map(scaled, list(range(12)), {"factor": 2, "delay": 0.3}, 1, lambda it: list(it))}
try:
    ex.map(fails_on, [0, 1, 2], {"bad": 1}, 1, None)
except ValueError as exc:
    out["bug"] = [type(exc).__name__, "item 1 is bad" in str(exc), "in fails_on" in str(exc)]
try:
    ex.map(refuses, [0, 1, 2], {"bad": 2}, 1, None)
except InputError as exc:
    out["input"] = [type(exc).__name__, str(exc)]
out["after"] = ex.map(scaled, [1, 2], {"factor": 5}, 1, None)
ex.close()
print(json.dumps(out))
"""


def test_tasks_keep_item_order_and_report_errors_as_a_local_run(cluster):
    from tests.conftest import ROOT

    proc = subprocess.run(cluster.command([sys.executable, "-c", DRIVER, cluster.address, str(ROOT)]),
                          env=cluster.environ(clean_env()), capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["order"] == [2 * i for i in range(12)]  # the first items finish last
    assert out["bug"] == ["RayTaskError(ValueError)", True, True]  # a bug: its remote traceback
    assert out["input"] == ["InputError", "scene 2: bad input"]  # an input error: itself
    assert out["after"] == [5, 10]  # a failed map leaves the executor usable


def test_ray_run_is_byte_identical_to_local_and_keeps_the_lock(cluster, local_run):
    project, expected, lock = local_run
    proc = ok(run_in(cluster, project, "run", "visibility", "nav_eval", "--force", "--executor", "ray",
                     "--address", cluster.address))
    log = proc.stdout + proc.stderr
    assert f"executor: ray at {cluster.address}, 2 node(s), 2 CPUs" in log
    assert "ray: 8 tasks of cast_one" in log
    assert "ray: 4 tasks of evaluate_scene" in log  # the subset's scenes of nav.split
    assert any(k.endswith("task_episodes.parquet") for k in expected)  # the tasks played too
    assert sight_hashes(project) == expected
    # The executor is no input: the lock is the local run's, and nothing is stale.
    assert (project / "pipeline.lock").read_bytes() == lock
    status = run_in(cluster, project, "status", "acquire", "visibility")
    assert status.returncode == 0 and "everything is fresh" in status.stdout, status.stdout
    # The environment selects it too (the plain `run` takes the no-click path).
    env = ok(run_in(cluster, project, "run", "visibility", "--force",
                    PIPELINE_EXECUTOR="ray", PIPELINE_RAY_ADDRESS=cluster.address))
    assert f"executor: ray at {cluster.address}" in env.stdout + env.stderr
    assert sight_hashes(project) == expected


def test_worker_killed_mid_stage_is_retried_and_the_bytes_stay(cluster, local_run):
    project, expected, lock = local_run
    proc = start_in(cluster, project, "run", "visibility", "--force", "--executor", "ray",
                    "--address", cluster.address)
    victim = wait_for_task(cluster, proc)[0]
    raylets = cluster.raylets()
    assert any(victim in cluster.net.descendants(r) for r in raylets)  # a worker of this cluster
    os.kill(victim, 9)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    assert not Path(f"/proc/{victim}").exists()
    assert sight_hashes(project) == expected
    assert (project / "pipeline.lock").read_bytes() == lock


def test_head_killed_mid_stage_fails_clearly_and_replaces_nothing(tmp_path, local_run):
    project, expected, lock = local_run
    with LoopbackCluster(tmp_path / "doomed", nodes=2, cpus=1) as doomed:
        proc = start_in(doomed, project, "run", "visibility", "--force", "--executor", "ray",
                        "--address", doomed.address, PIPELINE_RAY_LOST_AFTER_S="5")
        wait_for_task(doomed, proc)
        doomed.kill_head()
        t0 = time.monotonic()
        out, _ = proc.communicate(timeout=180)
        waited = time.monotonic() - t0
    assert proc.returncode == 1, out
    assert f"the Ray cluster at {doomed.address} went away" in out, out
    assert "none of its outputs was replaced" in out
    assert waited < 90, f"the run took {waited:.0f} s to notice"
    assert sight_hashes(project) == expected
    assert (project / "pipeline.lock").read_bytes() == lock
    assert not (project / ".pipeline" / "tmp" / "visibility").exists()


def test_head_killed_after_results_came_back_fails_in_one_line_and_leaves_nothing(tmp_path, local_run):
    """The driver on the head's node, results already fetched, then the head killed by
    PID: either the driver notices (the head stops answering) or Ray ends the driver
    itself when its node's object store goes (no Python cleanup runs: its guard speaks
    and cleans up, see test_executor.py). Either way one line names the cluster, and
    nothing is left or replaced."""
    project, expected, lock = local_run
    # One node: the driver's node is the head (docs/SCALING.md's simplest layout).
    with LoopbackCluster(tmp_path / "doomed", nodes=1, cpus=2) as doomed:
        # Sixteen times the views: a map of about half a minute or more here, so that 12 s in some results
        # are back and others still running (a failed run replaces nothing, whatever its params).
        proc = start_in(doomed, project, "run", "visibility", "--force", "--executor", "ray", "-P", "sight.views=64",
                        "--address", doomed.address, PIPELINE_RAY_LOST_AFTER_S="5")
        wait_for_task(doomed, proc)
        time.sleep(12)
        assert proc.poll() is None, proc.communicate()[0]
        doomed.kill_head()
        out, _ = proc.communicate(timeout=180)
    assert proc.returncode != 0, out
    lines = [line for line in out.splitlines() if line.startswith("error:")]
    assert any(f"{doomed.address}" in line and "none of its outputs was replaced" in line for line in lines), out
    assert "Traceback" not in out, out
    assert sight_hashes(project) == expected
    assert (project / "pipeline.lock").read_bytes() == lock
    assert not (project / ".pipeline" / "tmp" / "visibility").exists()


def test_local_instance_for_the_run_is_identical_and_stopped_after(tmp_path, local_run):
    project, expected, lock = local_run
    net = LoopbackNet(tmp_path / "net")
    try:
        proc = ok(run_in(net, project, "run", "visibility", "--force", "--executor", "ray"))
        assert "executor: ray at 127.0.0.1:" in proc.stdout + proc.stderr
        assert sight_hashes(project) == expected
        assert (project / "pipeline.lock").read_bytes() == lock
        deadline = time.monotonic() + 20
        while net.processes() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert net.processes() == {}, "the run's Ray instance outlived it"
    finally:
        net.close()


def test_an_address_where_nothing_answers_fails_the_stage_at_once(local_run):
    project, expected, lock = local_run
    dead = f"127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    proc = subprocess.run(pipeline_argv(project, "run", "visibility", "--force", "--address", dead),
                          env=clean_env(XDG_CACHE_HOME=str(project.parent / "cache")), capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert f"cannot reach the Ray cluster at {dead}: nothing answers there" in proc.stderr
    assert time.monotonic() - t0 < 60
    assert sight_hashes(project) == expected
    assert (project / "pipeline.lock").read_bytes() == lock


def test_ray_is_started_only_when_a_stage_maps(toy: Path, tmp_path):
    """The toy stages never call ctx.map: an unreachable address is never dialled."""
    dead = f"127.0.0.1:{free_port()}"
    proc = subprocess.run(pipeline_argv(toy, "run", "--executor", "ray", "--address", dead), env=clean_env(),
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "executor: ray" not in proc.stdout + proc.stderr
