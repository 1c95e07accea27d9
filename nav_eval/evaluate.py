"""The whole evaluation: every agent (embedding or baseline) × protocol on the same
episodes, the per-episode table, the summary, the coverage table and example
trajectories. Pure library code: the stage only reads tables and writes results.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import pyarrow as pa

from kg import vocabulary
from kg.errors import InputError
from nav_eval.agents import (
    BASELINES,
    Agent,
    EmbeddingScorer,
    PolicyConfig,
    SimilarityAgent,
    baseline_agent,
)
from nav_eval.env import SceneEnv
from nav_eval.episodes import (
    EPISODE_MODES,
    EVALUATED_SPLITS,
    EpisodeRecord,
    EpisodeSpec,
    make_episodes,
    play,
    select_scenes,
)
from nav_eval.metrics import COVERAGE_SCHEMA, episodes_table, summarize
from nav_eval.task import TASK_TYPES, SeedTask, Task, TaskConfig

log = logging.getLogger(__name__)


class Embedding(Protocol):
    """What the evaluation needs of an embedding table (``models.store.EmbeddingTable``)."""

    def similarity_to_many(self, query: str, names: list[str]) -> np.ndarray: ...

    def has(self, name: str) -> bool: ...


@dataclass(frozen=True)
class NavConfig:
    visible_area_threshold: float = 0.01
    step_multiple: int = 5
    move_mode: str = "fraction"
    accounting: str = "seed"
    protocols: tuple[str, ...] = ("seed", "objectnav")
    success_distance: float = 1.0
    objectnav_auto_stop: bool = True
    seed_success_sq_distance: float = 5.0
    max_path_factor: float = 10.0
    episode_mode: str = "independent"
    starts_per_pair: int = 5
    split: str = "unseen"
    baselines: tuple[str, ...] = ("random", "oracle")
    bootstrap_samples: int = 1000
    confidence: float = 0.95
    seed: int = 33

    def __post_init__(self) -> None:
        """Every value checked here, so a typo fails before any episode is played."""
        for key, value, known in (("episode_mode", self.episode_mode, EPISODE_MODES),
                                  ("split", self.split, tuple(EVALUATED_SPLITS))):
            if value not in known:
                raise InputError(f"nav.{key} must be one of {known}, got {value!r}")
        unknown = [b for b in self.baselines if b not in BASELINES]
        if unknown:
            raise InputError(f"nav.baselines: unknown baseline(s) {unknown}; known: {BASELINES}")
        self.policy()
        for protocol in self.protocols:
            self.task(protocol)

    @classmethod
    def from_params(cls, nav: Mapping[str, Any], seed: int) -> NavConfig:
        known = {f for f in cls.__dataclass_fields__}
        # `models` is read by the stage; any other unknown key is a typo that would
        # silently leave a setting at its default.
        unknown = sorted(set(nav) - known - {"models", "seed"})
        if unknown:
            raise InputError(f"params nav: unknown key(s) {unknown}; known: {sorted(known - {'seed'} | {'models'})}")
        kw = {k: v for k, v in nav.items() if k in known}
        for k in ("protocols", "baselines"):
            if k in kw:
                kw[k] = tuple(kw[k] or ())
        return cls(**kw, seed=int(seed))

    def policy(self) -> PolicyConfig:
        return PolicyConfig(int(self.step_multiple), self.move_mode, float(self.max_path_factor))

    def task(self, protocol: str) -> TaskConfig:
        return TaskConfig(protocol, self.accounting, float(self.success_distance), float(self.seed_success_sq_distance),
                          bool(self.objectnav_auto_stop))

    def unit(self, protocol: str, cell_size: float = 0.25) -> float:
        """Length of one node-step in the protocol's unit (for the l buckets)."""
        return TASK_TYPES[protocol].length_unit(self.accounting, cell_size)


@dataclass
class NavResult:
    episodes: pa.Table
    summary: dict[str, Any]
    coverage: pa.Table
    examples: dict[str, dict[str, Any]]
    specs: list[EpisodeSpec] = field(default_factory=list)


