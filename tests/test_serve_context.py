"""``POST /v1/rank`` with a ``context`` ranks as the contextual prior does in nav_eval:
200 decisions recorded from :class:`nav_eval.evaluation.context_agent.ContextAgent` playing real
iTHOR scenes (the stand-in sight of tests/support/nav_standin.py), each sent to a real
`pipeline serve` (a subprocess on a free loopback port, ended by its PID) with the
objects the agent had seen, read from objects.parquet."""
from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow as pa
import pytest

from kg import vocabulary
from models.context.layout import LAYOUT_COLUMNS, scene_layouts
from models.context.model import ContextScorer
from models.store.scorers import load_scorer, store_scorer
from nav_eval.core.env import SceneEnv, nav_tables
from nav_eval.core.task import make_task
from nav_eval.evaluation.context_agent import ContextAgent, ContextDecision
from nav_eval.evaluation.single import NavConfig
from tests.test_context import EVAL_SCENES, TRAIN_SCENES, tables, trained_json
from tests.test_context_store import files_of

pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")

from app.serve.client import EmbeddingClient, ServiceError  # noqa: E402
from tests.support.serve import Server, start_server  # noqa: E402

__all__ = ["tables"]
DECISIONS = 200


@pytest.fixture(scope="module")
def project(tables: dict[str, pa.Table], tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("serve-context")
    (root / "store").mkdir()
    store_scorer(root / "scorers", "context", files_of(trained_json(tables)), {})
    return root


@pytest.fixture(scope="module")
def server(project: Path) -> Iterator[Server]:
    s = start_server(project / "store", None, project)
    yield s
    s.stop()


def recorded(tables: dict[str, pa.Table], project: Path) -> list[tuple[SceneEnv, ContextDecision]]:
    """At least DECISIONS decisions of the agent, with the environments they were made in."""
    q = vocabulary.query_types()
    names = EVAL_SCENES + TRAIN_SCENES
    nav = nav_tables(tables["scenes"], tables["objects"], tables["reachable"], tables["sight"], q, 0.01,
                     scene_names=names)
    layouts = scene_layouts(nav.scenes, {c: tables["objects"].column(c).to_pylist()
                                         for c in ("scene", *LAYOUT_COLUMNS)}, q)
    model = load_scorer("context", root=project / "scorers")
    config = NavConfig()
    trace: list[ContextDecision] = []
    agent = ContextAgent("context", ContextScorer(model, layouts), config.policy(), trace=trace)
    out: list[tuple[SceneEnv, ContextDecision]] = []
    for name in names:
        env = nav.env(name)
        for query in sorted(set(env.objects.types)):
            start = len(trace)
            for cell in (0, env.n_cells // 2):
                agent.run(env, make_task(env, query, cell, config.task("objectnav")), 0)
            out += [(env, d) for d in trace[start:]]
        if len(out) >= DECISIONS:
            break
    return out[:DECISIONS]


def request_of(env: SceneEnv, d: ContextDecision, rows: dict[str, dict[str, Any]],
               ) -> tuple[list[str], dict[str, Any], list[int]]:
    """The candidates' types in the policy's tie order, the context of the seen objects,
    and the object index of each candidate sent."""
    seen = list(d.seen)
    pos = {j: k for k, j in enumerate(seen)}
    ids = env.objects.ids
    task = make_task(env, d.query, d.cell, NavConfig().task("objectnav"))
    order = sorted(d.candidates, key=lambda j: (task.grid.dist_view[d.cell, task.subgoal_cells[j]], j))
    objects = []
    for j in seen:
        r = rows[ids[j]]
        par = r["parent"]
        objects.append({"type": env.objects.types[j], "position": [r["pos_x"], r["aabb_cy"], r["pos_z"]],
                        "parent": pos.get(par) if par is not None else None, "on_floor": r["on_floor"],
                        "box": {"center": [r["pos_x"], r["aabb_cy"], r["pos_z"]],
                                "size": [r["aabb_sx"], r["aabb_sy"], r["aabb_sz"]]}})
    context = {"objects": objects, "candidates": [pos[j] for j in order],
               "current": order.index(d.current) if d.current in order else None}
    return [env.objects.types[j] for j in order], context, order


def test_rank_with_context_is_the_policy(server: Server, tables: dict[str, pa.Table], project: Path) -> None:
    decisions = recorded(tables, project)
    assert len(decisions) == DECISIONS
    scenes = {env.scene for env, _ in decisions}
    q = vocabulary.query_types()
    layouts = scene_layouts([(s, "", "") for s in sorted(scenes)],
                            {c: tables["objects"].column(c).to_pylist() for c in ("scene", *LAYOUT_COLUMNS)}, q)
    raw = {c: tables["objects"].column(c).to_pylist() for c in ("scene", *LAYOUT_COLUMNS)}
    client = EmbeddingClient(server.url, timeout=120)
    kept = changed = 0
    for env, d in decisions:
        layout = layouts[env.scene].aligned(env.objects.ids)
        at = {o: k for k, (s, o) in enumerate(zip(raw["scene"], raw["object_id"])) if s == env.scene}
        rows = {}
        for j, o in enumerate(env.objects.ids):
            r = {c: raw[c][at[o]] for c in ("pos_x", "pos_z", "aabb_cy", "aabb_sx", "aabb_sy", "aabb_sz")}
            r["parent"] = int(layout.parent[j]) if layout.parent[j] >= 0 else None
            r["on_floor"] = bool(layout.on_floor[j])
            rows[o] = r
        names, context, order = request_of(env, d, rows)
        got = client.rank("context", d.query, names, context=context)
        # the agent's scores, in the order sent, are the service's, to the bit
        score_of = dict(zip(d.candidates, d.scores))
        served = {r["index"]: r["score"] for r in got["ranked"]}
        assert [served[k] for k in range(len(order))] == [score_of[j] for j in order]
        assert order[got["choice"]] == d.chosen
        kept += d.current is not None and d.chosen == d.current and d.scores[d.candidates.index(d.current)] < max(
            d.scores)
        changed += d.current is not None and d.chosen != d.current
    assert kept > 0 and changed > 0  # both branches of the commitment were exercised


def test_context_errors_are_named(server: Server) -> None:
    client = EmbeddingClient(server.url, timeout=120)
    objects = [{"type": "Fork", "position": [0, 1, 0]}, {"type": "CounterTop", "position": [0, 0.9, 0.2]}]
    ok = client.rank("context", "Knife", ["Fork", "CounterTop"], context={"objects": objects, "candidates": [0, 1]})
    assert ok["model"] == "context" and len(ok["ranked"]) == 2 and ok["choice"] in (0, 1)
    assert all(isinstance(r["score"], float) for r in ok["ranked"])
    for context, code, words in (
            ({"objects": objects, "candidates": [1, 0]}, "bad_context", "candidates[0] is 'Fork' but"),
            ({"objects": objects, "candidates": [0, 5]}, "bad_context", "context.candidates[1] is 5"),
            ({"objects": objects, "candidates": [0]}, "bad_context", "1 entries for 2 candidates"),
            ({"objects": [{**objects[0], "parent": 0}, objects[1]], "candidates": [0, 1]}, "bad_context",
             "its own parent")):
        with pytest.raises(ServiceError) as e:
            client.rank("context", "Knife", ["Fork", "CounterTop"], context=context)
        assert e.value.status == 422 and e.value.code == code and words in e.value.message
    with pytest.raises(ServiceError) as e:
        client.rank("context", "Knife", ["Fork", "CounterTop"])
    assert e.value.status == 422 and e.value.code == "context_missing"
    with pytest.raises(ServiceError) as e:
        client.rank("context", "NoSuchType", ["Fork"], context={"objects": objects[:1], "candidates": [0]})
    assert e.value.status == 404
    # the policy's rule for a query the scorer lacks: the candidates are scored all the same
    tie = client.rank("context", "NoSuchType", ["Fork"], unknown_query="tie",
                      context={"objects": objects[:1], "candidates": [0]})
    assert tie["query_known"] is False and tie["choice"] == 0
    unknown_type = client.rank("context", "Knife", ["Fork", "Blorp"], context={
        "objects": [objects[0], {"type": "Blorp", "position": [1, 1, 1]}], "candidates": [0, 1]})
    assert [r["candidate"] for r in unknown_type["ranked"]] == ["Fork", "Blorp"]
    assert unknown_type["ranked"][1]["score"] is None
    with pytest.raises(ServiceError) as e:
        client.rank("context", "Knife", ["Fork"], version="0000", context={"objects": objects, "candidates": [0]})
    assert e.value.status == 404 and e.value.code == "unknown_version"

