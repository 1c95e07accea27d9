"""Algorithm 1 of the paper: similarity-guided search on cached sight.

Loop: scan (union of the 4 views); drop visited instances; fail when nothing is
left (``nothing_visible``) or when p >= max_path_factor * l (``path_limit``, the
reference code's oscillation code -3); stop when the task says the query is found;
else the sub-goal is the unvisited visible instance whose type is most similar to
the query (cosine; a name missing from the embedding ranks last), ties by geodesic
distance to its nearest reachable cell, then objectId; plan there; move a part of
the plan:

- ``fraction`` (reference code): plan of T nodes; if T-1 <= STEP_MULTIPLE go all
  the way, mark the sub-goal visited and add STEP_MULTIPLE-1 to p; else move
  floor(T/STEP_MULTIPLE) nodes and add that (seed accounting). With the metric
  accounting the same moves add their true length in metres.
- ``cells``: move exactly min(STEP_MULTIPLE, T-1) cells and add their true length
  (cells moved in the seed accounting, metres in metric); reaching the sub-goal's
  cell marks it visited.

Scores come from a :class:`Scorer`: fixed per-type similarities (an embedding) or a
seeded random draw per scan (the random baseline). The oracle baseline walks the
shortest path (:func:`run_oracle`).
"""
from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from nav_eval.nav_env import SceneEnv
from nav_eval.task import Finish, Task

MOVE_MODES = ("fraction", "cells")


@dataclass(frozen=True)
class PolicyConfig:
    step_multiple: int = 5
    move_mode: str = "fraction"
    max_path_factor: float = 10.0
    #: safety cap on scan/move iterations (never reached by the seed protocol,
    #: whose p >= factor*l check ends oscillations).
    max_iterations: int = 1000


@dataclass
class EpisodeResult:
    success: bool
    p: float
    l: float
    steps: int
    reason: str  # success | nothing_visible | path_limit | iteration_limit | stopped_outside | unreachable | no_success_cell
    final_cell: int
    #: (cell before the move, sub-goal object index) per move; only when recorded.
    trajectory: list[tuple[int, int]] = field(default_factory=list)
    cells: list[int] = field(default_factory=list)


class Scorer(Protocol):
    def object_scores(self, env: SceneEnv, query: str) -> np.ndarray:
        """(M,) similarity of every scene object's type to the query (nan = missing)."""

    def rng(self, key: tuple) -> random.Random | None:
        """A per-episode generator for randomised scorers, else None."""


@dataclass
class SimilarityScorer:
    """Scores from a similarity function ``sim(query, [types]) -> array`` (nan for
    a name the embedding lacks). Per-(query, type) values are cached."""

    name: str
    similarity_to_many: Callable[[str, list[str]], np.ndarray]
    _cache: dict = field(default_factory=dict)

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

    def rng(self, key: tuple) -> None:
        return None


@dataclass
class RandomScorer:
    """The random sub-goal baseline: a uniformly random unvisited visible object
    per scan, from a generator seeded per episode (seed, scene, query, draw,
    protocol)."""

    seed: int
    name: str = "random"

    def object_scores(self, env: SceneEnv, query: str) -> np.ndarray:
        return np.zeros(len(env.objects.ids))

    def rng(self, key: tuple) -> random.Random:
        # str seeds are hashed with SHA-512 by Python: stable across runs and platforms
        return random.Random("/".join([str(self.seed), *map(str, key)]))


def score_ranks(scores: np.ndarray) -> list[int]:
    """Rank of each object's score: 0 = most similar, equal scores share a rank, a
    missing name (nan) ranks after every present one."""
    keys = np.where(np.isnan(scores), np.inf, -np.asarray(scores, dtype=np.float64))
    return np.unique(keys, return_inverse=True)[1].reshape(-1).tolist() if len(keys) else []


