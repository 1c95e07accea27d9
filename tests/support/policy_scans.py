"""Scans of real episodes of Algorithm 1, recorded for ``POST /v1/rank`` to replay.

:func:`record_scans` plays :class:`nav_eval.core.agents.SimilarityAgent` episodes exactly as
the evaluation does (:func:`nav_eval.core.agents.run_episode` with the agent's own chooser)
and records, at every scan that chooses a sub-goal, the query, the candidates' types
in the policy's tie order (geodesic distance from the agent's cell to the candidate's
sub-goal cell, then objectId) and the position of the sub-goal the policy chose.
Sent in that order, the service must choose the same position.

Recording from a project's real outputs (its acquired scenes and the visibility
stage's cast), with the paper's vectors imported as in the tests (the same content,
so the same version ids)::

    .venv/bin/python -m tests.support.policy_scans --root . --out scans.json.gz
"""
from __future__ import annotations

import argparse
import gzip
import json
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data"
#: Two scenes of each room type among the unseen (val + test) ones, for the recording.
RECORDED_SCENES = ("FloorPlan21", "FloorPlan27", "FloorPlan222", "FloorPlan228", "FloorPlan321", "FloorPlan327",
                   "FloorPlan421", "FloorPlan427")


def record_scans(envs: Iterable[Any], tables: Mapping[str, Any], nav: Any, starts_per_pair: int
                 ) -> list[dict[str, Any]]:
    """Every sub-goal choice of every episode: (scene, query type, start) x protocol x model."""
    from kg.vocabulary import query_types
    from nav_eval.core.agents import EmbeddingScorer, SimilarityAgent, run_episode
    from nav_eval.core.task import make_task
    from nav_eval.evaluation.episodes import draw_starts

    policy = nav.policy()
    queries = set(query_types())
    scans: list[dict[str, Any]] = []
    episode = -1
    for env in envs:
        for query in sorted(set(env.objects.types) & queries):
            for start in draw_starts(env, query, starts_per_pair, nav.seed):
                for protocol in nav.protocols:
                    task = make_task(env, query, start, nav.task(protocol))
                    for name in sorted(tables):
                        table = tables[name]
                        agent = SimilarityAgent(name, EmbeddingScorer(table.similarity_to_many), policy)
                        episode += 1
                        recording = _recorder(agent.chooser(env, task), env, task, name, table.version, episode,
                                              scans)
                        run_episode(env, task, recording, policy)
    return scans


def _recorder(choose: Any, env: Any, task: Any, model: str, version: str, episode: int,
              scans: list[dict[str, Any]]) -> Any:
    """``choose``, recording each choice with its candidates in the policy's tie order."""
    dist, goals = task.grid.dist_view, task.subgoal_cells

    def recording(candidates: list[int], cell: int) -> int:
        choice: int = choose(candidates, cell)
        order = sorted(candidates, key=lambda j: (dist[cell, goals[j]], j))
        scans.append({"model": model, "version": version, "episode": episode, "scene": env.scene,
                      "protocol": task.protocol,
                      "query": task.query, "cell": int(cell), "candidates": [env.objects.types[j] for j in order],
                      "choice": order.index(choice)})
        return choice

    return recording


def reference_tables(store: Path, shared_data: Path) -> dict[str, Any]:
    from models.store import load_embeddings
    from tests.support.serve import make_store

    make_store(store, shared_data)
    return {m: load_embeddings(m, root=store) for m in ("reference-graph", "reference-robocse")}


def main(argv: list[str] | None = None) -> None:
    import pandas as pd
    import yaml

    from kg.vocabulary import query_types
    from nav_eval.config import NavConfig
    from nav_eval.core.env import build_scene_envs

    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--root", type=Path, default=Path("."), help="project with data/scenes and data/visibility")
    ap.add_argument("--shared-data", type=Path, default=SHARED)
    ap.add_argument("--starts", type=int, default=1, help="start cells per (scene, query type)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    params = yaml.safe_load((args.root / "params.yaml").read_text())
    nav = NavConfig.from_params(params["nav"], params["seed"])
    scenes_dir = args.root / "data" / "scenes"
    envs = build_scene_envs(
        pd.read_parquet(scenes_dir / "scenes.parquet"),
        pd.read_parquet(scenes_dir / "objects.parquet",
                        columns=["scene", "object_id", "object_type", "pos_x", "pos_z"]),
        pd.read_parquet(scenes_dir / "reachable.parquet"),
        pd.read_parquet(args.root / "data" / "visibility" / "visibility.parquet",
                        columns=["scene", "cell", "object_id", "area_fraction", "visible_pixels"]),
        query_types(), nav.visible_area_threshold, scene_names=list(RECORDED_SCENES))
    with tempfile.TemporaryDirectory() as tmp:
        tables = reference_tables(Path(tmp) / "store", args.shared_data)
        scans = record_scans(envs, tables, nav, args.starts)
    record = {"what": "sub-goal choices of Algorithm 1 on the real iTHOR scenes and the visibility stage's cast",
              "scenes": list(RECORDED_SCENES), "starts_per_pair": args.starts, "nav": params["nav"],
              "versions": {m: t.version for m, t in tables.items()}, "scans": scans}
    with gzip.GzipFile(args.out, "wb", mtime=0) as fh:
        fh.write(json.dumps(record, sort_keys=True, separators=(",", ":")).encode())
    print(f"{len(scans)} scans of {len({s['episode'] for s in scans})} episodes written to {args.out}")


if __name__ == "__main__":
    main()
