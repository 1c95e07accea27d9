"""Sub-goal priors over several targets: how the multi-object and sequential agents
pick Algorithm 1's sub-goals.

A :class:`Prior` gives, per episode, a function from a search segment (a task and
the per-target tasks it searches for, see :mod:`nav_eval.tasks.multi`) to the chooser
that :func:`nav_eval.core.agents.run_episode` calls. With one target each prior is
exactly the single-object agent of the same name (the same ranks, ties and random
stream), so a one-target search plays as the single-object episode.

- :class:`SimilarityPrior`: an embedding's (or a control's) per-target object
  scores (a :class:`nav_eval.core.agents.SubgoalScorer`) combined over the remaining
  targets by ``joint``: ``max`` (an object is as good as it is for its best
  target; a name the scorer lacks for every target ranks last) or ``softmax``
  (τ·log Σₜ exp(sₜ/τ) over the targets the scorer knows, τ = ``temperature``: an
  object that suits several targets scores above one that suits only one).
  Ranks, ties (geodesic distance, then objectId) as :class:`nav_eval.core.agents.SimilarityAgent`.
- :class:`RandomPrior`: a uniformly random candidate per scan from a generator
  seeded per episode with (seed, scene, the targets joined by ``+``, draw,
  protocol), one stream for the whole episode.
- :class:`SceneOraclePrior` (privileged): the candidate whose sub-goal cell is
  geodesically nearest to an instance of any remaining target (the minimum over
  the targets of :meth:`nav_eval.benchmark.controls.SceneOraclePriorAgent.distances`).
- :class:`ContextPrior`: the contextual scorer
  (:class:`nav_eval.evaluation.context_agent.DecisionScorer`) of each candidate
  *instance* per remaining target, given what the agent has seen: the objects it
  keeps from before the search (``kept``: in the multi-object task every object
  seen earlier in the episode; in the sequential task the memory agent's
  remembered objects, none for ``no-memory``) and every scan of this search. Its
  scores (minus a predicted walk: higher is better) are combined over the targets
  by ``joint`` as the similarities are; the sub-goal is
  :func:`nav_eval.evaluation.context_agent.choose_subgoal`'s (kept within
  ``commit_margin``, per search). ``sign=-1`` is its inversion (a control). With one
  target and nothing kept it is exactly :class:`nav_eval.evaluation.context_agent.ContextAgent`.
"""
from __future__ import annotations

import random
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from kg.errors import InputError
from nav_eval.benchmark.controls import RANDOM, SCENE_ORACLE_PRIOR, SceneOraclePriorAgent
from nav_eval.choices import JOINT_SCORES
from nav_eval.core.agents import Choose, SubgoalScorer, rank_chooser, score_ranks
from nav_eval.core.env import SceneEnv
from nav_eval.core.grid import tie_rounded
from nav_eval.core.task import Task
from nav_eval.evaluation.context_agent import DecisionScorer, SceneDecisionScorer, choose_subgoal

#: ``chooser(segment task, the per-target tasks it searches for, the objects the agent
#: saw before this search and keeps) -> Choose``
ChooserFor = Callable[[Task, Sequence[Task], Collection[int]], Choose]


class Prior(Protocol):
    @property
    def name(self) -> str:
        """The prior's name in the results (an embedding's or a control's)."""

    def episode(self, env: SceneEnv, label: str, draw: int, protocol: str) -> ChooserFor:
        """The chooser maker of one episode (``label``: its targets joined by ``+``)."""


def joint_scores(scores: np.ndarray, joint: str = "max", temperature: float = 0.1) -> np.ndarray:
    """(T, M) per-target object scores (nan = unknown) -> (M,) joint scores."""
    s = np.asarray(scores, dtype=np.float64)
    if s.shape[0] == 1:
        return s[0]
    known = ~np.isnan(s)
    anyk = known.any(axis=0)
    if joint == "max":
        out = np.where(anyk, np.max(np.where(known, s, -np.inf), axis=0), np.nan)
        return np.asarray(out, dtype=np.float64)
    if joint == "softmax":
        z = np.where(known, s / temperature, -np.inf)
        m = np.max(z, axis=0)
        m = np.where(anyk, m, 0.0)
        with np.errstate(divide="ignore"):
            lse = m + np.log(np.exp(z - m[None, :]).sum(axis=0))
        return np.where(anyk, temperature * lse, np.nan)
    raise InputError(f"nav.multi.joint_score must be one of {JOINT_SCORES}, got {joint!r}")


def check_joint(joint: str, temperature: float) -> None:
    if joint not in JOINT_SCORES:
        raise InputError(f"nav.multi.joint_score must be one of {JOINT_SCORES}, got {joint!r}")
    if not temperature > 0:
        raise InputError(f"nav.multi.temperature must be positive, got {temperature!r}")


