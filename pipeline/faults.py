"""Named fault points: where a crash is tested.

``fault_point("out-parked")`` is a no-op unless the environment variable
``PIPELINE_FAULT`` names that point, in which case the process kills itself with
SIGKILL right there, as a power cut would. tests/test_faults.py runs the pipeline
once per point and checks that the next run recovers to the bytes of an
uninterrupted run. Every point sits between two writes of the engine, in order:

    persist-seeded     a persisted out's temporary copy is filled
    stage-done         the stage body returned; nothing installed yet
    out-parked         an old folder out moved aside, the new one not yet in place
    out-installed      an out moved into place (others may still be old)
    lock-temp-written  the new pipeline.lock written and synced, not yet renamed
    lock-written       pipeline.lock replaced
    cache-temp-written a stat cache written, not yet renamed
"""
from __future__ import annotations

import os
import signal

ENV = "PIPELINE_FAULT"
POINTS = ("persist-seeded", "stage-done", "out-parked", "out-installed", "lock-temp-written", "lock-written",
          "cache-temp-written")


def fault_point(name: str) -> None:
    if os.environ.get(ENV) == name:
        os.kill(os.getpid(), signal.SIGKILL)
