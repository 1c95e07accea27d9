"""The benchmark's controls: what a sub-goal prior must beat, and what it could reach.

All of them choose sub-goals inside Algorithm 1 (:func:`nav_eval.core.agents.run_episode`)
on the same episodes as the embeddings, so every comparison is paired:

- ``random`` (:class:`nav_eval.core.agents.RandomAgent`): a uniformly random candidate
  at every scan (a walker that changes its mind; reported, not the floor).
- ``fixed-random`` (:func:`fixed_random_score`), the floor: per seed a random score
  for every (query type, candidate type), the same in every scene and episode, played
  as an embedding would be (a consistent prior with no information). Each of the
  ``nav.floor_seeds`` seeds is an agent ``fixed-random-s<k>`` on the same episodes;
  the benchmark pools them into one agent ``fixed-random`` (each episode's value the
  mean over the seeds) and shows their spread.
- ``inverted-<model>`` (:class:`InvertedScorer`): the same embedding, least similar
  first (a name the embedding lacks still ranks last). An embedding that does not
  beat its inversion carries no spatial signal.
- ``scene-oracle-prior`` (:class:`SceneOraclePriorAgent`), privileged: among the
  visible candidates, the one whose nearest instance of the query type is
  geodesically closest (from the candidate's sub-goal cell to the instance's cell,
  in the task's grid). The ceiling of any sub-goal chooser under Algorithm 1.
- ``cooccurrence-prior`` (:class:`CooccurrencePrior`), not privileged and no
  embedding at all: from the relations of the *training* scenes only,
  score(o | q) = (L(q, o) + w·C(q, o) + 1) / ((1 + w)·n(q) + 2), where n(q) counts
  the training scenes holding type q, C(q, o) those holding both q and o, and
  L(q, o) those where an o is ``near`` a q, holds it or is held by it (``on``/``in``,
  either direction); w = ``nav.cooccurrence_room_weight``, the +1/+2 a Laplace
  smoothing (a pair never seen scores the same as an unknown one).
- ``type-oracle-prior`` (:func:`type_oracle_prior`), privileged: the best a static
  type-to-type table could know, measured on the *evaluation* scenes themselves:
  score(o | q) = − the mean over the evaluated scenes holding both types (connected)
  of the per-scene minimum geodesic between an instance of q and one of o
  (:func:`nav_eval.core.geodesics.type_geodesics`, as ``train_spatial`` measures the
  training scenes). The static ceiling; it lives only in the evaluation's plan,
  never in the embedding store or the service.
- ``oracle`` (:class:`nav_eval.core.agents.OracleAgent`): the shortest path; the
  protocol's ceiling.
"""
from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from kg.errors import InputError
from kg.vocabulary import ROOM_TYPES
from nav_eval.core.agents import (
    EpisodeResult,
    PolicyConfig,
    SubgoalScorer,
    rank_chooser,
    run_episode,
    score_ranks,
)
from nav_eval.core.env import SceneEnv, SceneSource
from nav_eval.core.geodesics import TypeGeodesics, type_geodesics
from nav_eval.core.grid import tie_rounded
from nav_eval.core.task import Task

if TYPE_CHECKING:
    import pandas as pd

RANDOM = "random"
ORACLE = "oracle"
SCENE_ORACLE_PRIOR = "scene-oracle-prior"
COOCCURRENCE_PRIOR = "cooccurrence-prior"
FIXED_RANDOM = "fixed-random"
TYPE_ORACLE_PRIOR = "type-oracle-prior"
INVERTED_PREFIX = "inverted-"
#: relations that put two object types next to each other (``in_room`` is a room's).
LINK_RELATIONS = ("near", "on", "in")
TRAINING_SPLITS = ("train",)


def inverted_name(model: str) -> str:
    return f"{INVERTED_PREFIX}{model}"


def fixed_random_name(k: int) -> str:
    """The agent of the floor's ``k``-th seed."""
    return f"{FIXED_RANDOM}-s{k}"


def fixed_random_score(seed: int, k: int, query: str, name: str) -> float:
    """The floor's score of candidate type ``name`` for ``query`` under its ``k``-th
    seed: uniform on [0, 1), a hash of (seed, k, query, name) alone (platform- and
    order-independent: the same pair scores the same in every scene and run)."""
    digest = hashlib.blake2b(f"{FIXED_RANDOM}/{seed}/{k}/{query}/{name}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big") / 2.0 ** 64


