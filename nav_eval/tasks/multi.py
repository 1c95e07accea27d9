"""Multi-object search: n target types given at the start, every one to be found.

The task (:class:`MultiObjectTask`): from one start cell find an instance of each
target type, each under the protocol's own success rule (:mod:`nav_eval.core.task`).
Success when every target is found; ``targets_found`` counts those that were.

**Shortest reference length** l = the shortest *tour*: the minimum, over every
visiting order of the targets and every choice of one *goal cell* per target, of
the sum of the legs' plan lengths from the start through the goal cells in that
order (:func:`shortest_tour`; exact: n! orders, and per order a layered
shortest-path over all goal cells, so no nearest-instance heuristic is involved).
A target's goal cells are where the protocol counts it found: ``seed`` — the cells
of its instances (each instance's nearest reachable cell) in the start's
component, legs in the accounting's unit (A* nodes under ``seed``, so a leg to the
cell one stands on counts 1, as the single-object task's l does); ``objectnav`` —
its success cells, legs in metres. SPL = S · l / max(l, p). With one target l is
the single-object task's l exactly.

**Search segments.** The agents run Algorithm 1
(:func:`nav_eval.core.agents.run_episode`) over *segments*: a segment starts where the
last target was found (the first at the start) with the visited set empty, and
searches for the *active* targets, each with the single-object task made from
the segment's start (:func:`nav_eval.core.task.make_task`; several at once as one
:class:`TargetSetTask`). A segment ends when an active target is found (it is
then done, a success or not, e.g. ``objectnav``'s ``stopped_outside``) or when
the search fails (``nothing_visible``, ``path_limit``, ``iteration_limit``), which
ends the episode. The path limit is the protocol's, on the whole tour:
p ≥ ``max_path_factor`` · l.

- ``greedy-sequential``: Algorithm 1 on one target at a time in the given order
  (the active set is the first remaining target; the others are ignored even when
  seen).
- ``joint``: every remaining target is active; the sub-goal maximises the prior's
  joint score over them (:mod:`nav_eval.tasks.priors`: ``max``, or ``softmax`` with
  ``nav.multi.joint_score``). When a scan (or the protocol's distance rule)
  finds several targets at once, the nearest (the smallest cost to finish) is
  walked to and the others are remembered; a remembered target is walked to
  directly (its detected instances, as the protocol's scan rule does) as soon as
  it is the nearest of the remembered remaining targets, that is at the start
  of the next segment (the agent knows no distance to a target it has not seen).
- ``oracle``: walks the shortest tour (p = l).

A contextual prior (:class:`nav_eval.tasks.priors.ContextPrior`) sees, in every
segment, every object seen in the episode's earlier scans (both strategies).

With one target every agent plays exactly the single-object episode.
"""
from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from kg.errors import InputError
from nav_eval.core.agents import EpisodeResult, PolicyConfig, run_episode
from nav_eval.core.env import SceneEnv
from nav_eval.core.grid import Grid, tie_argmin, tie_rounded
from nav_eval.core.task import Finish, SeedTask, Task, TaskConfig, make_task
from nav_eval.tasks.priors import Prior

GREEDY = "greedy-sequential"
JOINT = "joint"
ORACLE = "oracle"
STRATEGIES = (GREEDY, JOINT)
#: reasons that end an episode before every target was searched for
SEARCH_FAILURES = ("nothing_visible", "path_limit", "iteration_limit")


