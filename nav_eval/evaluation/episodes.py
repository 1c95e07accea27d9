"""Episodes: which (scene, query type, start cell) are played, and playing them.

- Scenes: every scene of the evaluated split (``unseen`` = val + test, ``all``).
- Query types: every type of the paper's query list (``kg.vocabulary.query_types()``)
  present in the scene.
- Start cells: ``starts_per_pair`` cells drawn without replacement, from a generator
  seeded with (seed, scene, query) through a stable hash, among the cells that share
  a (metric-grid) component with the nearest reachable cell of an instance of the
  query type (start and target in one component, under both accountings).
- ``independent``: every episode starts at its drawn cell: identical episodes for
  every embedding and baseline (a paired comparison).
- ``chained``: the paper's code, which never reset the agent: per scene and start
  draw k, the query types are played in list order, each starting where the
  previous one ended (the first at start draw k).
- The *hard supplement* (:func:`make_hard_episodes`, independent mode only): per
  protocol and (scene, query type), ``hard_starts_per_pair`` more start cells drawn
  without replacement among the eligible cells of the ``hard`` stratum
  (:mod:`nav_eval.benchmark.strata`) that no base draw took, from a generator seeded with
  (seed, scene, query, "hard", protocol). Their draw indices follow the base
  draws', so (scene, query, draw) still names one episode; they are played by
  every agent under that protocol only (``episode_set`` ``hard_extra``).
"""
from __future__ import annotations

import zlib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from kg.errors import InputError
from nav_eval.benchmark.strata import StrataConfig, start_strata
from nav_eval.choices import EPISODE_MODES, EVALUATED_SPLITS
from nav_eval.core.agents import Agent, EpisodeResult
from nav_eval.core.env import SceneEnv
from nav_eval.core.task import Task, TaskConfig, make_task

if TYPE_CHECKING:
    import pandas as pd

#: ``episode_set`` of the base draws and of the hard supplement.
BASE_SET = "base"
HARD_EXTRA_SET = "hard_extra"


def stable_seed(*parts: str) -> list[int]:
    """A platform-independent integer seed sequence from strings (crc32)."""
    return [zlib.crc32(p.encode("utf-8")) for p in parts]


def scene_rng(seed: int, scene: str, *tags: str) -> np.random.Generator:
    """The generator of one scene's draws of one kind (``tags``: the query type, the
    task, the size...): seeded by (seed, scene, tags) alone, so a scene's episodes are
    the same whichever scenes are evaluated with it, where and in which order. Every
    episode sampler (single-object starts, the hard supplement, the tasks' target
    sets) draws from one of these."""
    return np.random.default_rng([int(seed), *stable_seed(scene, *tags)])


@dataclass(frozen=True)
class EpisodeSpec:
    scene: str
    room_type: str
    query: str
    start: int
    draw: int  # index of the start draw (0..K-1 base, K.. the hard supplement)
    episode_set: str = BASE_SET


def _scene_splits(split: str) -> tuple[str, ...]:
    if split not in EVALUATED_SPLITS:
        raise InputError(f"nav.split must be one of {tuple(EVALUATED_SPLITS)}, got {split!r}")
    return EVALUATED_SPLITS[split]


def split_scene_names(scenes: pd.DataFrame, split: str) -> list[str]:
    """Scene names (table order) of the evaluated split, from scenes.parquet rows."""
    keep = _scene_splits(split)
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
    rng = scene_rng(seed, env.scene, query)
    pick = rng.choice(len(cells), size=min(k, len(cells)), replace=False)
    return [int(cells[i]) for i in pick]


def make_episodes(envs: Iterable[SceneEnv], queries: Sequence[str], starts_per_pair: int,
                  seed: int) -> list[EpisodeSpec]:
    """Per scene, every query type present (in ``queries`` order), its start draws."""
    out = []
    for env in envs:
        present = set(env.objects.types)
        for q in queries:
            if q not in present:
                continue
            for d, s in enumerate(draw_starts(env, q, starts_per_pair, seed)):
                out.append(EpisodeSpec(env.scene, env.room_type, q, s, d))
    return out


def draw_hard_starts(env: SceneEnv, query: str, k: int, seed: int, task: TaskConfig, strata: StrataConfig,
                     exclude: Iterable[int] = ()) -> list[int]:
    """Up to ``k`` start cells of the ``hard`` stratum under ``task``, none of ``exclude``."""
    cells = eligible_starts(env, query)
    cells = cells[~np.isin(cells, np.fromiter(exclude, dtype=np.int64))]
    if k <= 0 or len(cells) == 0:
        return []
    st = start_strata(env, query, cells, task, strata)
    hard = cells[st.stratum == "hard"]
    if len(hard) == 0:
        return []
    rng = scene_rng(seed, env.scene, query, "hard", task.protocol)
    pick = rng.choice(len(hard), size=min(k, len(hard)), replace=False)
    return [int(hard[i]) for i in pick]


def make_hard_episodes(envs: Iterable[SceneEnv], base: Sequence[EpisodeSpec], k: int, seed: int,
                       task: TaskConfig, strata: StrataConfig) -> list[EpisodeSpec]:
    """The hard supplement of ``base`` under one protocol (see the module docstring),
    in the order of ``base``'s (scene, query) pairs."""
    if k <= 0:
        return []
    by_scene = {e.scene: e for e in envs}
    pairs: dict[tuple[str, str], list[EpisodeSpec]] = {}
    for spec in base:
        pairs.setdefault((spec.scene, spec.query), []).append(spec)
    out = []
    for (scene, query), specs in pairs.items():
        first = max(s.draw for s in specs) + 1
        starts = draw_hard_starts(by_scene[scene], query, k, seed, task, strata, (s.start for s in specs))
        out += [EpisodeSpec(scene, specs[0].room_type, query, s, first + i, HARD_EXTRA_SET)
                for i, s in enumerate(starts)]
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
    episode_set: str


def _record(spec: EpisodeSpec, start: int, agent: str, protocol: str, r: EpisodeResult) -> EpisodeRecord:
    return EpisodeRecord(
        spec.scene, spec.room_type, spec.query, int(start), spec.draw, agent, protocol,
        bool(r.success), float(r.p), float(r.l), int(r.steps), r.reason, int(r.final_cell), spec.episode_set,
    )


def play(
    envs: dict[str, SceneEnv],
    episodes: list[EpisodeSpec],
    agent: Agent,
    task_config: TaskConfig,
    mode: str = "independent",
    task_cache: dict[tuple[str, str, int, TaskConfig], Task] | None = None,
) -> Iterator[EpisodeRecord]:
    """Play every episode with one agent. In ``chained`` mode the start of each
    episode after the first of its (scene, draw) chain is where the previous one
    ended. ``task_cache``: a dict shared between agents, so each task is made once."""
    if mode not in EPISODE_MODES:
        raise InputError(f"nav.episode_mode must be one of {EPISODE_MODES}, got {mode!r}")
    chained = mode == "chained"
    tasks = {} if task_cache is None else task_cache
    last_end: dict[tuple[str, int], int] = {}
    for spec in episodes:
        env = envs[spec.scene]
        start = last_end.get((spec.scene, spec.draw), spec.start) if chained else spec.start
        key = (spec.scene, spec.query, start, task_config)
        task = tasks.get(key)
        if task is None:
            task = tasks[key] = make_task(env, spec.query, start, task_config)
        res = agent.run(env, task, spec.draw)
        last_end[(spec.scene, spec.draw)] = res.final_cell
        yield _record(spec, start, agent.name, task_config.protocol, res)