def fixed_random_similarity(seed: int, k: int) -> Callable[[str, Sequence[str]], np.ndarray]:
    """:func:`fixed_random_score` as a ``similarity_to_many`` (it knows every name)."""
    def similarity_to_many(query: str, names: Sequence[str]) -> np.ndarray:
        return np.asarray([fixed_random_score(seed, k, query, n) for n in names], dtype=np.float64)

    return similarity_to_many


def scene_type_geodesics(scene: str, *, scenes: SceneSource) -> TypeGeodesics:
    """One scene's type-to-type geodesics (metres) between its objects of the query
    types (a pure per-scene work item, mapped like the episodes)."""
    env = scenes.env(scene)
    return type_geodesics(env.cells, env.objects.types, env.objects.xz, env.cell_size)


@dataclass(frozen=True)
class TypeOraclePrior:
    """The static ceiling: minus the mean over scenes of the per-scene minimum geodesic
    between two types (module docstring); nan for a pair no evaluated scene connects."""

    types: tuple[str, ...]
    mean_distance: np.ndarray  # (T, T) metres, nan where unmeasured
    scenes: tuple[str, ...]  # the scenes it was measured on
    _index: dict[str, int] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        self._index.update({t: i for i, t in enumerate(self.types)})

    def similarity_to_many(self, query: str, names: Sequence[str]) -> np.ndarray:
        q = self._index.get(query)
        out = np.full(len(names), np.nan)
        if q is None:
            return out
        for k, name in enumerate(names):
            o = self._index.get(name)
            if o is not None:
                out[k] = -self.mean_distance[q, o]
        return out


def type_oracle_prior(per_scene: Mapping[str, TypeGeodesics]) -> TypeOraclePrior:
    """The :class:`TypeOraclePrior` of the evaluated scenes' type geodesics (scene ->
    :func:`scene_type_geodesics`); a scene counts for a pair when both types are in
    it and connected (a finite distance)."""
    types = tuple(sorted({t for g in per_scene.values() for t in g.types}))
    index = {t: i for i, t in enumerate(types)}
    total = np.zeros((len(types), len(types)))
    count = np.zeros((len(types), len(types)))
    for scene in sorted(per_scene):
        g = per_scene[scene]
        idx = np.asarray([index[t] for t in g.types], dtype=np.int64)
        finite = np.isfinite(g.dist)
        total[np.ix_(idx, idx)] += np.where(finite, g.dist, 0.0)
        count[np.ix_(idx, idx)] += finite
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = np.where(count > 0, total / np.maximum(count, 1.0), np.nan)
    return TypeOraclePrior(types, mean, tuple(sorted(per_scene)))


@dataclass
class InvertedScorer:
    """Another scorer's scores negated: least similar first; a missing name (nan) stays last."""

    base: SubgoalScorer

    def object_scores(self, env: SceneEnv, query: str) -> np.ndarray:
        return -np.asarray(self.base.object_scores(env, query), dtype=np.float64)


@dataclass
class SceneOraclePriorAgent:
    """Algorithm 1 with a privileged prior: the candidate nearest (geodesic) to an
    instance of the query type."""

    policy: PolicyConfig = field(default_factory=PolicyConfig)
    name: str = SCENE_ORACLE_PRIOR
    _ranks: dict[tuple[str, str, str, int], tuple[SceneEnv, list[int]]] = field(default_factory=dict)

    def distances(self, env: SceneEnv, task: Task) -> np.ndarray:
        """(M,) geodesic from every object's sub-goal cell to the nearest instance of the
        query type (the instances in the start's component; all of them when none is)."""
        grid = task.grid
        goals = np.asarray(task.subgoal_cells, dtype=np.int64)
        targets = env.type_indices(task.query)
        comp = grid.component[task.start]
        inside = targets[grid.component[env.obj_cell[targets]] == comp]
        cells = goals[inside if len(inside) else targets]
        if len(cells) == 0 or len(goals) == 0:
            return np.full(len(goals), np.inf)
        return grid.dist[np.ix_(goals, cells)].min(axis=1)

    def ranks(self, env: SceneEnv, task: Task) -> list[int]:
        key = (env.scene, task.query, task.grid.accounting, int(task.grid.component[task.start]))
        got = self._ranks.get(key)
        if got is None or got[0] is not env:
            got = self._ranks[key] = (env, score_ranks(-tie_rounded(self.distances(env, task))))
        return got[1]

    def run(self, env: SceneEnv, task: Task, draw: int, record: bool = False) -> EpisodeResult:  # noqa: ARG002
        if task.invalid:
            return run_episode(env, task, lambda c, _cell: c[0], self.policy, record)
        return run_episode(env, task, rank_chooser(self.ranks(env, task), task), self.policy, record)


