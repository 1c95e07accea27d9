"""How the evaluation maps its per-scene work: ``mapper(fn, items, shared=..., ...)``.

``fn`` is a pure module-level function called as ``fn(item, **shared)``; the mapper
returns the results in item order (the `nav_eval` stage passes the pipeline's
``ctx.map``, which may run them in other processes or on a Ray cluster). Without a
mapper the library runs them here (:func:`map_here`).
"""
from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

#: ``mapper(fn, items, shared=..., workers=..., progress=..., processes=...)``: the results
#: of ``fn(item, **shared)`` in item order.
Mapper = Callable[..., list[Any]]
Progress = Callable[[Iterable[Any]], Iterable[Any]]


def map_here(fn: Callable[..., Any], items: Sequence[Any], *, shared: Mapping[str, Any], workers: int = 1,
             progress: Progress | None = None, processes: bool = False) -> list[Any]:
    """The mapper of a plain library call: this process, serially or on ``workers``
    threads; ``processes`` is accepted and ignored (the pipeline's executor has a
    process pool). Results in item order."""
    del processes
    if workers > 1 and len(items) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=workers) as pool:
            in_order = pool.map(lambda item: fn(item, **shared), items)
            return list(progress(in_order) if progress else in_order)
    return [fn(item, **shared) for item in (progress(items) if progress else items)]
