"""Sequential object search: k query types, each revealed when the previous leg ends.

The task (:class:`SequentialTask`): a sequence of k distinct query types and a
start cell. Leg i is the single-object task (:func:`nav_eval.core.task.make_task`) of
the i-th type from where leg i−1 ended (leg 0 from the start), scored as a
single-object episode: its own shortest length l from the leg's start, its own
path limit and success rule, SPL per leg. A leg that fails ends where the agent
gave up and the next type is revealed there, so every agent plays all k legs of
every sequence (the per-leg comparisons stay paired by sequence and leg index;
from leg 1 on the legs' start cells are each agent's own). The sequence succeeds
when every leg does.

Agents (the sub-goal priors of :mod:`nav_eval.tasks.priors`):

- ``no-memory``: every leg is a fresh Algorithm 1 search (exactly the
  single-object agent from the leg's start).
- ``memory``: keeps a :class:`Memory` of every object seen above the visible-area
  threshold in the scans it made, in every leg, and the cell it first saw each
  from. When the next type has a remembered instance the agent walks there
  directly, as the protocol's scan rule walks to detected instances
  (``seed``: the plan to the leg's target instance; ``objectnav``: the geodesic to
  the nearest success cell of the remembered instances): no search, no sub-goal.
  Otherwise it runs Algorithm 1, and with ``remembered_candidates`` the scan's
  candidates are the current view plus every object remembered from earlier legs
  (less the sub-goals already reached in this leg), so the sub-goal may be a
  remembered object out of sight.
- ``oracle``: every leg the shortest path (p = l); the next leg starts at its end.

A contextual prior (:class:`nav_eval.tasks.priors.ContextPrior`) sees what the agent
keeps: with ``memory`` every object remembered from the earlier legs, without it only
the leg's own scans.
"""
from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import overload

from kg.errors import InputError
from nav_eval.core.agents import EpisodeResult, PolicyConfig, run_episode
from nav_eval.core.env import SceneEnv
from nav_eval.core.task import Task, TaskConfig
from nav_eval.tasks.multi import SegmentCache
from nav_eval.tasks.priors import Prior

NO_MEMORY = "no-memory"
MEMORY = "memory"
ORACLE = "oracle"
STRATEGIES = (NO_MEMORY, MEMORY)


@dataclass(frozen=True)
class SequentialTask:
    """One sequence: its query types in order, its start, and the legs' tasks
    (cached in ``cache``, shared by every agent playing the scene under this config)."""

    protocol: str
    queries: tuple[str, ...]
    start: int
    config: TaskConfig
    env: SceneEnv = field(repr=False, compare=False)
    cache: SegmentCache = field(default_factory=lambda: SegmentCache(), repr=False, compare=False)

    @classmethod
    def make(cls, env: SceneEnv, queries: Sequence[str], start: int, config: TaskConfig,
             cache: SegmentCache | None = None) -> SequentialTask:
        queries = tuple(queries)
        if not queries:
            raise InputError("sequential task: at least one query type")
        return cls(config.protocol, queries, start, config, env, SegmentCache() if cache is None else cache)

    @property
    def query(self) -> str:
        return "+".join(self.queries)

    def leg(self, query: str, cell: int) -> Task:
        """The single-object task of ``query`` from ``cell``."""
        return self.cache.leg(self.env, query, cell, self.config)


@dataclass
class SequenceResult:
    """Per leg: its start cell, its result (the single-object episode's) and whether
    it was walked to a remembered instance without a search."""

    starts: list[int]
    legs: list[EpisodeResult]
    direct: list[bool] = field(default_factory=list)

    @property
    def success(self) -> bool:
        return all(r.success for r in self.legs)


@dataclass
class Memory:
    """Objects seen above the threshold, each with the cell it was first seen from."""

    seen_from: dict[int, int] = field(default_factory=dict)

    def observe(self, env: SceneEnv, cells: Sequence[int]) -> None:
        for c in cells:
            for j in env.visible[c]:
                self.seen_from.setdefault(j, c)

    def instances(self, env: SceneEnv, query: str) -> list[int]:
        """The remembered instances of a type (ascending object index)."""
        return [m for m in env.type_indices(query).tolist() if m in self.seen_from]


