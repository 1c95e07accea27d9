"""The agents of the evaluation and Algorithm 1 of the paper, which two of them run.

Algorithm 1 (:func:`run_episode`) on cached sight, one iteration per sub-goal:

1. *scan* (:func:`scan`): the union of the 4 views at the current cell, above the
   visible-area threshold, less the instances already reached as sub-goals. Fail
   when nothing is left (``nothing_visible``) or when p >= max_path_factor * l
   (``path_limit``, the reference code's oscillation code -3); stop when the query
   type is in the scan (the task says how the episode ends).
2. *choose* the sub-goal among the candidates: the agent's rule.
3. *move* (:func:`move_fraction`, :func:`move_cells`): plan there (the grid's
   shortest path to the sub-goal's nearest reachable cell) and follow part of it.

The task may also end the search by where the agent stands (``stop_cells``) or
stood before a move (``near_cells``): see :mod:`nav_eval.core.task`.

Move modes, with a plan of T nodes and S = ``step_multiple``:

- ``fraction`` (reference code): if T-1 <= S go all the way, mark the sub-goal
  visited and add S-1 to p; else move floor(T/S) nodes and add that (seed
  accounting). With the metric accounting the same moves add their true length.
- ``cells``: move exactly min(S, T-1) cells and add their length (cells in the
  seed accounting, metres in metric); reaching the sub-goal's cell marks it visited.

Agents (:class:`Agent`):

- :class:`SimilarityAgent`: Algorithm 1 with sub-goal scores from a
  :class:`SubgoalScorer` (an embedding's cosine similarity of each visible type to
  the query; a name the embedding lacks ranks last); ties by geodesic distance to
  the candidate's nearest reachable cell, then objectId.
- :class:`RandomAgent`: Algorithm 1 with a uniformly random candidate per scan,
  from a generator seeded per episode.
- :class:`OracleAgent`: walks the shortest path (p = l).
"""
from __future__ import annotations

import math
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from kg.errors import InputError
from kg.params import default_of
from nav_eval.choices import BASELINES, MOVE_MODES
from nav_eval.config import NavConfig
from nav_eval.core.env import SceneEnv
from nav_eval.core.grid import Grid, tie_rounded
from nav_eval.core.task import Finish, Task


@dataclass(frozen=True)
class PolicyConfig:
    """The policy's settings (:meth:`NavConfig.policy`; the defaults are NavConfig's)."""

    step_multiple: int = int(default_of(NavConfig, "step_multiple"))
    move_mode: str = str(default_of(NavConfig, "move_mode"))
    max_path_factor: float = float(default_of(NavConfig, "max_path_factor"))
    #: safety cap on scan/move iterations (never reached by the seed protocol,
    #: whose p >= factor*l check ends oscillations).
    max_iterations: int = 1000

    def __post_init__(self) -> None:
        if self.move_mode not in MOVES:
            raise InputError(f"nav.move_mode must be one of {MOVE_MODES}, got {self.move_mode!r}")
        if self.step_multiple < 1:
            raise InputError(f"nav.step_multiple must be at least 1, got {self.step_multiple}")


@dataclass
class EpisodeResult:
    success: bool
    p: float
    l: float
    steps: int
    #: success | nothing_visible | path_limit | iteration_limit | stopped_outside | unreachable | no_success_cell
    reason: str
    final_cell: int
    #: (cell before the move, sub-goal object index) per move; only when recorded.
    trajectory: list[tuple[int, int]] = field(default_factory=list)
    cells: list[int] = field(default_factory=list)
    #: how the search ended when the task's rules ended it (None: the search failed)
    finish: Finish | None = None


#: ``choose(candidates, cell) -> sub-goal``: an agent's rule for one episode.
Choose = Callable[[list[int], int], int]


# -- Algorithm 1 ------------------------------------------------------------------
def scan(visible_here: tuple[int, ...], visited: set[int]) -> list[int]:
    """The scan's candidates: objects visible from the cell (ascending index, that
    is objectId order) not yet reached as sub-goals."""
    return [j for j in visible_here if j not in visited]