@dataclass
class SimilarityPrior:
    """Per-target scores of a scorer, combined over the remaining targets (module docstring)."""

    name: str
    scorer: SubgoalScorer
    joint: str = "max"
    temperature: float = 0.1
    _ranks: dict[tuple[str, tuple[str, ...]], tuple[SceneEnv, list[int]]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_joint(self.joint, self.temperature)

    def ranks(self, env: SceneEnv, queries: Sequence[str]) -> list[int]:
        """Ranks of the scene's objects for the targets (cached per environment and target set)."""
        key = (env.scene, tuple(sorted(queries)))
        got = self._ranks.get(key)
        if got is None or got[0] is not env:
            per = np.stack([np.asarray(self.scorer.object_scores(env, q), dtype=np.float64) for q in key[1]])
            got = self._ranks[key] = (env, score_ranks(joint_scores(per, self.joint, self.temperature)))
        return got[1]

    def episode(self, env: SceneEnv, label: str, draw: int, protocol: str) -> ChooserFor:  # noqa: ARG002
        def chooser(task: Task, targets: Sequence[Task], kept: Collection[int]) -> Choose:  # noqa: ARG001
            return rank_chooser(self.ranks(env, [t.query for t in targets]), task)

        return chooser


@dataclass(frozen=True)
class RandomPrior:
    """A uniformly random candidate (module docstring)."""

    seed: int
    name: str = RANDOM

    def episode(self, env: SceneEnv, label: str, draw: int, protocol: str) -> ChooserFor:
        # the stream of nav_eval.core.agents.RandomAgent for a one-target label
        randrange = random.Random("/".join([str(self.seed), env.scene, label, str(draw), protocol])).randrange

        def uniform(candidates: list[int], cell: int) -> int:  # noqa: ARG001 (a Choose)
            return candidates[randrange(len(candidates))]

        def chooser(task: Task, targets: Sequence[Task], kept: Collection[int]) -> Choose:  # noqa: ARG001
            return uniform

        return chooser


@dataclass
class SceneOraclePrior:
    """The privileged prior: nearest (geodesic) to an instance of any remaining target."""

    name: str = SCENE_ORACLE_PRIOR
    _single: SceneOraclePriorAgent = field(default_factory=SceneOraclePriorAgent)
    _ranks: dict[tuple[str, tuple[str, ...], str, int], tuple[SceneEnv, list[int]]] = field(default_factory=dict)

    def ranks(self, env: SceneEnv, targets: Sequence[Task]) -> list[int]:
        first = targets[0]
        key = (env.scene, tuple(sorted(t.query for t in targets)), first.grid.accounting,
               int(first.grid.component[first.start]))
        got = self._ranks.get(key)
        if got is None or got[0] is not env:
            dist = np.min(np.stack([self._single.distances(env, t) for t in targets]), axis=0)
            got = self._ranks[key] = (env, score_ranks(-tie_rounded(dist)))
        return got[1]

    def episode(self, env: SceneEnv, label: str, draw: int, protocol: str) -> ChooserFor:  # noqa: ARG002
        def chooser(task: Task, targets: Sequence[Task], kept: Collection[int]) -> Choose:  # noqa: ARG001
            return rank_chooser(self.ranks(env, targets), task)

        return chooser


@dataclass
class ContextPrior:
    """The contextual scorer's per-target scores of the candidates, given what was seen (module docstring)."""

    name: str
    scorer: DecisionScorer
    sign: float = 1.0
    joint: str = "max"
    temperature: float = 0.1
    _bound: dict[str, tuple[SceneEnv, SceneDecisionScorer]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_joint(self.joint, self.temperature)

    def bound(self, env: SceneEnv) -> SceneDecisionScorer:
        got = self._bound.get(env.scene)
        if got is None or got[0] is not env:
            got = self._bound[env.scene] = (env, self.scorer.bind(env.scene, env.objects.ids))
        return got[1]

    def episode(self, env: SceneEnv, label: str, draw: int, protocol: str) -> ChooserFor:  # noqa: ARG002
        scorer = self.bound(env)
        margin = float(self.scorer.commit_margin)
        visible = env.visible
        sign, joint, temperature = self.sign, self.joint, self.temperature
        n = len(env.objects.ids)
        # a scan made again with nothing new seen gets the same scores
        memo: dict[tuple[tuple[str, ...], tuple[int, ...], bytes], list[float]] = {}

        def chooser(task: Task, targets: Sequence[Task], kept: Collection[int]) -> Choose:
            queries = tuple(t.query for t in targets)
            seen = np.zeros(n, dtype=bool)
            seen[list(kept)] = True
            dist = task.grid.dist_view
            goals = task.subgoal_cells
            current: list[int | None] = [None]

            def choose(candidates: list[int], cell: int) -> int:
                seen[list(visible[cell])] = True
                key = (queries, tuple(candidates), np.packbits(seen).tobytes())
                s = memo.get(key)
                if s is None:
                    per = np.stack([sign * np.asarray(scorer.scores(q, candidates, seen), dtype=np.float64)
                                    for q in queries])
                    s = memo[key] = joint_scores(per, joint, temperature).tolist()
                pick = choose_subgoal(candidates, s, current[0], margin, lambda j: dist[cell, goals[j]])
                current[0] = pick
                return pick

            return choose

        return chooser