class WithRemembered(Sequence[tuple[int, ...]]):
    """Per cell: the objects visible there plus the remembered ones (ascending)."""

    def __init__(self, visible: Sequence[tuple[int, ...]], remembered: frozenset[int]) -> None:
        self._visible = visible
        self._remembered = remembered
        self._cache: dict[int, tuple[int, ...]] = {}

    def __len__(self) -> int:
        return len(self._visible)

    @overload
    def __getitem__(self, cell: int) -> tuple[int, ...]: ...

    @overload
    def __getitem__(self, cell: slice) -> Sequence[tuple[int, ...]]: ...

    def __getitem__(self, cell: int | slice) -> tuple[int, ...] | Sequence[tuple[int, ...]]:
        if isinstance(cell, slice):
            return [self[c] for c in range(len(self))[cell]]
        got = self._cache.get(cell)
        if got is None:
            got = self._cache[cell] = tuple(sorted(self._remembered.union(self._visible[cell])))
        return got

    def __iter__(self) -> Iterator[tuple[int, ...]]:
        return (self[c] for c in range(len(self)))


@dataclass
class SequentialAgent:
    """``no-memory`` or ``memory`` search with a sub-goal prior (module docstring)."""

    prior: Prior
    strategy: str = MEMORY
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    remembered_candidates: bool = True

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise InputError(f"sequential strategy must be one of {STRATEGIES}, got {self.strategy!r}")

    @property
    def name(self) -> str:
        return self.prior.name

    def run(self, env: SceneEnv, task: SequentialTask, draw: int, record: bool = False) -> SequenceResult:  # noqa: ARG002
        chooser_for = self.prior.episode(env, task.query, draw, task.protocol)
        memory = Memory() if self.strategy == MEMORY else None
        cur = task.start
        starts: list[int] = []
        legs: list[EpisodeResult] = []
        direct: list[bool] = []
        for q in task.queries:
            leg = task.leg(q, cur)
            starts.append(cur)
            known = memory.instances(env, q) if memory is not None and not leg.invalid else []
            direct.append(bool(known) and not (leg.stop_cells is not None and leg.stop_cells[cur]))
            if direct[-1]:
                fin = leg.found_in_scan(env, cur, known)
                res = EpisodeResult(fin.success, fin.cost, leg.l, 0, fin.reason, fin.final_cell, finish=fin)
            elif memory is None:
                res = run_episode(env, leg, chooser_for(leg, [leg], ()), self.policy)
            else:
                scanned: list[int] = []
                view = WithRemembered(env.visible, frozenset(memory.seen_from)) \
                    if self.remembered_candidates and memory.seen_from else None
                res = run_episode(env, leg, chooser_for(leg, [leg], frozenset(memory.seen_from)), self.policy,
                                  scanned=scanned, visible=view)
                memory.observe(env, scanned)
            legs.append(res)
            cur = res.final_cell
        return SequenceResult(starts, legs, direct)


@dataclass(frozen=True)
class SequentialOracle:
    """Every leg the shortest path from the leg's start."""

    name: str = ORACLE
    strategy: str = ORACLE

    def run(self, env: SceneEnv, task: SequentialTask, draw: int, record: bool = False) -> SequenceResult:  # noqa: ARG002
        cur = task.start
        starts: list[int] = []
        legs: list[EpisodeResult] = []
        for q in task.queries:
            leg = task.leg(q, cur)
            starts.append(cur)
            if leg.invalid:
                res = EpisodeResult(False, 0.0, leg.l, 0, leg.invalid, cur)
            else:
                res = EpisodeResult(True, leg.l, leg.l, 1, "success", leg.oracle_cell())
            legs.append(res)
            cur = res.final_cell
        return SequenceResult(starts, legs, [False] * len(legs))
