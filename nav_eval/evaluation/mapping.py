"""How the evaluation maps its per-scene work: ``mapper(fn, items, shared=..., progress=...)``.

``fn`` is a pure module-level function called as ``fn(item, **shared)``; the mapper
returns (or yields) the results in item order. It comes bound to where and on how
many workers it runs: the `nav_eval` stage passes the pipeline's ``ctx.map`` (other
processes or a Ray cluster); without a mapper the library runs them here, one after
the other (:func:`map_here`).
"""
from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

#: ``mapper(fn, items, shared=..., progress=...)``: the results of ``fn(item, **shared)``
#: in item order (a list, or an iterator that yields them in that order).
Mapper = Callable[..., Iterable[Any]]
Progress = Callable[[Iterable[Any]], Iterable[Any]]


def map_here(fn: Callable[..., Any], items: Sequence[Any], *, shared: Mapping[str, Any],
             progress: Progress | None = None) -> list[Any]:
    """The mapper of a plain library call: this process, one item after the other."""
    return [fn(item, **shared) for item in (progress(items) if progress else items)]
