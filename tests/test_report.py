"""The report stage on a real nav_eval output (real scenes, stand-in sight, the
paper's released vectors): Table 1 layout with the paper's numbers, plots,
deterministic bytes."""
import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from kg.vocabulary import query_types
from nav_eval.env import build_scene_envs
from nav_eval.evaluate import NavConfig, evaluate
from nav_eval.report.paper import PAPER_TABLE1, paper_counterpart
from nav_eval.report.tables import table1
from pipeline.stage import StageContext
from tests.support.nav_standin import standin_visibility


@pytest.fixture(scope="module")
def nav_dir(tmp_path_factory: pytest.TempPathFactory, ithor_scenes: Path,
            shared_data: Path) -> tuple[Path, dict[str, Any]]:
    import pyarrow.parquet as pq

    from models.store.formats import import_vectors
    from models.store import load_embeddings

    root = tmp_path_factory.mktemp("rep")
    store = root / "store"
    src = shared_data / "spatialembeddings"
    import_vectors("spatialembeddings-graph", src, "reference-graph", root=store)
    import_vectors("spatialembeddings-robocse", src, "reference-robocse", root=store)
    embs = {n: load_embeddings(n, root=store) for n in ("reference-graph", "reference-robocse")}
    scenes = pd.read_parquet(ithor_scenes / "scenes.parquet")
    objects = pd.read_parquet(ithor_scenes / "objects.parquet")
    reachable = pd.read_parquet(ithor_scenes / "reachable.parquet")
    vis = standin_visibility(objects, reachable, query_types())
    names = ["FloorPlan26", "FloorPlan227", "FloorPlan328", "FloorPlan429"]
    envs = build_scene_envs(scenes, objects, reachable, vis, query_types(), 0.01, scene_names=names)
    res = evaluate(envs, embs, NavConfig(split="all", bootstrap_samples=100))
    nav = root / "artifacts" / "nav_eval"
    nav.mkdir(parents=True)
    pq.write_table(res.episodes, nav / "episodes.parquet")
    pq.write_table(res.coverage, nav / "coverage.parquet")
    (nav / "summary.json").write_text(json.dumps(res.summary, sort_keys=True))
    (nav / "examples.json").write_text(json.dumps(res.examples, sort_keys=True))
    m = root / "artifacts" / "models" / "analogy"
    m.mkdir(parents=True)
    (m / "metrics.json").write_text(json.dumps({"test": {"MRR": 0.61, "hits@10": 0.85}, "epochs": 120}))
    return root, res.summary


def test_paper_table_is_the_paper_and_rows_match() -> None:
    assert PAPER_TABLE1["LivingRoom"]["Graph Embedding"][:2] == (0.919, 0.692)
    assert PAPER_TABLE1["Bathroom"]["Word2Vec"][4] is None
    assert paper_counterpart("reference-robocse") == "RoboCSE" and paper_counterpart("deepwalk") == "Graph Embedding"
    assert paper_counterpart("glove50") is None


def test_report_stage(tmp_path: Path, nav_dir: tuple[Path, dict[str, Any]]) -> None:
    root, summary = nav_dir
    from stages.report import run

    params = {"report": {"main_protocol": "seed", "example_agent": None}}
    run(StageContext(root=root, params=params))
    rep = root / "reports"
    md = (rep / "nav_eval.md").read_text()
    assert "0.919 / 0.692" in md and "0.942 / 0.686" in md  # the paper's living room, beside ours
    assert "successful episodes only" in md and "protocol `objectnav`" in md
    assert "test.MRR" in md and "0.6100" in md  # model metrics read generically
    t = table1(summary, "seed")
    graph_living = [r for r in t.rows if r[0] == "LivingRoom" and r[1] == "reference-graph"][0]
    sr = summary["protocols"]["seed"]["agents"]["reference-graph"]["LivingRoom"]["SR"]
    assert graph_living[3].startswith(f"{sr:.3f}")
    for png in ("sr_spl.png", "spl_by_length.png", "trajectory.png"):
        assert (rep / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    html = (rep / "index.html").read_text()
    assert "<table>" in html and 'src="trajectory.png"' in html
    digests = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in rep.iterdir()}
    shutil.rmtree(rep)
    run(StageContext(root=root, params=params))
    assert digests == {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in rep.iterdir()}
