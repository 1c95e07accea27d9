"""Module-level functions for ctx.map tests (an executor imports them by name)."""
from __future__ import annotations

import time


def scaled(item: int, *, factor: int, delay: float = 0.0) -> int:
    """``item * factor``; the first items sleep longest, so that threads finish them last."""
    time.sleep(delay / (1 + item))
    return item * factor


def fails_on(item: int, *, bad: int) -> int:
    if item == bad:
        raise ValueError(f"item {item} is bad")
    return item


def noop(item: object, **shared: object) -> object:
    """Nothing: a task whose cost is all scheduling and transfer (benchmarks/scale_ray.py)."""
    return item


def refuses(item: int, *, bad: int) -> int:
    """An input error (user_error) for item ``bad``: what a stage reports without a traceback."""
    from kg.errors import InputError

    if item == bad:
        raise InputError(f"scene {item}: bad input")
    return item


class Counted:
    """A shared input that counts, per process, how often it was unpickled."""

    loads = 0

    def __init__(self, value: int) -> None:
        self.value = value

    def __reduce__(self) -> tuple[object, tuple[int]]:
        return _unpickle_counted, (self.value,)


def _unpickle_counted(value: int) -> Counted:
    Counted.loads += 1
    return Counted(value)


def where(item: int, *, box: Counted) -> tuple[int, int, int]:
    """``item * box.value``, the process that computed it, and how often that process unpickled ``box``."""
    import os

    return item * box.value, os.getpid(), Counted.loads


def dies_on(item: int, *, bad: int) -> int:
    """Kills its own process on item ``bad`` (a worker lost mid-map)."""
    import os
    import signal

    if item == bad:
        os.kill(os.getpid(), signal.SIGKILL)
    return item


def sleeps(item: int, *, seconds: float) -> int:
    """``item`` after ``seconds``: a map that is still running when a test kills its driver."""
    time.sleep(seconds)
    return item