@dataclass(frozen=True)
class CooccurrencePrior:
    """Scene-count statistics of the training relations (see the module docstring)."""

    types: tuple[str, ...]
    scenes: int  # training scenes counted
    present: np.ndarray  # (T,) n(q)
    together: np.ndarray  # (T, T) C(q, o)
    linked: np.ndarray  # (T, T) L(q, o), symmetric
    room_weight: float = 0.25
    _index: dict[str, int] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        self._index.update({t: i for i, t in enumerate(self.types)})

    def similarity_to_many(self, query: str, names: Sequence[str]) -> np.ndarray:
        """score(o | query) for each name (the Laplace-smoothed value for unknown names)."""
        w = self.room_weight
        q = self._index.get(query)
        n = float(self.present[q]) if q is not None else 0.0
        out = np.empty(len(names))
        for k, name in enumerate(names):
            o = self._index.get(name)
            lc = 0.0 if q is None or o is None else float(self.linked[q, o]) + w * float(self.together[q, o])
            out[k] = (lc + 1.0) / ((1.0 + w) * n + 2.0)
        return out

    def has(self, name: str) -> bool:
        return name in self._index

    def most_similar(self, query: str, candidates: Iterable[str], k: int = 5) -> list[tuple[str, float]]:
        names = sorted(set(candidates) - {query})
        scores = self.similarity_to_many(query, names)
        order = sorted(range(len(names)), key=lambda i: (-scores[i], names[i]))[:k]
        return [(names[i], float(scores[i])) for i in order]


def cooccurrence_prior(relations: pd.DataFrame, room_weight: float = 0.25,
                       splits: Sequence[str] = TRAINING_SPLITS,
                       source: str = "data/relations/relations.parquet") -> CooccurrencePrior:
    """The prior from the rows of relations.parquet (docs/CONTRACTS.md) of the scenes
    whose ``split`` is in ``splits``; every other row is ignored."""
    missing = {"head", "relation", "tail", "scene", "split"} - set(relations.columns)
    if missing:
        raise InputError(f"{source}: missing column(s) {sorted(missing)}")
    if not room_weight >= 0:
        raise InputError(f"nav.cooccurrence_room_weight must be >= 0, got {room_weight!r}")
    rows = relations[relations["split"].isin(list(splits))]
    if len(rows) == 0:
        raise InputError(f"{source}: no relation of a scene of split(s) {list(splits)}: the cooccurrence-prior "
                         "control needs the training scenes' relations")
    rooms = set(ROOM_TYPES)
    heads = rows["head"].astype(str).to_numpy()
    tails = rows["tail"].astype(str).to_numpy()
    rel = rows["relation"].astype(str).to_numpy()
    scene = rows["scene"].astype(str).to_numpy()
    objects = sorted({*heads, *(t for t in tails if t not in rooms)} - rooms)
    index = {t: i for i, t in enumerate(objects)}
    scene_names = sorted(set(scene))
    s_index = {s: i for i, s in enumerate(scene_names)}
    presence = np.zeros((len(scene_names), len(objects)), dtype=np.float64)
    for h, t, sc in zip(heads, tails, scene):
        presence[s_index[sc], index[h]] = 1.0
        if t not in rooms:
            presence[s_index[sc], index[t]] = 1.0
    together = presence.T @ presence
    link = np.zeros((len(scene_names), len(objects), len(objects)), dtype=bool)
    for h, r, t, sc in zip(heads, rel, tails, scene):
        if r in LINK_RELATIONS and t not in rooms:
            a, b = index[h], index[t]
            link[s_index[sc], a, b] = link[s_index[sc], b, a] = True
    linked = link.sum(axis=0).astype(np.float64)
    np.fill_diagonal(together, 0.0)
    np.fill_diagonal(linked, 0.0)
    return CooccurrencePrior(tuple(objects), len(scene_names), presence.sum(axis=0), together, linked,
                             float(room_weight))