def run_episode(
    env: SceneEnv,
    task: Task,
    scores: np.ndarray,
    config: PolicyConfig,
    rng: random.Random | None = None,
    record: bool = False,
    ranks: list[int] | None = None,
) -> EpisodeResult:
    """Run Algorithm 1 for one task. ``scores``: (M,) per-object similarity to the
    query (nan ranks last); ``ranks``: :func:`score_ranks` of it, if already known."""
    if task.invalid:
        return EpisodeResult(False, 0.0, task.l, 0, task.invalid, task.start)
    grid = task.grid
    seed_acc = grid.accounting == "seed"
    S = int(config.step_multiple)
    fraction = config.move_mode == "fraction"
    if config.move_mode not in MOVE_MODES:
        raise ValueError(f"move_mode must be one of {MOVE_MODES}")
    limit = config.max_path_factor * task.l
    query = task.query
    comp = int(grid.component[task.start])
    goal_cells = env.nearest_cell_in_component(grid.accounting, comp)
    dist = grid.dist
    nodes = grid.nodes
    group = score_ranks(scores) if ranks is None else ranks
    goal_list = goal_cells.tolist()
    visible = env.visible
    visited: set[int] = set()
    cur = task.start
    p = 0.0
    steps = 0
    traj: list[tuple[int, int]] = []
    cells = [cur] if record else []

    def done(fin: Finish) -> EpisodeResult:
        if record and fin.final_cell != cells[-1]:
            cells.extend(int(c) for c in grid.path(cells[-1], fin.final_cell)[1:])
        return EpisodeResult(fin.success, p + fin.cost, task.l, steps, fin.reason, fin.final_cell, traj, cells)

    # Plain-Python views of what every iteration looks up.
    at_goal = task.success_mask.tolist() if task.success_mask is not None and task.auto_stop else None
    targets = set(env.type_indices(query).tolist())
    near_check = task.protocol == "seed"
    if near_check:
        target_d2 = env.obj_dist2[task.target].tolist()
        sq = task.sq_distance
    getg = group.__getitem__

    for _ in range(config.max_iterations):
        if at_goal is not None and at_goal[cur]:
            return done(task.stop_here(env, cur))
        cand = [j for j in visible[cur] if j not in visited]
        if not cand:
            return EpisodeResult(False, p, task.l, steps, "nothing_visible", cur, traj, cells)
        if p >= limit:
            return EpisodeResult(False, p, task.l, steps, "path_limit", cur, traj, cells)
        if not targets.isdisjoint(cand):
            return done(task.found_in_scan(env, cur, [j for j in cand if j in targets]))
        if rng is not None:
            sub = cand[rng.randrange(len(cand))]  # uniform among the candidates
        else:
            best = min(map(getg, cand))
            ties = [j for j in cand if group[j] == best]
            if len(ties) == 1:
                sub = ties[0]
            else:  # geodesic distance, then objectId (objects are sorted by id)
                drow = dist[cur]
                sub = min(ties, key=lambda j: (float(drow[goal_list[j]]), j))
        g = goal_list[sub]
        T = int(nodes[cur, g])
        prev = cur
        if fraction:
            if T - 1 <= S:
                nxt = g
                visited.add(sub)
                k = T - 1
                inc = float(S - 1) if seed_acc else float(dist[cur, g])
            else:
                k = T // S
                nxt = grid.step_along(cur, g, k)
                inc = float(k) if seed_acc else float(dist[cur, nxt])
        else:
            k = min(S, T - 1)
            nxt = grid.step_along(cur, g, k)
            if nxt == g:
                visited.add(sub)
            inc = float(k) if seed_acc else float(dist[cur, nxt])  # a prefix of a plan is a plan
        p += inc
        cur = nxt
        steps += 1
        if record:
            traj.append((prev, sub))
            cells.extend(int(c) for c in grid.path(prev, g)[1 : k + 1])
        if near_check and target_d2[prev] <= sq:
            return done(task.found_near(env, prev))
    return EpisodeResult(False, p, task.l, steps, "iteration_limit", cur, traj, cells)


def run_oracle(env: SceneEnv, task: Task) -> EpisodeResult:
    """The oracle: walks the shortest path to the target; p = l."""
    if task.invalid or not math.isfinite(task.l):
        return EpisodeResult(False, 0.0, task.l, 0, task.invalid or "unreachable", task.start)
    if task.protocol == "seed":
        final = task.target_cell
    else:
        d = np.where(task.success_mask, task.grid.dist[task.start], np.inf)
        final = int(np.argmin(d))
    return EpisodeResult(True, task.l, task.l, 1, "success", final)
