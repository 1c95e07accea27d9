"""The contextual sub-goal prior (models.context, stage train_context, nav_eval's
context agent) on real iTHOR scenes with the stand-in sight (tests/support/nav_standin.py)."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kg import vocabulary
from kg.errors import InputError
from kg.vocabulary import query_types
from models.context.layout import LAYOUT_COLUMNS, SceneLayout, scene_layouts
from models.context.model import ContextScorer, read_model
from models.context.spec import GROUPS, ContextConfig
from models.context.trees import forest_of
from nav_eval.config import MultiConfig, NavConfig, SequentialConfig, TasksConfig
from nav_eval.core.env import SceneEnv, nav_tables
from nav_eval.core.task import make_task
from nav_eval.evaluation.context_agent import CONTEXT, ContextAgent, context_agents
from nav_eval.tasks.evaluation import MULTI, SEQUENTIAL, draw_target_sets
from nav_eval.tasks.multi import JOINT, MultiObjectAgent, MultiObjectTask
from nav_eval.tasks.priors import ContextPrior
from nav_eval.tasks.sequential import MEMORY, SequentialAgent, SequentialTask
from stages.train_context import TRAINED, train
from tests.support.nav_standin import standin_visibility

TRAIN_SCENES = ["FloorPlan1", "FloorPlan2", "FloorPlan201", "FloorPlan301", "FloorPlan401", "FloorPlan402"]
EVAL_SCENES = ["FloorPlan21", "FloorPlan221"]
#: a small model with every feature group (the default leaves some out), so each is exercised
SMALL = {"starts_per_pair": 1, "max_decisions": 4, "max_iter": 20, "min_samples_leaf": 5, "groups": list(GROUPS)}


def seeded_vectors(seed: int) -> tuple[list[str], np.ndarray]:
    types = sorted(vocabulary.query_types())
    return types, np.random.default_rng(seed).normal(size=(len(types), 8)).astype(np.float32)


@pytest.fixture(scope="module")
def tables(ithor_scenes: Path) -> dict[str, pa.Table]:
    names = TRAIN_SCENES + EVAL_SCENES
    scenes = pd.read_parquet(ithor_scenes / "scenes.parquet", columns=["scene", "room_type", "split", "grid_size"])
    objects = pd.read_parquet(ithor_scenes / "objects.parquet")
    reachable = pd.read_parquet(ithor_scenes / "reachable.parquet", columns=["scene", "x", "z"])
    scenes, objects, reachable = (f[f["scene"].isin(names)].reset_index(drop=True)
                                  for f in (scenes, objects, reachable))
    sight = standin_visibility(objects, reachable, vocabulary.query_types())
    objects = objects[sorted({"scene", "pos_x", "pos_z", *LAYOUT_COLUMNS})]
    assert set(scenes["split"]) == {"train", "val"}, scenes
    return {k: pa.Table.from_pandas(f, preserve_index=False)
            for k, f in (("scenes", scenes), ("objects", objects), ("reachable", reachable), ("sight", sight))}


def vectors() -> dict[str, tuple[list[str], np.ndarray]]:
    return {"spatial": seeded_vectors(1), "deepwalk": seeded_vectors(2)}


def trained_json(tables: dict[str, pa.Table], keep: list[str] | None = None, **over: object) -> str:
    t = dict(tables)
    if keep is not None:
        t = {k: v.filter(pa.compute.is_in(v.column("scene"), pa.array(keep))) for k, v in t.items()}
    config = ContextConfig.from_params({**SMALL, **over}, 33)
    trained = train(config, {}, t["scenes"], t["objects"], t["reachable"], t["sight"], vectors(), ["train"])
    return trained.model.to_json()


@pytest.fixture(scope="module")
def model_dir(tables: dict[str, pa.Table], tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("context")
    (folder / "model.json").write_text(trained_json(tables), encoding="utf-8")
    return folder


@pytest.mark.slow
def test_two_runs_equal_bytes_and_evaluation_scenes_change_nothing(tables: dict[str, pa.Table],
                                                                   model_dir: Path) -> None:
    first = (model_dir / "model.json").read_text(encoding="utf-8")
    assert trained_json(tables) == first
    # the same training scenes without the evaluation scenes: the same bytes
    assert trained_json(tables, keep=TRAIN_SCENES) == first
    # and a training scene fewer changes the model
    assert trained_json(tables, keep=TRAIN_SCENES[1:] + EVAL_SCENES) != first


@pytest.mark.slow
def test_model_file_round_trips_and_names_every_column(model_dir: Path) -> None:
    model = read_model(model_dir)
    assert model.to_json() == (model_dir / "model.json").read_text(encoding="utf-8")
    names = model.spec.names
    assert len(names) == len(set(names)) == model.forest.n_features
    assert {c.group for c in model.spec.columns()} == set(GROUPS)
    assert "sim:spatial:candidate" in names and "seen:" + model.spec.types[0] in names


@pytest.mark.slow
def test_forest_predicts_as_scikit_learn() -> None:
    from sklearn.ensemble import HistGradientBoostingRegressor

    rng = np.random.default_rng(0)
    x = rng.normal(size=(600, 5))
    x[rng.random(x.shape) < 0.2] = np.nan
    y = np.nan_to_num(x[:, 0]) * 2 + np.isnan(x[:, 1]) + rng.normal(scale=0.1, size=600)
    fitted = HistGradientBoostingRegressor(max_iter=30, early_stopping=False, random_state=0).fit(x, y)
    forest = forest_of(fitted, 5)
    test = rng.normal(size=(200, 5))
    test[rng.random(test.shape) < 0.2] = np.nan
    np.testing.assert_allclose(forest.predict(test), fitted.predict(test), rtol=0, atol=1e-9)


def scene_setup(tables: dict[str, pa.Table], model_dir: Path, scene: str):
    q = vocabulary.query_types()
    nav = nav_tables(tables["scenes"], tables["objects"], tables["reachable"], tables["sight"], q, 0.01,
                     scene_names=[scene])
    env = nav.env(scene)
    layouts = scene_layouts(nav.scenes, {c: tables["objects"].column(c).to_pylist()
                                         for c in ("scene", *LAYOUT_COLUMNS)}, q)
    return env, layouts, read_model(model_dir)


def perturbed(layout: SceneLayout, hidden: np.ndarray, rng: np.random.Generator) -> SceneLayout:
    """The layout with every attribute of the ``hidden`` objects redrawn."""
    m = len(layout.ids)
    pick = np.flatnonzero(hidden)
    types = list(layout.types)
    pool = sorted(vocabulary.query_types())
    for j in pick:
        types[j] = pool[int(rng.integers(len(pool)))]

    def redraw(a: np.ndarray, scale: float) -> np.ndarray:
        b = a.copy()
        b[pick] = rng.normal(scale=scale, size=b[pick].shape)
        return b

    parent = layout.parent.copy()
    parent[pick] = rng.integers(-1, m, size=len(pick))
    on_floor = layout.on_floor.copy()
    on_floor[pick] = rng.random(len(pick)) < 0.5
    return SceneLayout(layout.scene, layout.room_type, layout.split, layout.ids, tuple(types), redraw(layout.xz, 3),
                       redraw(layout.bottom, 1), redraw(layout.top, 1), np.abs(redraw(layout.size, 1)), parent,
                       on_floor)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), query_pick=st.integers(0, 1000), scan_pick=st.integers(0, 10_000))
def test_an_object_not_seen_changes_no_score(tables: dict[str, pa.Table], model_dir: Path, seed: int,
                                             query_pick: int, scan_pick: int) -> None:
    env, layouts, model = scene_setup(tables, model_dir, EVAL_SCENES[0])
    rng = np.random.default_rng(seed)
    cells = [c for c in range(env.n_cells) if env.visible[c]]
    scans = rng.choice(cells, size=min(3, len(cells)), replace=False)
    seen = np.zeros(len(env.objects.ids), dtype=bool)
    for c in scans:
        seen[list(env.visible[c])] = True
    candidates = list(env.visible[int(scans[scan_pick % len(scans)])])
    query = sorted(set(env.objects.types))[query_pick % len(set(env.objects.types))]
    layout = layouts[env.scene].aligned(env.objects.ids)
    hidden = ~seen
    hidden[candidates] = False
    base = ContextScorer(model, {env.scene: layout}).bind(env.scene, env.objects.ids)
    other = ContextScorer(model, {env.scene: perturbed(layout, hidden, rng)}).bind(env.scene, env.objects.ids)
    assert hidden.any()
    np.testing.assert_array_equal(base.scores(query, candidates, seen), other.scores(query, candidates, seen))


def test_seen_objects_do_change_scores(tables: dict[str, pa.Table], model_dir: Path) -> None:
    env, layouts, model = scene_setup(tables, model_dir, EVAL_SCENES[0])
    layout = layouts[env.scene].aligned(env.objects.ids)
    rng = np.random.default_rng(0)
    seen = np.ones(len(env.objects.ids), dtype=bool)
    changed = 0
    for cell in range(0, env.n_cells, 7):
        candidates = list(env.visible[cell])
        if len(candidates) < 2:
            continue
        hidden = np.ones(len(env.objects.ids), dtype=bool)
        hidden[candidates] = False
        for query in sorted(set(env.objects.types))[:5]:
            a = ContextScorer(model, {env.scene: layout}).bind(env.scene, env.objects.ids)
            b = ContextScorer(model, {env.scene: perturbed(layout, hidden, rng)}).bind(env.scene, env.objects.ids)
            changed += not np.array_equal(a.scores(query, candidates, seen), b.scores(query, candidates, seen))
    assert changed > 0


def test_agent_and_its_inversion_play_the_same_episodes(tables: dict[str, pa.Table], model_dir: Path) -> None:
    env, layouts, model = scene_setup(tables, model_dir, EVAL_SCENES[1])
    nav = NavConfig()
    agent, inverted = context_agents(ContextScorer(model, layouts), nav.policy())
    assert isinstance(agent, ContextAgent) and inverted.name == "inverted-context"
    tc = nav.task("objectnav")
    results = []
    for query in sorted(set(env.objects.types))[:8]:
        task = make_task(env, query, 0, tc)
        a, b = agent.run(env, task, 0, record=True), inverted.run(env, task, 0, record=True)
        assert a.l == b.l and a.p >= 0 and b.p >= 0
        results.append((a.trajectory, b.trajectory))
        # the same episode twice: the same path (the agent keeps no state between episodes)
        assert agent.run(env, task, 0, record=True).trajectory == a.trajectory
    assert any(x != y for x, y in results)


def test_bad_config_and_inputs_are_named(tables: dict[str, pa.Table]) -> None:
    with pytest.raises(InputError, match="context.target"):
        ContextConfig.from_params({"target": "rank"}, 33)
    with pytest.raises(InputError, match=r"unknown key\(s\) \['treees'\]"):
        ContextConfig.from_params({"treees": 3}, 33)
    with pytest.raises(InputError, match="context.embeddings"):
        train(ContextConfig.from_params({**SMALL, "embeddings": ["analogy"]}, 33), {}, tables["scenes"],
              tables["objects"], tables["reachable"], tables["sight"], vectors(), ["train"])
    with pytest.raises(InputError, match="kg.scene_splits"):
        train(ContextConfig.from_params(SMALL, 33), {}, tables["scenes"], tables["objects"], tables["reachable"],
              tables["sight"], vectors(), ["nosuch"])
    assert "analogy" in TRAINED


def test_nav_eval_plays_context_beside_the_controls(tables: dict[str, pa.Table], model_dir: Path) -> None:
    from nav_eval.evaluation.driver import evaluate_all

    env, layouts, model = scene_setup(tables, model_dir, EVAL_SCENES[1])
    config = NavConfig(protocols=("seed", "objectnav"), starts_per_pair=1, hard_starts_per_pair=0,
                       bootstrap_samples=20, permutation_samples=20)
    nav, _ = evaluate_all([env], {}, config, context=ContextScorer(model, layouts))
    df = nav.episodes.to_pandas()
    for protocol in config.protocols:
        mine = df[df["protocol"] == protocol]
        context = mine[mine["embedding"] == "context"][["query", "start", "draw"]].reset_index(drop=True)
        oracle = mine[mine["embedding"] == "scene-oracle-prior"][["query", "start", "draw"]].reset_index(drop=True)
        assert len(context) > 0 and context.equals(oracle)  # the same episodes as every control
        assert (mine["embedding"] == "inverted-context").sum() == len(context)
    assert "context" in nav.summary["benchmark"]["roles"]["embeddings"]


# -- the contextual prior in the multi-object and sequential tasks ------------------------------
@dataclass
class SeenLog:
    """The real scorer, keeping every ``seen`` mask it was handed (what the agent had seen)."""

    base: ContextScorer
    masks: list[np.ndarray] = field(default_factory=list)

    @property
    def commit_margin(self) -> float:
        return self.base.commit_margin

    def bind(self, scene: str, object_ids: Sequence[str]) -> SeenLog:
        bound = self.base.bind(scene, object_ids)
        log = self

        class Bound:
            def scores(self, query: str, candidates: Sequence[int], seen: np.ndarray) -> np.ndarray:
                log.masks.append(seen.copy())
                return bound.scores(query, candidates, seen)

        return Bound()  # type: ignore[return-value]


def task_runs(env: SceneEnv, scorer: Any, draws: int = 4) -> list[tuple[float, int, int, str]]:
    """Every joint multi-object (n = 2) and memory sequential (k = 3) episode of ``scorer``'s
    contextual prior on ``env``: (p, steps, final cell, reason) of each result."""
    nav = NavConfig()
    tc = nav.task("objectnav")
    out = []
    for targets, start in draw_target_sets(env, query_types(), 2, draws, 33, MULTI, 1.0):
        r = MultiObjectAgent(ContextPrior(CONTEXT, scorer), JOINT, nav.policy()).run(
            env, MultiObjectTask.make(env, targets, start, tc), 0)
        out.append((r.p, r.steps, r.final_cell, r.reason))
    for targets, start in draw_target_sets(env, query_types(), 3, draws, 33, SEQUENTIAL, 1.0):
        s = SequentialAgent(ContextPrior(CONTEXT, scorer), MEMORY, nav.policy()).run(
            env, SequentialTask.make(env, targets, start, tc), 0)
        out += [(leg.p, leg.steps, leg.final_cell, leg.reason) for leg in s.legs]
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_an_object_not_seen_changes_no_task_decision(tables: dict[str, pa.Table], model_dir: Path, seed: int) -> None:
    env, layouts, model = scene_setup(tables, model_dir, EVAL_SCENES[0])
    layout = layouts[env.scene].aligned(env.objects.ids)
    logged = SeenLog(ContextScorer(model, {env.scene: layout}))
    base = task_runs(env, logged)
    seen = np.logical_or.reduce(logged.masks)
    assert logged.masks and (~seen).any()
    other = ContextScorer(model, {env.scene: perturbed(layout, ~seen, np.random.default_rng(seed))})
    assert task_runs(env, other) == base


def test_one_target_with_nothing_kept_is_the_context_agent(tables: dict[str, pa.Table], model_dir: Path) -> None:
    env, layouts, model = scene_setup(tables, model_dir, EVAL_SCENES[1])
    scorer = ContextScorer(model, layouts)
    nav = NavConfig()
    for protocol in ("seed", "objectnav"):
        tc = nav.task(protocol)
        for sign, agent in zip((1.0, -1.0), context_agents(scorer, nav.policy())):
            prior = ContextPrior(agent.name, scorer, sign)
            for k, query in enumerate(sorted(set(env.objects.types))[:8]):
                start = 3 * k
                single = agent.run(env, make_task(env, query, start, tc), 0)
                multi = MultiObjectAgent(prior, JOINT, nav.policy()).run(
                    env, MultiObjectTask.make(env, (query,), start, tc), 0)
                assert (multi.p, multi.steps, multi.final_cell, multi.reason) == \
                    (single.p, single.steps, single.final_cell, single.reason)


@pytest.mark.slow
def test_tasks_play_context_and_its_inversion_and_leave_every_other_row_as_it_was(
        tables: dict[str, pa.Table], model_dir: Path) -> None:
    from nav_eval.evaluation.driver import evaluate_all

    envs = [scene_setup(tables, model_dir, s)[0] for s in EVAL_SCENES]
    _, layouts, model = scene_setup(tables, model_dir, EVAL_SCENES[0])
    layouts = {**layouts, **scene_setup(tables, model_dir, EVAL_SCENES[1])[1]}
    config = NavConfig(protocols=("seed", "objectnav"), starts_per_pair=1, hard_starts_per_pair=0,
                       bootstrap_samples=20, permutation_samples=20)
    tasks = TasksConfig(MultiConfig(True, (2, 3), 3), SequentialConfig(True, 3, 3))
    _, plain = evaluate_all(envs, {}, config, tasks)
    _, withc = evaluate_all(envs, {}, config, tasks, context=ContextScorer(model, layouts))
    assert plain is not None and withc is not None
    a, b = plain.episodes.to_pandas(), withc.episodes.to_pandas()
    assert "context" not in set(a["embedding"]) and "context" not in plain.summary["priors"]
    others = b[~b["embedding"].isin(["context", "inverted-context"])].reset_index(drop=True)
    pd.testing.assert_frame_equal(others, a, check_exact=True)
    assert withc.summary["priors"] == [*plain.summary["priors"], "context", "inverted-context"]
    key = ["episode_type", "episode_id", "leg", "protocol"]
    for episode_type, strategies in (("multi", {"greedy-sequential", "joint"}), ("sequential",
                                                                                 {"no-memory", "memory"})):
        mine = b[b["episode_type"] == episode_type]
        want = mine[(mine["embedding"] == "random") & (mine["strategy"] == min(strategies))][key]
        for name in ("context", "inverted-context"):
            for strategy in strategies:
                got = mine[(mine["embedding"] == name) & (mine["strategy"] == strategy)][key]
                assert len(got) > 0 and got.reset_index(drop=True).equals(want.reset_index(drop=True))
    ctx, inv = (b[b["embedding"] == n].reset_index(drop=True) for n in ("context", "inverted-context"))
    assert not ctx["p"].equals(inv["p"])
    g = withc.summary["multi"]["protocols"]["objectnav"]["n"]["all"]
    assert {"context", "inverted-context"} <= {c["prior"] for c in g["comparisons"]}
    assert "context/joint" in g["agents"] and "context/memory" in \
        withc.summary["sequential"]["protocols"]["seed"]["legs"]["1"]["agents"]
    for protocol in config.protocols:  # every summary number of the other priors is the same
        for size, group in plain.summary["multi"]["protocols"][protocol]["n"].items():
            other = withc.summary["multi"]["protocols"][protocol]["n"][size]
            assert {k: v for k, v in other["agents"].items() if "context" not in k} == group["agents"]
            assert [c for c in other["comparisons"] if "context" not in c["prior"]] == group["comparisons"]
        assert withc.summary["sequential"]["protocols"][protocol]["legs"]["2"]["agents"]["random/memory"] == \
            plain.summary["sequential"]["protocols"][protocol]["legs"]["2"]["agents"]["random/memory"]