#: a move's (next cell, cells moved, length added to p, sub-goal reached)
Move = tuple[int, int, float, bool]


def move_fraction(grid: Grid, cell: int, goal: int, step_multiple: int, seed_units: bool) -> Move:
    """The reference code's move: all the way when the plan is short, else a fraction of it."""
    plan = grid.nodes_view[cell, goal]
    if plan - 1 <= step_multiple:
        return goal, plan - 1, float(step_multiple - 1) if seed_units else grid.dist_view[cell, goal], True
    k = plan // step_multiple
    nxt = grid.step_along(cell, goal, k)
    return nxt, k, float(k) if seed_units else grid.dist_view[cell, nxt], False


def move_cells(grid: Grid, cell: int, goal: int, step_multiple: int, seed_units: bool) -> Move:
    """A move of at most ``step_multiple`` cells along the plan."""
    k = min(step_multiple, grid.nodes_view[cell, goal] - 1)
    nxt = grid.step_along(cell, goal, k)
    # a prefix of a plan is a plan: its length is the geodesic
    return nxt, k, float(k) if seed_units else grid.dist_view[cell, nxt], nxt == goal


MOVES = dict(zip(MOVE_MODES, (move_fraction, move_cells), strict=True))


def run_episode(env: SceneEnv, task: Task, choose: Choose, config: PolicyConfig, record: bool = False, *,
                limit: float | None = None, scanned: list[int] | None = None,
                visible: Sequence[tuple[int, ...]] | None = None) -> EpisodeResult:
    """Algorithm 1 for one task, the sub-goals picked by ``choose``. ``record``
    keeps the trajectory (sub-goals and every cell walked).

    For the tasks made of several searches (:mod:`nav_eval.tasks.multi`,
    :mod:`nav_eval.tasks.sequential`): ``limit`` replaces the path limit
    ``max_path_factor * l``; ``scanned`` collects the cells where a scan was made;
    ``visible`` replaces the scan's per-cell object lists (``env.visible``)."""
    l = task.l
    if task.invalid:
        return EpisodeResult(False, 0.0, l, 0, task.invalid, task.start)
    grid = task.grid
    move = MOVES[config.move_mode]
    step_multiple = config.step_multiple
    seed_units = grid.accounting == "seed"
    if limit is None:
        limit = config.max_path_factor * l
    # Plain-Python views of what every iteration looks up.
    if visible is None:
        visible = env.visible
    targets = task.target_set(env)
    goals = task.subgoal_cells
    stop_cells = task.stop_cells
    near_cells = task.near_cells
    visited: set[int] = set()
    cur = task.start
    p = 0.0
    steps = 0
    trajectory: list[tuple[int, int]] = []
    cells = [cur] if record else []

    for _ in range(config.max_iterations):
        if stop_cells is not None and stop_cells[cur]:
            return _ended(task, task.finish_at(cur), p, steps, trajectory, cells, record)
        if scanned is not None:
            scanned.append(cur)
        candidates = scan(visible[cur], visited)
        if not candidates:
            return EpisodeResult(False, p, l, steps, "nothing_visible", cur, trajectory, cells)
        if p >= limit:
            return EpisodeResult(False, p, l, steps, "path_limit", cur, trajectory, cells)
        if not targets.isdisjoint(candidates):
            detected = [j for j in candidates if j in targets]
            return _ended(task, task.found_in_scan(env, cur, detected), p, steps, trajectory, cells, record)
        subgoal = choose(candidates, cur)
        goal = goals[subgoal]
        prev = cur
        cur, k, length, reached = move(grid, prev, goal, step_multiple, seed_units)
        if reached:
            visited.add(subgoal)
        p += length
        steps += 1
        if record:
            trajectory.append((prev, subgoal))
            cells.extend(int(c) for c in grid.path(prev, goal)[1 : k + 1])
        if near_cells is not None and near_cells[prev]:
            return _ended(task, task.finish_at(prev), p, steps, trajectory, cells, record)
    return EpisodeResult(False, p, l, steps, "iteration_limit", cur, trajectory, cells)


