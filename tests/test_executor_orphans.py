"""No process of a run outlives it: SIGKILL of `pipeline` (no cleanup runs) mid-map
leaves no pool process behind, found by the PIDs recorded while the map ran."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from tests.support.engine import clean_env

STAGE = '''
from pathlib import Path

from tests.support.mapped import sleeps


def run(ctx):
    Path(ctx.param("marker")).write_text("mapping")
    done = ctx.map(sleeps, range(4), shared={"seconds": 120.0}, workers=2, processes=True)
    ctx.out("out.txt").write_text(str(done))
'''


def _project(root: Path, marker: Path) -> Path:
    pkg = root / "mstages"
    pkg.mkdir(parents=True)
    (root / "params.yaml").write_text(f"marker: {marker}\n")
    (root / "pyproject.toml").write_text('[tool.pipeline]\nstages = "mstages.registry:STAGES"\n'
                                         'packages = ["mstages"]\n')
    (pkg / "__init__.py").write_text("")
    (pkg / "registry.py").write_text(textwrap.dedent('''
        from pipeline.stage import StageSpec

        STAGES = [StageSpec(name="mapped", entry="mstages.mapped:run", outs=("out.txt",), params=("marker",))]
    '''))
    (pkg / "mapped.py").write_text(STAGE)
    return root


def _children() -> dict[int, int]:
    """pid -> parent pid of every process."""
    out: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            out[int(entry)] = int(stat.rsplit(")", 1)[1].split()[1])
    return out


def _descendants(pid: int) -> set[int]:
    parents = _children()
    found, todo = set(), [pid]
    while todo:
        here = todo.pop()
        kids = [p for p, pp in parents.items() if pp == here and p not in found]
        found.update(kids)
        todo.extend(kids)
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def test_sigkill_of_pipeline_mid_map_leaves_no_pool_process(tmp_path: Path):
    marker = tmp_path / "marker"
    project = _project(tmp_path / "proj", marker)
    proc = subprocess.Popen([sys.executable, "-m", "pipeline", "--project", str(project), "run"],
                            env=clean_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        pool: set[int] = set()
        while time.monotonic() < deadline and len(pool) < 3:  # a pool server and two workers
            time.sleep(0.2)
            if marker.exists():
                pool = _descendants(proc.pid)
        assert len(pool) >= 2, f"the pool did not start: {pool}"
        time.sleep(1.0)
        pool |= _descendants(proc.pid)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and any(_alive(p) for p in pool):
        time.sleep(0.2)
    survivors = sorted(p for p in pool if _alive(p))
    for pid in survivors:  # end what the test started, by PID, before failing
        os.kill(pid, signal.SIGKILL)
    assert survivors == []
    assert not (project / "out.txt").exists()
