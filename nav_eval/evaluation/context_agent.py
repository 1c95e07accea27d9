"""The contextual sub-goal prior in Algorithm 1, and the decision points it learns from.

:class:`ContextAgent` plays Algorithm 1 (:func:`nav_eval.core.agents.run_episode`) with a
scorer of each visible candidate *instance* that reads what the agent has seen in
this episode: at every scan it hands the scorer the candidates and the mask of every
object seen so far (this scan included), and takes the best score (:func:`choose_subgoal`):
it keeps the sub-goal it is walking to while that is still a candidate scoring within the
scorer's ``commit_margin`` of the best (scores change with every scan, and a prior that
follows each change turns back and forth); else the best score, ties by the task grid's
geodesic, then objectId, as :func:`nav_eval.core.agents.rank_chooser`. ``sign=-1`` is its
inversion (a control). The scorer comes from outside (``models.context`` through the
stage), as any object with :class:`DecisionScorer`'s shape.

:func:`decision_points` plays Algorithm 1 on a scene with a seeded chooser (random,
or the target-nearest candidate for a share of the moves) and records its decisions:
for training the scorer on the training scenes. A candidate's label is the geodesic
from its sub-goal cell to the nearest instance of
the query type (:meth:`nav_eval.benchmark.controls.SceneOraclePriorAgent.distances`).
"""
from __future__ import annotations

import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from nav_eval.benchmark.controls import SceneOraclePriorAgent, inverted_name
from nav_eval.benchmark.strata import StrataConfig
from nav_eval.core.agents import EpisodeResult, PolicyConfig, run_episode
from nav_eval.core.env import SceneEnv
from nav_eval.core.task import Task, TaskConfig, make_task
from nav_eval.evaluation.episodes import draw_hard_starts, draw_starts

CONTEXT = "context"


class SceneDecisionScorer(Protocol):
    def scores(self, query: str, candidates: Sequence[int], seen: np.ndarray) -> np.ndarray:
        """(C,) score of each candidate (higher: a better sub-goal)."""


class DecisionScorer(Protocol):
    @property
    def commit_margin(self) -> float:
        """How much lower (in score units) the current sub-goal may score than the best and be kept."""

    def bind(self, scene: str, object_ids: Sequence[str]) -> SceneDecisionScorer:
        """The scorer of one scene whose objects are ``object_ids`` (the environment's order)."""


@dataclass
class ContextAgent:
    name: str
    scorer: DecisionScorer
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    sign: float = 1.0
    #: when a list, every decision is appended to it (:class:`ContextDecision`)
    trace: list[ContextDecision] | None = None
    _bound: dict[str, tuple[SceneEnv, SceneDecisionScorer]] = field(default_factory=dict)

    def bound(self, env: SceneEnv) -> SceneDecisionScorer:
        got = self._bound.get(env.scene)
        if got is None or got[0] is not env:
            got = self._bound[env.scene] = (env, self.scorer.bind(env.scene, env.objects.ids))
        return got[1]

    def run(self, env: SceneEnv, task: Task, draw: int, record: bool = False) -> EpisodeResult:  # noqa: ARG002
        if task.invalid:
            return run_episode(env, task, lambda c, _cell: c[0], self.policy, record)
        scorer = self.bound(env)
        seen = np.zeros(len(env.objects.ids), dtype=bool)
        dist = task.grid.dist_view
        goals = task.subgoal_cells
        visible = env.visible
        query = task.query
        sign = self.sign

        margin = float(self.scorer.commit_margin)
        # an episode that comes back to a scan it made, having seen nothing new, gets the same scores
        memo: dict[tuple[tuple[int, ...], bytes], list[float]] = {}
        current: list[int | None] = [None]
        trace = self.trace

        def choose(candidates: list[int], cell: int) -> int:
            seen[list(visible[cell])] = True
            key = (tuple(candidates), np.packbits(seen).tobytes())
            s = memo.get(key)
            if s is None:
                s = memo[key] = (sign * np.asarray(scorer.scores(query, candidates, seen), dtype=np.float64)).tolist()
            pick = choose_subgoal(candidates, s, current[0], margin, lambda j: dist[cell, goals[j]])
            if trace is not None:
                trace.append(ContextDecision(env.scene, query, cell, tuple(candidates),
                                             tuple(np.flatnonzero(seen).tolist()), current[0], tuple(s), pick))
            current[0] = pick
            return pick

        return run_episode(env, task, choose, self.policy, record)