def _ended(task: Task, fin: Finish, p: float, steps: int, trajectory: list[tuple[int, int]], cells: list[int],
           record: bool) -> EpisodeResult:
    if record and fin.final_cell != cells[-1]:
        cells.extend(int(c) for c in task.grid.path(cells[-1], fin.final_cell)[1:])
    return EpisodeResult(fin.success, p + fin.cost, task.l, steps, fin.reason, fin.final_cell, trajectory, cells, fin)


# -- sub-goal scores ----------------------------------------------------------------
class SubgoalScorer(Protocol):
    def object_scores(self, env: SceneEnv, query: str) -> np.ndarray:
        """(M,) similarity of every scene object's type to the query (nan = missing)."""


@dataclass
class EmbeddingScorer:
    """Scores from a similarity function ``similarity_to_many(query, [types]) ->
    array`` (an embedding table's cosine; nan for a name the embedding lacks,
    KeyError when it lacks the query). Per-(query, type) values are cached."""

    similarity_to_many: Callable[[str, list[str]], np.ndarray]
    _cache: dict[tuple[str, str], float] = field(default_factory=dict)

    def type_scores(self, query: str, types: list[str]) -> np.ndarray:
        missing = [t for t in types if (query, t) not in self._cache]
        if missing:
            uniq = sorted(set(missing))
            try:
                vals = np.asarray(self.similarity_to_many(query, uniq), dtype=np.float64)
            except KeyError:  # the query itself is missing: every candidate ties
                vals = np.full(len(uniq), np.nan)
            for t, v in zip(uniq, vals):
                self._cache[(query, t)] = float(v)
        return np.asarray([self._cache[(query, t)] for t in types], dtype=np.float64)

    def object_scores(self, env: SceneEnv, query: str) -> np.ndarray:
        return self.type_scores(query, list(env.objects.types))


@dataclass(frozen=True, eq=False)
class SimilarityMatrix:
    """An embedding (or a control's prior) reduced to what the policy reads of it: the
    similarity of each query type to each candidate type, computed once
    (:meth:`of`) and handed to every scene's work as a numpy array, so a process or a
    machine that plays a scene needs neither the table nor its name resolution.

    Its ``similarity_to_many`` gives the values the source gave (each value is the
    source's own, looked up; the sources score every name on its own), and raises
    KeyError for a query the source lacked, as the source does."""

    queries: tuple[str, ...]
    names: tuple[str, ...]
    #: (len(queries), len(names)) float64; a row per query the source has
    values: np.ndarray
    known: tuple[bool, ...]
    _row: dict[str, int] = field(default_factory=dict, compare=False, repr=False)
    _col: dict[str, int] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        self._row.update({q: i for i, q in enumerate(self.queries) if self.known[i]})
        self._col.update({n: j for j, n in enumerate(self.names)})

    @classmethod
    def of(cls, similarity_to_many: Callable[[str, list[str]], np.ndarray], queries: Sequence[str],
           names: Sequence[str]) -> SimilarityMatrix:
        qs, cols = tuple(queries), list(names)
        values = np.full((len(qs), len(cols)), np.nan, dtype=np.float64)
        known = []
        for i, q in enumerate(qs):
            try:
                values[i] = np.asarray(similarity_to_many(q, cols), dtype=np.float64)
            except KeyError:
                known.append(False)
                continue
            known.append(True)
        values.setflags(write=False)
        return cls(qs, tuple(cols), values, tuple(known))

    def similarity_to_many(self, query: str, names: Sequence[str]) -> np.ndarray:
        row = self._row.get(query)
        if row is None:
            raise KeyError(f"{query!r} is not a query of this similarity matrix")
        try:
            cols = [self._col[n] for n in names]
        except KeyError as exc:
            raise ValueError(f"type {exc.args[0]!r} was not among the candidates the matrix was computed for") from None
        return np.asarray(self.values[row, cols], dtype=np.float64)