def shortest_tour(lengths: np.ndarray, start: int, goals: Sequence[np.ndarray]) -> tuple[float, tuple[int, ...]]:
    """The shortest tour from ``start`` through one cell of each goal set, in any order.

    ``lengths[a, b]``: the length of the leg a -> b (inf when there is none).
    Returns (length, the goal cells in visiting order); (inf, ()) when some set is
    empty or unreachable. Exact: every order, and per order a layered dynamic
    programme over all cells of each set. Ties: the first order (in
    ``itertools.permutations`` order of the given sets), then the lowest position
    in each set, lengths compared rounded (:func:`nav_eval.core.grid.tie_rounded`); the
    length returned is the smallest as computed."""
    if any(len(g) == 0 for g in goals):
        return math.inf, ()
    if not goals:
        return 0.0, ()
    best = math.inf
    shortest = math.inf
    best_cells_t: tuple[int, ...] = ()
    for order in itertools.permutations(range(len(goals))):
        sets = [np.asarray(goals[k], dtype=np.int64) for k in order]
        cost = np.asarray(lengths[start, sets[0]], dtype=np.float64)
        backs = []
        for prev, nxt in zip(sets[:-1], sets[1:]):
            total = cost[:, None] + lengths[np.ix_(prev, nxt)]
            arg = tie_argmin(total, axis=0)
            cost = total.min(axis=0)  # the length as computed; ``arg`` the tie-broken choice
            backs.append(arg)
        j = int(tie_argmin(cost))
        shortest = min(shortest, float(cost.min()))
        if tie_rounded(cost[j]) < tie_rounded(best):
            best = float(cost[j])
            picks = [j]
            for arg in reversed(backs):
                picks.append(int(arg[picks[-1]]))
            picks.reverse()
            best_cells_t = tuple(int(s[i]) for s, i in zip(sets, picks))
    return shortest, best_cells_t


def goal_cells(env: SceneEnv, query: str, start: int, config: TaskConfig) -> np.ndarray:
    """Where the protocol counts ``query`` found, in the start's component (module docstring)."""
    if config.protocol == "objectnav":
        grid = env.grids["metric"]
        mask = env.success_cells(query, config.success_distance) & (grid.component == grid.component[start])
        return np.nonzero(mask)[0]
    grid = env.grids[config.accounting]
    cells = env.obj_cell[env.type_indices(query)]
    return cells[grid.component[cells] == grid.component[start]]


def leg_lengths(grid: Grid) -> np.ndarray:
    """Leg lengths as the protocol counts them: plan nodes (seed accounting), metres (metric)."""
    if grid.accounting == "seed":
        return np.where(grid.nodes > 0, grid.nodes.astype(np.float64), np.inf)
    return grid.dist


@dataclass(frozen=True)
class TargetSetTask:
    """Several single-object tasks from one start searched at once (a ``joint``
    segment): a :class:`nav_eval.core.task.Task` whose rules fire for any of them. When
    several fire together the cheapest to finish is taken (ties: the given order)
    and the others come back in :attr:`nav_eval.core.task.Finish.seen`."""

    tasks: tuple[Task, ...]
    start: int
    grid: Grid
    l: float  # the nearest target's l (informative: the agents pass their own path limit)
    invalid: str
    stop_cells: list[bool] | None
    near_cells: list[bool] | None
    subgoal_cells: list[int]
    targets: frozenset[int]
    owner: dict[int, int]  # object index -> position in tasks

    @classmethod
    def make(cls, env: SceneEnv, tasks: Sequence[Task], cache: SegmentCache | None = None) -> TargetSetTask:
        first = tasks[0]
        owner = {int(m): i for i, t in enumerate(tasks) for m in env.type_indices(t.query)}
        # the rules' per-cell flags depend on the targets (and seed's target instances), not the start
        key = tuple((t.query, t.target if isinstance(t, SeedTask) else -1) for t in tasks)
        flags = cache.flags.get(key) if cache is not None else None
        if flags is None:
            flags = (_any_flags([t.stop_cells for t in tasks]), _any_flags([t.near_cells for t in tasks]))
            if cache is not None:
                cache.flags[key] = flags
        return cls(
            tuple(tasks), first.start, first.grid, min(t.l for t in tasks),
            next((t.invalid for t in tasks if t.invalid), ""), flags[0], flags[1],
            first.subgoal_cells, frozenset(owner), owner,
        )

    @property
    def protocol(self) -> str:
        return self.tasks[0].protocol

    @property
    def query(self) -> str:
        return "+".join(t.query for t in self.tasks)

    def target_set(self, env: SceneEnv) -> frozenset[int]:  # noqa: ARG002
        return self.targets

    def _cheapest(self, fins: list[tuple[int, Finish]], seen: Sequence[tuple[int, tuple[int, ...]]]) -> Finish:
        k = min(range(len(fins)), key=lambda i: tie_rounded(fins[i][1].cost))
        i, fin = fins[k]
        others = [(self.tasks[j].query, obj) for j, obj in seen if j != i] if seen else []
        return replace(fin, target=self.tasks[i].query, seen=tuple(others))

    def finish_at(self, cell: int) -> Finish:
        fired = [i for i, t in enumerate(self.tasks)
                 if (t.stop_cells is not None and t.stop_cells[cell]) or (t.near_cells is not None
                                                                          and t.near_cells[cell])]
        fins = [(i, self.tasks[i].finish_at(cell)) for i in (fired or [0])]
        # seed's distance rule fired for another target too: remembered with its target
        # instance. (objectnav's stop rule fires again where this segment ends: cost 0.)
        seen = [(i, (int(t.target),)) for i in fired if isinstance(t := self.tasks[i], SeedTask)]
        return self._cheapest(fins, seen)

    def found_in_scan(self, env: SceneEnv, cell: int, detected: list[int]) -> Finish:
        by: dict[int, list[int]] = {}
        for j in detected:
            by.setdefault(self.owner[j], []).append(j)
        order = sorted(by)
        fins = [(i, self.tasks[i].found_in_scan(env, cell, by[i])) for i in order]
        return self._cheapest(fins, [(i, tuple(by[i])) for i in order])

    def oracle_cell(self) -> int:
        return self.tasks[0].oracle_cell()