def coverage_table(embeddings: Mapping[str, Embedding], envs: list[SceneEnv], specs: list[EpisodeSpec]) -> pa.Table:
    """Per embedding, every query type played and every candidate type seen (above
    the threshold from some cell): whether the embedding has the name."""
    q_scenes: dict[str, set[str]] = {}
    for s in specs:
        q_scenes.setdefault(s.query, set()).add(s.scene)
    c_scenes: dict[str, set[str]] = {}
    for env in envs:
        seen: list[int] = np.unique([j for row in env.visible for j in row]).tolist() if env.visible else []
        for j in seen:
            c_scenes.setdefault(env.objects.types[int(j)], set()).add(env.scene)
    rows: list[tuple[str, str, str, bool, int]] = []
    for name in sorted(embeddings):
        has = embeddings[name].has
        for role, table in (("query", q_scenes), ("candidate", c_scenes)):
            for t in sorted(table):
                rows.append((name, t, role, bool(has(t)), len(table[t])))
    cols: list[list[Any]] = [list(c) for c in zip(*rows)] if rows else [[] for _ in COVERAGE_SCHEMA]
    return pa.table({f.name: c for f, c in zip(COVERAGE_SCHEMA, cols)}, schema=COVERAGE_SCHEMA)


def _example(envs: dict[str, SceneEnv], specs: list[EpisodeSpec], agent: SimilarityAgent, config: NavConfig,
             limit: int = 1500) -> dict[str, Any] | None:
    """One successful seed-protocol episode with at least 3 sub-goals, replayed with
    its trajectory recorded: the most efficient (highest SPL term) among the first
    ``limit`` episodes, ties to the first."""
    tc = config.task("seed")
    best = None
    for spec in specs[:limit]:
        env = envs[spec.scene]
        task = SeedTask.make(env, spec.query, spec.start, tc)
        r = agent.run(env, task, spec.draw, record=True)
        if r.success and r.steps >= 3:
            eff = r.l / max(r.p, r.l)
            if best is None or eff > best[3]:
                best = (spec, task, r, eff)
    if best is None:
        return None
    spec, task, r, _ = best
    env = envs[spec.scene]
    return {
        "agent": agent.name, "scene": spec.scene, "room_type": spec.room_type, "query": spec.query,
        "start": spec.start, "p": r.p, "l": r.l, "success": r.success,
        "cells_xz": env.cells.round(4).tolist(),
        "path": [int(c) for c in r.cells],
        "subgoals": [{"from_cell": int(c), "object_id": env.objects.ids[j], "object_type": env.objects.types[j],
                      "xz": env.objects.xz[j].round(4).tolist()} for c, j in r.trajectory],
        "objects": [{"object_id": o, "object_type": t, "xz": xz.round(4).tolist()}
                    for o, t, xz in zip(env.objects.ids, env.objects.types, env.objects.xz)],
        "target_xz": env.objects.xz[task.target].round(4).tolist() if task.target >= 0 else None,
    }


def evaluate(all_envs: list[SceneEnv], embeddings: Mapping[str, Embedding], config: NavConfig) -> NavResult:
    """Play every agent on every protocol: one :class:`SimilarityAgent` per
    embedding (by name), then the baselines of ``config.baselines``."""
    envs = select_scenes(all_envs, config.split)
    by_name = {e.scene: e for e in envs}
    specs = make_episodes(envs, vocabulary.query_types(), config.starts_per_pair, config.seed)
    log.info("nav_eval: %d scenes, %d episodes per agent and protocol", len(envs), len(specs))
    policy = config.policy()
    similarity = [SimilarityAgent(name, EmbeddingScorer(embeddings[name].similarity_to_many), policy)
                  for name in sorted(embeddings)]
    agents: list[Agent] = [*similarity, *(baseline_agent(b, config.seed, policy) for b in config.baselines)]
    records: list[EpisodeRecord] = []
    tasks: dict[tuple[str, str, int, TaskConfig], Task] = {}
    for protocol in config.protocols:
        tc = config.task(protocol)
        for agent in agents:
            records.extend(play(by_name, specs, agent, tc, config.episode_mode, tasks))
    table = episodes_table(records)
    df = table.to_pandas()
    units = {p: config.unit(p) for p in config.protocols}
    summary = summarize(df, units, config.bootstrap_samples, config.confidence, config.seed)
    summary["config"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in config.__dict__.items()}
    summary["episodes_per_agent_protocol"] = len(specs)
    summary["scenes"] = len(envs)
    examples = {}
    for agent in similarity:
        ex = _example(by_name, specs, agent, config)
        if ex is not None:
            examples[agent.name] = ex
    return NavResult(table, _clean(summary), coverage_table(embeddings, envs, specs), examples, specs)


def _clean(obj: Any) -> Any:
    """JSON-safe: NaN/inf -> None, numpy scalars -> Python."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj
