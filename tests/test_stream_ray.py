"""ctx.imap on the ray executor: a real one-node Ray cluster on loopback
(tests/support/ray_cluster.py). Results stream in item order through a bounded
window, an item's own error reaches the caller as a local run raises it, and a
stream dropped early leaves the executor usable. (The `visibility` stage on Ray,
which streams through it, is checked byte for byte against a local run in
tests/test_ray_executor.py.) Skipped without Ray or network namespaces."""
from __future__ import annotations

import json
import sys

import pytest

pytest.importorskip("ray")

from tests.support.engine import clean_env  # noqa: E402
from tests.support.ray_cluster import LoopbackCluster, namespaces_available  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

WHY_NOT = namespaces_available()
if WHY_NOT:
    pytest.skip(f"a loopback Ray cluster needs a private network namespace: {WHY_NOT}", allow_module_level=True)

DRIVER = """
import json, sys, time
from pathlib import Path
from pipeline.ray_executor import RayExecutor
from tests.support.mapped import fails_on, scaled
ex = RayExecutor(sys.argv[1], Path(sys.argv[2]))
out = {"order": list(ex.imap(scaled, list(range(12)), {"factor": 2, "delay": 0.3}, 1, None, window=3)),
       "tasks": ex.last_map.tasks}
try:
    list(ex.imap(fails_on, [0, 1, 2, 3], {"bad": 1}, 1, None))
except ValueError as exc:
    out["bug"] = [type(exc).__name__, "item 1 is bad" in str(exc)]
stream = ex.imap(scaled, list(range(30)), {"factor": 1, "delay": 0.5}, 1, None, window=2)
out["first"] = next(stream)
stream.close()
out["after"] = list(ex.imap(scaled, [1, 2], {"factor": 5}, 1, lambda it: list(it)))
ex.close()
print(json.dumps(out))
"""


def test_ray_imap_streams_in_order_and_fails_as_a_local_run(tmp_path):
    from tests.conftest import ROOT

    with LoopbackCluster(tmp_path / "ray", nodes=1, cpus=2) as cluster:
        import subprocess

        proc = subprocess.run(cluster.command([sys.executable, "-c", DRIVER, cluster.address, str(ROOT)]),
                              env=cluster.environ(clean_env()), capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["order"] == [2 * i for i in range(12)] and out["tasks"] == 12  # the first items finish last
    assert out["bug"] == ["RayTaskError(ValueError)", True]
    assert out["first"] == 0
    assert out["after"] == [5, 10]  # a failed or dropped stream leaves the executor usable
