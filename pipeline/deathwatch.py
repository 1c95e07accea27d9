"""End this process when another one ends: how the local process pool keeps no
process alive past the `pipeline` that started it.

A SIGKILL (or an out-of-memory kill) of the driver runs none of its cleanup, so the
pool's processes must notice by themselves: each watches the driver's PID from a
daemon thread (a pidfd where the kernel has them, which cannot be fooled by a
reused PID; else a poll) and exits at once when the driver is gone. The pool's
server process (``forkserver``) ends by itself once the driver and its workers have.

Standard library only.
"""
from __future__ import annotations

import os
import threading

#: Seconds between two checks where the kernel has no pidfd.
POLL_SECONDS = 0.5


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def wait_for_exit(pid: int) -> None:
    """Return once process ``pid`` has ended."""
    import select
    import time

    try:
        fd = os.pidfd_open(pid)
    except (AttributeError, OSError):  # no pidfd here, or the process is already gone
        fd = None
    if fd is not None:
        select.select([fd], [], [])  # readable once the process has ended
        return
    while _alive(pid):
        time.sleep(POLL_SECONDS)


def exit_with(pid: int) -> None:
    """From now on, end this process (without cleanup: its work is the dead driver's)
    as soon as process ``pid`` ends."""

    def watch() -> None:
        wait_for_exit(pid)
        os._exit(1)

    threading.Thread(target=watch, name=f"exit-with-{pid}", daemon=True).start()
