"""The stage graph, derived from outs -> deps, validated at load time.

A dependency edge ``A -> B`` exists when a dep of B equals an out of A, lies inside
an out folder of A, or is a folder that contains an out of A. Errors: a cycle, two
stages writing one output (or one output inside another's), a stage reading its own
output, duplicate stage names, malformed paths.
"""
from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from pipeline.errors import DagError
from pipeline.stage import Plot, StageSpec

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_\-]*")


@dataclass(frozen=True)
class Dag:
    #: Stage names in a topological order (ties broken by registry order).
    order: tuple[str, ...]
    #: stage -> the stages whose outputs it reads (direct), in topological order.
    upstream: dict[str, tuple[str, ...]]
    #: stage -> the stages that read its outputs (direct), in topological order.
    downstream: dict[str, tuple[str, ...]]

    def ancestors(self, names: Iterable[str]) -> set[str]:
        return _closure(names, self.upstream)

    def descendants(self, names: Iterable[str]) -> set[str]:
        return _closure(names, self.downstream)

    def sort(self, names: Iterable[str]) -> list[str]:
        wanted = set(names)
        return [n for n in self.order if n in wanted]


def _closure(start: Iterable[str], edges: dict[str, tuple[str, ...]]) -> set[str]:
    seen: set[str] = set()
    stack = list(start)
    while stack:
        for nxt in edges[stack.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                stack.append(nxt)
    return seen


def check_path(path: str, stage: str, field: str) -> None:
    bad = (
        not isinstance(path, str)
        or not path.strip("/")
        or path.startswith("/")
        or "\\" in path
        or any(part in ("", ".", "..") for part in path.rstrip("/").split("/"))
    )
    if bad:
        raise DagError(
            f"stage {stage!r}: {field} entry {path!r} must be a relative path inside the "
            "project (no '..', no leading '/', folders end with '/')"
        )


def contains(outer: str, inner: str) -> bool:
    """Whether path ``inner`` equals ``outer`` or lies inside folder ``outer``."""
    a, b = outer.rstrip("/"), inner.rstrip("/")
    return a == b or (outer.endswith("/") and b.startswith(a + "/"))


def overlaps(a: str, b: str) -> bool:
    return contains(a, b) or contains(b, a)


def _depends_on(dep: str, out: str) -> bool:
    # A dep reads an out when it is the out, lies inside it, or is a folder holding it.
    return contains(out, dep) or (dep.endswith("/") and contains(dep, out))


def validate_specs(stages: Sequence[StageSpec]) -> None:
    seen: set[str] = set()
    for spec in stages:
        _check_identity(spec, seen)
        seen.add(spec.name)
        _check_paths(spec)
        _check_outs(spec)


def _check_identity(spec: object, seen: set[str]) -> None:
    """A StageSpec with a fresh, usable name and a ``module:function`` entry."""
    if not isinstance(spec, StageSpec):
        raise DagError(f"the stage list holds {spec!r}, which is not a pipeline.stage.StageSpec")
    if not _NAME.fullmatch(spec.name or ""):
        raise DagError(f"stage name {spec.name!r} must be an identifier (letters, digits, _ or -)")
    if spec.name in seen:
        raise DagError(f"two stages are named {spec.name!r}")
    if spec.name == "all":
        raise DagError("'all' is reserved (`pipeline run all`) and cannot name a stage")
    if ":" not in spec.entry:
        raise DagError(f"stage {spec.name!r}: entry {spec.entry!r} must be 'module:function'")


def _check_paths(spec: StageSpec) -> None:
    """Every declared path a tuple of project paths, the params a tuple of keys."""
    for field in ("deps", "outs", "code", "metrics", "plots"):
        values = getattr(spec, field)
        if isinstance(values, str):
            raise DagError(f"stage {spec.name!r}: {field} must be a tuple of paths, got the string {values!r}")
        for path in values:
            check_path(path.path if isinstance(path, Plot) else path, spec.name, field)
    if isinstance(spec.params, str):
        raise DagError(f"stage {spec.name!r}: params must be a tuple of keys, got the string {spec.params!r}")
    if isinstance(spec.persist, str):
        raise DagError(f"stage {spec.name!r}: persist must be a tuple of outs, got the string {spec.persist!r}")


def _check_outs(spec: StageSpec) -> None:
    """Outs apart from each other and from the deps; persist, metrics and plots among them."""
    for i, a in enumerate(spec.outs):
        for b in spec.outs[i + 1 :]:
            if overlaps(a, b):
                raise DagError(f"stage {spec.name!r} declares overlapping outputs {a!r} and {b!r}")
    for path in spec.persist:
        if path not in spec.outs:
            raise DagError(f"stage {spec.name!r}: persist entry {path!r} is not one of its outs")
    for path in spec.metrics + tuple(p.path for p in spec.plot_entries):
        if not any(contains(out, path) for out in spec.outs):
            raise DagError(
                f"stage {spec.name!r}: metrics/plots entry {path!r} is not one of its outs "
                "nor inside an out folder"
            )
    for dep in spec.deps:
        for out in spec.outs:
            if overlaps(dep, out):
                raise DagError(
                    f"cycle: stage {spec.name!r} depends on its own output ({dep!r} overlaps {out!r})"
                )


def build_dag(stages: Sequence[StageSpec]) -> Dag:
    validate_specs(stages)
    names = [s.name for s in stages]
    # Two stages writing one output (or one inside the other's) is ambiguous.
    owners: list[tuple[str, str]] = []
    for spec in stages:
        for out in spec.outs:
            for other_name, other_out in owners:
                if overlaps(out, other_out):
                    what = "the same output" if out.rstrip("/") == other_out.rstrip("/") else "overlapping outputs"
                    raise DagError(
                        f"stages {other_name!r} and {spec.name!r} write {what}: {other_out!r} and {out!r}"
                    )
            owners.append((spec.name, out))

    ups: dict[str, set[str]] = {n: set() for n in names}
    for spec in stages:
        for dep in spec.deps:
            for owner, out in owners:
                if owner != spec.name and _depends_on(dep, out):
                    ups[spec.name].add(owner)

    order = _toposort(names, ups)
    rank = {n: i for i, n in enumerate(order)}
    downs: dict[str, set[str]] = {n: set() for n in names}
    for n, us in ups.items():
        for u in us:
            downs[u].add(n)
    return Dag(
        order=tuple(order),
        upstream={n: tuple(sorted(ups[n], key=rank.__getitem__)) for n in names},
        downstream={n: tuple(sorted(downs[n], key=rank.__getitem__)) for n in names},
    )


def _toposort(names: list[str], ups: dict[str, set[str]]) -> list[str]:
    placed: list[str] = []
    done: set[str] = set()
    remaining = list(names)
    while remaining:
        for n in remaining:  # first ready stage in registry order: a stable order
            if ups[n] <= done:
                placed.append(n)
                done.add(n)
                remaining.remove(n)
                break
        else:
            raise DagError("cycle in the stage graph: " + " -> ".join(_find_cycle(remaining, ups)))
    return placed


def _find_cycle(remaining: list[str], ups: dict[str, set[str]]) -> list[str]:
    """A cycle among ``remaining`` (each has an unplaced upstream), as a path."""
    left = set(remaining)
    path = [remaining[0]]
    index = {remaining[0]: 0}
    while True:
        nxt = sorted(u for u in ups[path[-1]] if u in left)[0]
        if nxt in index:
            cycle = path[index[nxt] :] + [nxt]
            # Print it in data-flow order (producer -> consumer).
            return list(reversed(cycle))
        index[nxt] = len(path)
        path.append(nxt)
