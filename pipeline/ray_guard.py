"""The guard of a run's Ray driver: what is said and cleaned when Ray ends the driver.

Ray ends a driver process that loses its node (the head killed while the driver
runs there: "connection to the plasma store is failed. Terminate the process.")
from native code, so no Python cleanup runs: no message, no timing table, and the
stage's temporary outputs (``.pipeline/tmp/<stage>/``) are left. The ray executor
therefore starts this small process when it connects (``python -m
pipeline.ray_guard PID ROOT WHERE``), with a pipe on its stdin; the driver writes
``done`` into it when it closes the executor normally. End of input without
``done`` means the driver died: the guard waits for it to be gone, takes the
project's run lock (when no other run took it meanwhile), removes the temporary
outputs of the stages that were running (an out parked mid-swap is left for the
next run, which restores it), and prints one line on the run's stderr.

Standard library and the engine only.
"""
from __future__ import annotations

import sys
from pathlib import Path

DONE = b"done"


def _gone_stages(root: Path) -> list[str]:
    """Remove what the dead driver's stages left in ``.pipeline/tmp`` (under the run lock); their names."""
    import shutil

    from pipeline.engine import root_lock
    from pipeline.errors import PipelineError
    from pipeline.project import STATE_DIR

    tmp = root / STATE_DIR / "tmp"
    try:
        with root_lock(root, wait=False, what="cleaning up after a Ray driver that died"):
            stages = sorted(p.name for p in tmp.iterdir() if p.is_dir()) if tmp.is_dir() else []
            for name in stages:
                if not (tmp / name / "old").exists():  # a parked out: the next run restores it
                    shutil.rmtree(tmp / name, ignore_errors=True)
            return stages
    except (PipelineError, OSError):  # another run holds the project: its own start cleans up
        return []


def main(argv: list[str]) -> int:
    pid, root, where = int(argv[0]), Path(argv[1]), argv[2]
    said = sys.stdin.buffer.read()
    if said.endswith(DONE):
        return 0
    from pipeline.deathwatch import wait_for_exit

    wait_for_exit(pid)
    stages = _gone_stages(root)
    running = f" while running {', '.join(stages)}" if stages else ""
    print(f"error: Ray ended this `pipeline` process (PID {pid}){running}: it lost its node at {where} (the head "
          "was killed or went away); the stage failed, none of its outputs was replaced and its temporary outputs "
          "were removed", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
