"""``POST /v1/rank`` chooses what nav_eval's policy chooses: recorded scans of real episodes
of Algorithm 1 replayed through a real `pipeline serve` (a subprocess on a free loopback
port, ended by its PID).

Each scan is one sub-goal choice of :class:`nav_eval.core.agents.SimilarityAgent` inside
:func:`nav_eval.core.agents.run_episode`: the query, the visible candidates' types in the
policy's tie order (geodesic distance to the candidate's sub-goal cell, then objectId)
and the position the policy chose. Two sets:

- recorded from the real pipeline: the 120 iTHOR scenes acquired, the visibility
  stage's cast of 8 unseen scenes, 3 starts per (scene, query type), both protocols,
  the paper's two released tables (``python -m tests.support.policy_scans`` records the
  same from a project's own outputs);
- the real scenes with the occlusion-free stand-in sight of tests.support.nav_standin.
"""
from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
import yaml

pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")
httpx = pytest.importorskip("httpx")

from tests.conftest import ROOT  # noqa: E402
from tests.support.policy_scans import record_scans, reference_tables  # noqa: E402
from tests.support.serve import Server, start_server  # noqa: E402


@pytest.fixture(scope="module")
def real_sight(tmp_path_factory: pytest.TempPathFactory, ithor_scenes: Path) -> pd.DataFrame:
    """The visibility stage's real cast of the recorded scenes (its own project folder)."""
    from pipeline.stage import StageContext
    from stages.visibility import run
    from tests.support.policy_scans import RECORDED_SCENES

    root = tmp_path_factory.mktemp("sight")
    (root / "data").mkdir()
    (root / "data" / "scenes").symlink_to(ithor_scenes)
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["sight"]["scenes"] = list(RECORDED_SCENES)
    run(StageContext(root=root, params=params))
    return pd.read_parquet(root / "data" / "visibility" / "visibility.parquet",
                           columns=["scene", "cell", "object_id", "area_fraction", "visible_pixels"])


@pytest.fixture(scope="module")
def tables(tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> tuple[Path, dict[str, Any]]:
    store = tmp_path_factory.mktemp("policy") / "store"
    return store, reference_tables(store, shared_data)


@pytest.fixture(scope="module")
def server(tables: tuple[Path, dict[str, Any]]) -> Iterator[Server]:
    store, _ = tables
    s = start_server(store, None, store.parent)
    yield s
    s.stop()


def replay(server: Server, scans: list[dict[str, Any]], batch: int = 512) -> list[dict[str, Any]]:
    """Every scan through ``POST /v1/rank`` (batches per model and version), in order."""
    answers: list[dict[str, Any]] = [{}] * len(scans)
    by_table: dict[tuple[str, str], list[int]] = {}
    for i, s in enumerate(scans):
        by_table.setdefault((s["model"], s["version"]), []).append(i)
    with server.client() as http:
        for (model, version), rows in by_table.items():
            for k in range(0, len(rows), batch):
                part = rows[k:k + batch]
                r = http.post("/v1/rank", json={
                    "model": model, "version": version, "unknown_query": "tie",
                    "queries": [{"query": scans[i]["query"], "candidates": scans[i]["candidates"]} for i in part]})
                assert r.status_code == 200, r.text
                assert r.json()["version"] == version
                for i, result in zip(part, r.json()["results"]):
                    answers[i] = result
    return answers


def check(server: Server, scans: list[dict[str, Any]]) -> dict[str, int]:
    answers = replay(server, scans)
    wrong = [(s, a["choice"]) for s, a in zip(scans, answers) if a["choice"] != s["choice"]]
    assert wrong == [], f"{len(wrong)} of {len(scans)} choices differ, e.g. {wrong[:3]}"
    # How often the tie rule decided: the best rank shared by several candidates.
    tied = sum(1 for a in answers if sum(x["rank"] == a["ranked"][0]["rank"] for x in a["ranked"]) > 1)
    later = sum(1 for s in scans if s["choice"] > 0)
    return {"scans": len(scans), "tied_at_the_top": tied, "choice_not_nearest": later}


@pytest.mark.slow
def test_rank_replays_the_scans_of_real_episodes(server: Server, tables: tuple[Path, dict[str, Any]],
                                                 ithor_scenes: Path, real_sight: pd.DataFrame) -> None:
    from kg.vocabulary import query_types
    from nav_eval.config import NavConfig
    from nav_eval.core.env import build_scene_envs
    from tests.support.policy_scans import RECORDED_SCENES

    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    nav = NavConfig.from_params(params["nav"], params["seed"])
    envs = build_scene_envs(
        pd.read_parquet(ithor_scenes / "scenes.parquet"),
        pd.read_parquet(ithor_scenes / "objects.parquet",
                        columns=["scene", "object_id", "object_type", "pos_x", "pos_z"]),
        pd.read_parquet(ithor_scenes / "reachable.parquet"), real_sight, query_types(), nav.visible_area_threshold,
        scene_names=list(RECORDED_SCENES))
    _, loaded = tables
    scans = record_scans(envs, loaded, nav, starts_per_pair=3)
    stats = check(server, scans)
    assert stats["scans"] == len(scans) > 5000
    assert {s["protocol"] for s in scans} == {"seed", "objectnav"}
    # Both halves of the rule were exercised: the similarity picked a farther candidate,
    # and the tie order (nearest, then objectId) picked among equals.
    assert stats["choice_not_nearest"] > 1000 and stats["tied_at_the_top"] > 100, stats


def test_rank_replays_scans_recorded_now(server: Server, tables: tuple[Path, dict[str, Any]],
                                         ithor_scenes: Path) -> None:
    from kg.vocabulary import query_types
    from nav_eval.config import NavConfig
    from nav_eval.core.env import build_scene_envs
    from tests.support.nav_standin import standin_visibility

    objects = pd.read_parquet(ithor_scenes / "objects.parquet")
    reachable = pd.read_parquet(ithor_scenes / "reachable.parquet")
    names = ["FloorPlan1", "FloorPlan205", "FloorPlan310", "FloorPlan417"]
    sight = standin_visibility(objects[objects.scene.isin(names)], reachable[reachable.scene.isin(names)],
                               query_types())
    envs = build_scene_envs(pd.read_parquet(ithor_scenes / "scenes.parquet"), objects, reachable, sight,
                            query_types(), 0.01, scene_names=names)
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    _, loaded = tables
    scans = record_scans(envs, loaded, NavConfig.from_params(params["nav"], params["seed"]), starts_per_pair=2)
    stats = check(server, scans)
    assert stats["scans"] > 500 and stats["choice_not_nearest"] > 0, stats