def score_ranks(scores: np.ndarray) -> list[int]:
    """Rank of each object's score: 0 = most similar, equal scores share a rank, a
    missing name (nan) ranks after every present one."""
    keys = np.where(np.isnan(scores), np.inf, -np.asarray(scores, dtype=np.float64))
    return np.unique(keys, return_inverse=True)[1].reshape(-1).tolist() if len(keys) else []


def rank_chooser(ranks: list[int], task: Task) -> Choose:
    """The candidate of the best (lowest) rank; ties by geodesic distance to the
    candidate's sub-goal cell, then objectId (objects are sorted by id)."""
    rank_of = ranks.__getitem__
    dist = task.grid.dist_view
    goals = task.subgoal_cells

    def best_ranked(candidates: list[int], cell: int) -> int:
        best = min(map(rank_of, candidates))
        ties = [j for j in candidates if ranks[j] == best]
        if len(ties) == 1:
            return ties[0]
        return min(ties, key=lambda j: (tie_rounded(dist[cell, goals[j]]), j))

    return best_ranked


# -- agents -------------------------------------------------------------------------
class Agent(Protocol):
    @property
    def name(self) -> str:
        """The agent's name in the results (an embedding's name, ``random``, ``oracle``)."""

    def run(self, env: SceneEnv, task: Task, draw: int, record: bool = False) -> EpisodeResult:
        """Play one episode (``draw``: the index of its start draw)."""


@dataclass
class SimilarityAgent:
    """Algorithm 1: the sub-goal is the candidate most similar to the query."""

    name: str
    scorer: SubgoalScorer
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    _ranks: dict[tuple[str, str], tuple[SceneEnv, list[int]]] = field(default_factory=dict)

    def ranks(self, env: SceneEnv, query: str) -> list[int]:
        """:func:`score_ranks` of the scene's objects for the query (cached per environment)."""
        key = (env.scene, query)
        got = self._ranks.get(key)
        if got is None or got[0] is not env:
            got = self._ranks[key] = (env, score_ranks(self.scorer.object_scores(env, query)))
        return got[1]

    def chooser(self, env: SceneEnv, task: Task) -> Choose:
        return rank_chooser(self.ranks(env, task.query), task)

    def run(self, env: SceneEnv, task: Task, draw: int, record: bool = False) -> EpisodeResult:  # noqa: ARG002
        return run_episode(env, task, self.chooser(env, task), self.policy, record)


@dataclass(frozen=True)
class RandomAgent:
    """The random sub-goal baseline: a uniformly random candidate per scan, from a
    generator seeded per episode (seed, scene, query, draw, protocol)."""

    seed: int
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    name: str = "random"

    def rng(self, scene: str, query: str, draw: int, protocol: str) -> random.Random:
        # str seeds are hashed with SHA-512 by Python: stable across runs and platforms
        return random.Random("/".join([str(self.seed), scene, query, str(draw), protocol]))

    def run(self, env: SceneEnv, task: Task, draw: int, record: bool = False) -> EpisodeResult:
        randrange = self.rng(env.scene, task.query, draw, task.protocol).randrange

        def uniform(candidates: list[int], cell: int) -> int:  # noqa: ARG001 (a Choose)
            return candidates[randrange(len(candidates))]

        return run_episode(env, task, uniform, self.policy, record)


@dataclass(frozen=True)
class OracleAgent:
    """Walks the shortest path to the task's target: p = l, one step."""

    name: str = "oracle"

    def run(self, env: SceneEnv, task: Task, draw: int, record: bool = False) -> EpisodeResult:  # noqa: ARG002
        if task.invalid or not math.isfinite(task.l):
            return EpisodeResult(False, 0.0, task.l, 0, task.invalid or "unreachable", task.start)
        return EpisodeResult(True, task.l, task.l, 1, "success", task.oracle_cell())




def baseline_agent(name: str, seed: int, policy: PolicyConfig) -> Agent:
    """A baseline agent by its ``nav.baselines`` name."""
    if name == "random":
        return RandomAgent(seed, policy)
    if name == "oracle":
        return OracleAgent()
    raise InputError(f"nav.baselines: unknown baseline {name!r}; known: {BASELINES}")