def _any_flags(flags: list[list[bool] | None]) -> list[bool] | None:
    present = [f for f in flags if f is not None]
    if not present:
        return None
    if len(present) == 1:
        return present[0]
    return [any(v) for v in zip(*present)]


@dataclass
class SegmentCache:
    """What the segments of one scene's episodes under one task config share: the
    single-object tasks by (type, start cell), the target-set tasks by (types, start
    cell) and their rules' flags."""

    legs: dict[tuple[str, int], Task] = field(default_factory=dict)
    sets: dict[tuple[tuple[str, ...], int], TargetSetTask] = field(default_factory=dict)
    flags: dict[tuple[tuple[str, int], ...], tuple[list[bool] | None, list[bool] | None]] = field(
        default_factory=dict)

    def leg(self, env: SceneEnv, query: str, cell: int, config: TaskConfig) -> Task:
        """The single-object task of ``query`` from ``cell``."""
        key = (query, cell)
        got = self.legs.get(key)
        if got is None:
            got = self.legs[key] = make_task(env, query, cell, config)
        return got

    def segment(self, env: SceneEnv, queries: Sequence[str], cell: int, config: TaskConfig) -> Task:
        """The task searching for ``queries`` from ``cell``: the single-object task of a
        single type, a :class:`TargetSetTask` of several."""
        if len(queries) == 1:
            return self.leg(env, queries[0], cell, config)
        key = (tuple(queries), cell)
        got = self.sets.get(key)
        if got is None:
            got = self.sets[key] = TargetSetTask.make(env, [self.leg(env, q, cell, config) for q in queries], self)
        return got


@dataclass(frozen=True)
class MultiObjectTask:
    """One multi-object episode's task: its targets (in the given order), start,
    shortest tour l and the per-target tasks of its segments (cached in
    ``cache``, shared by every agent playing the scene under this config)."""

    protocol: str
    targets: tuple[str, ...]
    start: int
    grid: Grid
    l: float
    invalid: str
    tour: tuple[int, ...]  # the shortest tour's goal cells, in visiting order
    config: TaskConfig
    env: SceneEnv = field(repr=False, compare=False)
    cache: SegmentCache = field(default_factory=lambda: SegmentCache(), repr=False, compare=False)

    @classmethod
    def make(cls, env: SceneEnv, targets: Sequence[str], start: int, config: TaskConfig,
             cache: SegmentCache | None = None) -> MultiObjectTask:
        targets = tuple(targets)
        if len(set(targets)) != len(targets) or not targets:
            raise InputError(f"multi-object task: targets must be distinct and at least one, got {targets}")
        cache = SegmentCache() if cache is None else cache
        first = [cache.leg(env, t, start, config) for t in targets]
        grid = first[0].grid
        invalid = next((t.invalid for t in first if t.invalid), "")
        if invalid:
            return cls(config.protocol, targets, start, grid, math.nan, invalid, (), config, env, cache)
        length, cells = shortest_tour(leg_lengths(grid), start, [goal_cells(env, t, start, config) for t in targets])
        if not math.isfinite(length):
            return cls(config.protocol, targets, start, grid, math.nan, "unreachable", (), config, env, cache)
        return cls(config.protocol, targets, start, grid, length, "", cells, config, env, cache)

    @property
    def query(self) -> str:
        return "+".join(self.targets)

    def leg(self, query: str, cell: int) -> Task:
        """The single-object task of ``query`` from ``cell``."""
        return self.cache.leg(self.env, query, cell, self.config)

    def segment(self, queries: Sequence[str], cell: int) -> Task:
        """The task searching for ``queries`` from ``cell``."""
        return self.cache.segment(self.env, queries, cell, self.config)

    def oracle_cell(self) -> int:
        return self.tour[-1] if self.tour else self.start