def choose_subgoal(candidates: Sequence[int], scores: Sequence[float], current: int | None, margin: float,
                   walk: Callable[[int], float]) -> int:
    """The contextual prior's sub-goal: ``current`` while it is a candidate scoring within
    ``margin`` of the best; else the best score, ties by ``walk`` (the geodesic to the
    candidate's sub-goal cell), then the candidate's index (objectId order)."""
    best = max(scores)
    if current is not None and current in candidates and scores[list(candidates).index(current)] >= best - margin:
        return current
    ties = [j for j, v in zip(candidates, scores) if v == best]
    if len(ties) == 1:
        return ties[0]
    return min(ties, key=lambda j: (walk(j), j))


@dataclass(frozen=True)
class ContextDecision:
    """One choice of a :class:`ContextAgent`: what it had and what it took."""

    scene: str
    query: str
    cell: int
    candidates: tuple[int, ...]
    #: every object seen so far in the episode, this scan included (ascending)
    seen: tuple[int, ...]
    #: the sub-goal it was walking to (None: none yet)
    current: int | None
    #: the agent's score of each candidate (its sign applied)
    scores: tuple[float, ...]
    chosen: int


def context_agents(scorer: DecisionScorer, policy: PolicyConfig) -> list[ContextAgent]:
    """The contextual prior and its inversion."""
    return [ContextAgent(CONTEXT, scorer, policy), ContextAgent(inverted_name(CONTEXT), scorer, policy, -1.0)]


@dataclass(frozen=True)
class DecisionPoint:
    scene: str
    query: str
    cell: int
    candidates: tuple[int, ...]
    #: every object seen so far in the episode, this scan included (ascending)
    seen: tuple[int, ...]
    #: metres from each candidate's sub-goal cell to the nearest instance of the query (inf: none reachable)
    labels: tuple[float, ...]


def decision_points(env: SceneEnv, queries: Sequence[str], starts_per_pair: int, seed: int, task_config: TaskConfig,
                    policy: PolicyConfig, max_decisions: int, oracle_share: float = 0.0, hard_starts_per_pair: int = 0,
                    strata: StrataConfig | None = None) -> list[DecisionPoint]:
    """The first ``max_decisions`` decisions of Algorithm 1 from ``starts_per_pair``
    seeded start cells per query type present, in ``queries`` order, and from
    ``hard_starts_per_pair`` start cells of the ``hard`` stratum (``strata``; the
    starts where a prior matters most); at each decision
    the chooser takes, with probability ``oracle_share``, the candidate nearest the
    target (the labels' best, so the decisions cover the states a good prior reaches),
    else a random one (a generator seeded by (seed, scene, query, draw))."""
    present = set(env.objects.types)
    oracle = SceneOraclePriorAgent(policy)
    out: list[DecisionPoint] = []
    for q in queries:
        if q not in present:
            continue
        starts = draw_starts(env, q, starts_per_pair, seed)
        if hard_starts_per_pair > 0:
            starts += draw_hard_starts(env, q, hard_starts_per_pair, seed, task_config, strata or StrataConfig(),
                                       exclude=starts)
        for draw, start in enumerate(starts):
            task = make_task(env, q, start, task_config)
            if not task.invalid:
                rng = random.Random(f"context/{seed}/{env.scene}/{q}/{draw}")
                out += _episode_decisions(env, task, oracle.distances(env, task), rng, policy, max_decisions,
                                          oracle_share)
    return out


def _episode_decisions(env: SceneEnv, task: Task, labels: np.ndarray, rng: random.Random, policy: PolicyConfig,
                       max_decisions: int, oracle_share: float) -> list[DecisionPoint]:
    seen = np.zeros(len(env.objects.ids), dtype=bool)
    taken: list[DecisionPoint] = []

    def choose(candidates: list[int], cell: int) -> int:
        seen[list(env.visible[cell])] = True
        if len(taken) < max_decisions:
            taken.append(DecisionPoint(env.scene, task.query, int(cell), tuple(candidates),
                                       tuple(np.flatnonzero(seen).tolist()),
                                       tuple(float(labels[j]) for j in candidates)))
        if rng.random() < oracle_share:
            return min(candidates, key=lambda j: (labels[j], j))
        return candidates[rng.randrange(len(candidates))]

    run_episode(env, task, choose, policy)
    return taken


def instance_distances(env: SceneEnv, queries: Sequence[str], seed: int, task_config: TaskConfig,
                       policy: PolicyConfig) -> dict[str, np.ndarray]:
    """Per query type present (in ``queries`` order), the walk (metres) from every
    object's sub-goal cell to the nearest instance of the query (the labels of
    :func:`decision_points`, from the component of the query's first seeded start)."""
    present = set(env.objects.types)
    oracle = SceneOraclePriorAgent(policy)
    out: dict[str, np.ndarray] = {}
    for q in queries:
        if q not in present:
            continue
        for start in draw_starts(env, q, 1, seed):
            task = make_task(env, q, start, task_config)
            if not task.invalid:
                out[q] = oracle.distances(env, task)
    return out
