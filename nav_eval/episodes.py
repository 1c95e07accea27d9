"""Episodes: which (scene, query type, start cell) are played, and playing them.

- Scenes: every scene of the evaluated split (``unseen`` = val + test, ``all``).
- Query types: every type of the paper's query list present in the scene.
- Start cells: ``starts_per_pair`` cells drawn without replacement, from a generator
  seeded with (seed, scene, query) through a stable hash, among the cells that share
  a (metric-grid) component with the nearest reachable cell of an instance of the
  query type (start and target in one component, under both accountings).
- ``independent``: every episode starts at its drawn cell: identical episodes for
  every embedding and baseline (a paired comparison).
- ``chained``: the paper's code, which never reset the agent: per scene and start
  draw k, the query types are played in list order, each starting where the
  previous one ended (the first at start draw k).
"""
from __future__ import annotations

import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from kg import vocabulary
from nav_eval.nav_env import SceneEnv
from nav_eval.policy import EpisodeResult, PolicyConfig, RandomScorer, run_episode, run_oracle, score_ranks
from nav_eval.task import TaskConfig, make_task

SPLITS = {"unseen": ("val", "test"), "all": ("train", "val", "test")}
EPISODE_MODES = ("independent", "chained")


def stable_seed(*parts: str) -> list[int]:
    """A platform-independent integer seed sequence from strings (crc32)."""
    return [zlib.crc32(p.encode("utf-8")) for p in parts]


def query_types() -> list[str]:
    """The paper's 111 query types (:func:`kg.vocabulary.query_types`), in list order."""
    return list(vocabulary.query_types())


@dataclass(frozen=True)
class EpisodeSpec:
    scene: str
    room_type: str
    query: str
    start: int
    draw: int  # index of the start draw (0..K-1)


def select_scenes(envs: Iterable[SceneEnv], split: str) -> list[SceneEnv]:
    if split not in SPLITS:
        raise ValueError(f"split must be one of {tuple(SPLITS)}")
    keep = SPLITS[split]
    return [e for e in envs if e.split in keep]


def split_scene_names(scenes, split: str) -> list[str]:
    """Scene names (table order) of the evaluated split, from scenes.parquet rows."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {tuple(SPLITS)}")
    keep = SPLITS[split]
    return [str(n) for n, s in zip(scenes["scene"], scenes["split"]) if s in keep]


def eligible_starts(env: SceneEnv, query: str) -> np.ndarray:
    """Cells in a metric component that holds the nearest cell of an instance."""
    grid = env.grids["metric"]
    idx = env.type_indices(query)
    comps = np.unique(grid.component[env.obj_cell[idx]]) if len(idx) else np.zeros(0, np.int32)
    return np.nonzero(np.isin(grid.component, comps))[0]


def draw_starts(env: SceneEnv, query: str, k: int, seed: int) -> list[int]:
    cells = eligible_starts(env, query)
    if len(cells) == 0:
        return []
    rng = np.random.default_rng([int(seed), *stable_seed(env.scene, query)])
    pick = rng.choice(len(cells), size=min(k, len(cells)), replace=False)
    return [int(cells[i]) for i in pick]


def make_episodes(envs: Iterable[SceneEnv], queries: list[str], starts_per_pair: int, seed: int) -> list[EpisodeSpec]:
    out = []
    for env in envs:
        present = set(env.objects.types)
        for q in queries:
            if q not in present:
                continue
            for d, s in enumerate(draw_starts(env, q, starts_per_pair, seed)):
                out.append(EpisodeSpec(env.scene, env.room_type, q, s, d))
    return out


class EpisodeRecord(NamedTuple):
    """One played episode: the row of ``episodes.parquet`` (a typed, immutable
    tuple: a table of them transposes cheaply)."""

    scene: str
    room_type: str
    query: str
    start: int
    draw: int
    embedding: str
    protocol: str
    success: bool
    p: float
    l: float
    steps: int
    reason: str
    final_cell: int


def _record(spec: EpisodeSpec, start: int, agent: str, protocol: str, r: EpisodeResult) -> EpisodeRecord:
    return EpisodeRecord(
        spec.scene, spec.room_type, spec.query, int(start), spec.draw, agent, protocol,
        bool(r.success), float(r.p), float(r.l), int(r.steps), r.reason, int(r.final_cell),
    )


def play(
    envs: dict[str, SceneEnv],
    episodes: list[EpisodeSpec],
    agent: str,
    scorer,
    task_config: TaskConfig,
    policy_config: PolicyConfig,
    mode: str = "independent",
    task_cache: dict | None = None,
) -> Iterator[EpisodeRecord]:
    """Play every episode with one agent. ``scorer``: a Scorer, or None for the
    oracle. In ``chained`` mode the start of each episode after the first of its
    (scene, draw) chain is where the previous one ended. ``task_cache``: a dict
    shared between agents, so each task is made once."""
    if mode not in EPISODE_MODES:
        raise ValueError(f"episode mode must be one of {EPISODE_MODES}")
    score_cache: dict[tuple[str, str], tuple[np.ndarray, list[int]]] = {}
    tasks = {} if task_cache is None else task_cache
    last_end: dict[tuple[str, int], int] = {}
    for spec in episodes:
        env = envs[spec.scene]
        start = spec.start
        if mode == "chained":
            start = last_end.get((spec.scene, spec.draw), spec.start)
        tkey = (spec.scene, spec.query, start, task_config)
        task = tasks.get(tkey)
        if task is None:
            task = tasks[tkey] = make_task(env, spec.query, start, task_config)
        if scorer is None:
            res = run_oracle(env, task)
        else:
            key = (spec.scene, spec.query)
            got = score_cache.get(key)
            if got is None:
                sc = scorer.object_scores(env, spec.query)
                got = score_cache[key] = (sc, score_ranks(sc))
            rng = scorer.rng((spec.scene, spec.query, spec.draw, task_config.protocol))
            res = run_episode(env, task, got[0], policy_config, rng=rng, ranks=got[1])
        last_end[(spec.scene, spec.draw)] = res.final_cell
        yield _record(spec, start, agent, task_config.protocol, res)


def baseline_scorer(name: str, seed: int):
    """'random' -> RandomScorer; 'oracle' -> None (handled by :func:`play`)."""
    if name == "random":
        return RandomScorer(seed=seed)
    if name == "oracle":
        return None
    raise ValueError(f"unknown baseline {name!r}")