@dataclass
class MultiResult(EpisodeResult):
    targets_found: int = 0
    #: targets walked to from memory (seen earlier), without a search
    direct: int = 0


@dataclass
class MultiObjectAgent:
    """Algorithm 1 over search segments with a sub-goal prior (module docstring)."""

    prior: Prior
    strategy: str = JOINT
    policy: PolicyConfig = field(default_factory=PolicyConfig)

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise InputError(f"multi-object strategy must be one of {STRATEGIES}, got {self.strategy!r}")

    @property
    def name(self) -> str:
        return self.prior.name

    def run(self, env: SceneEnv, task: MultiObjectTask, draw: int, record: bool = False) -> MultiResult:  # noqa: ARG002
        if task.invalid:
            return MultiResult(False, 0.0, task.l, 0, task.invalid, task.start)
        joint = self.strategy == JOINT
        chooser_for = self.prior.episode(env, task.query, draw, task.protocol)
        limit = self.policy.max_path_factor * task.l
        remaining = list(task.targets)
        remembered: dict[str, tuple[int, ...]] = {}
        seen: set[int] = set()  # every object seen in the episode's scans (a context prior's context)
        cur, p, steps, found, direct = task.start, 0.0, 0, 0, 0
        failed = ""
        while remaining:
            active = remaining if joint else remaining[:1]
            seg: Any = task.segment(active, cur)
            legs = list(seg.tasks) if isinstance(seg, TargetSetTask) else [seg]
            fin: Finish | None = None
            known = [k for k, q in enumerate(active) if q in remembered] if joint else []
            if known and not (seg.stop_cells is not None and seg.stop_cells[cur]):
                # walk to the nearest remembered target (its detected instances)
                fins = [(legs[k].found_in_scan(env, cur, list(remembered[active[k]])), k) for k in known]
                fin, k = min(fins, key=lambda f: tie_rounded(f[0].cost))
                fin = replace(fin, target=active[k])
                p += fin.cost
                cur = fin.final_cell
                direct += 1
            else:
                scanned: list[int] = []
                res = run_episode(env, seg, chooser_for(seg, legs, frozenset(seen)), self.policy, limit=limit - p,
                                  scanned=scanned)
                seen.update(j for c in scanned for j in env.visible[c])
                p += res.p
                steps += res.steps
                cur = res.final_cell
                fin = res.finish
                if fin is None:
                    failed = res.reason
                    break
            target = fin.target or active[0]
            remaining.remove(target)
            remembered.pop(target, None)
            if joint:
                remembered.update((q, obj) for q, obj in fin.seen if q in remaining)
            if fin.success:
                found += 1
            elif not failed:
                failed = fin.reason
        n = len(task.targets)
        ok = found == n
        return MultiResult(ok, p, task.l, steps, "success" if ok else failed, cur, targets_found=found, direct=direct)


@dataclass(frozen=True)
class MultiOracle:
    """Walks the shortest tour: p = l."""

    name: str = ORACLE
    strategy: str = ORACLE

    def run(self, env: SceneEnv, task: MultiObjectTask, draw: int, record: bool = False) -> MultiResult:  # noqa: ARG002
        if task.invalid or not math.isfinite(task.l):
            return MultiResult(False, 0.0, task.l, 0, task.invalid or "unreachable", task.start)
        return MultiResult(True, task.l, task.l, 1, "success", task.oracle_cell(), targets_found=len(task.targets))
