"""The report stage on a real nav_eval output (real scenes, stand-in sight, the
paper's released vectors, the real training relations and KG): the benchmark's
headline, the Table 1 layout with the paper's numbers, plots and their data,
deterministic bytes; and the page in a real headless Chromium."""
import hashlib
import json
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
import yaml

from kg.vocabulary import query_types
from nav_eval.config import NavConfig
from nav_eval.core.env import build_scene_envs
from nav_eval.evaluation.driver import evaluate_all
from nav_eval.report.document import inline_html
from nav_eval.report.paper import PAPER_TABLE1, paper_counterpart
from nav_eval.report.tables import table1
from pipeline.stage import StageContext
from tests.conftest import ROOT
from tests.support.nav_standin import standin_visibility

PARAMS = {"report": {"main_protocol": "seed", "example_agent": None, "headline_protocol": "objectnav",
                     "headline_stratum": "hard", "kg_queries": ["CreditCard", "Toilet", "Knife"]}}
PNGS = ("prior_gain.png", "headroom.png", "sr_spl_seed.png", "sr_spl_objectnav.png", "spl_by_length_seed.png",
        "spl_by_length_objectnav.png", "trajectory.png", "kg_neighbourhoods.png")


@pytest.fixture(scope="module")
def nav_dir(tmp_path_factory: pytest.TempPathFactory, ithor_scenes: Path, ithor_relations: Path,
            shared_data: Path) -> tuple[Path, dict[str, Any]]:
    import pyarrow.parquet as pq

    from models.store import load_embeddings
    from models.store.formats import import_vectors
    from stages.build_kg import run as build_kg

    root = tmp_path_factory.mktemp("rep")
    store = root / "store"
    src = shared_data / "spatialembeddings"
    import_vectors("spatialembeddings-graph", src, "reference-graph", root=store)
    import_vectors("spatialembeddings-robocse", src, "reference-robocse", root=store)
    embs = {n: load_embeddings(n, root=store) for n in ("reference-graph", "reference-robocse")}
    scenes = pd.read_parquet(ithor_scenes / "scenes.parquet")
    objects = pd.read_parquet(ithor_scenes / "objects.parquet")
    reachable = pd.read_parquet(ithor_scenes / "reachable.parquet")
    relations = pd.read_parquet(ithor_relations / "relations.parquet")
    vis = standin_visibility(objects, reachable, query_types())
    names = ["FloorPlan26", "FloorPlan227", "FloorPlan328", "FloorPlan429", "FloorPlan22", "FloorPlan223"]
    envs = build_scene_envs(scenes, objects, reachable, vis, query_types(), 0.01, scene_names=names)
    res, _ = evaluate_all(envs, embs, NavConfig(split="all", bootstrap_samples=100, permutation_samples=500),
                          relations=relations)
    nav = root / "artifacts" / "nav_eval"
    nav.mkdir(parents=True)
    pq.write_table(res.episodes, nav / "episodes.parquet")
    pq.write_table(res.coverage, nav / "coverage.parquet")
    (nav / "summary.json").write_text(json.dumps(res.summary, sort_keys=True))
    (nav / "examples.json").write_text(json.dumps(res.examples, sort_keys=True))
    (nav / "similar.json").write_text(json.dumps(res.similar, sort_keys=True))
    shutil.copytree(ithor_relations, root / "data" / "relations")
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    build_kg(StageContext(root=root, params={"kg": params["kg"], "seed": params["seed"]}))
    m = root / "artifacts" / "models" / "analogy"
    m.mkdir(parents=True)
    (m / "metrics.json").write_text(json.dumps({
        "valid": {"mrr": 0.33, "hits@1": 0.18, "hits@3": 0.35, "hits@10": 0.67, "count": 652},
        "test": {"mrr": 0.61, "hits@1": 0.41, "hits@3": 0.62, "hits@10": 0.85, "count": 646}, "epochs_run": 120}))
    d = root / "artifacts" / "models" / "deepwalk"
    d.mkdir(parents=True)
    (d / "metrics.json").write_text(json.dumps({"intrinsic_receptacle_top_k": {
        "hit_rate": 0.5217, "chance": 0.3215, "k": 3, "queries": 23, "random_vectors": {"mean": 0.316, "std": 0.09},
        "hits": {"CD": True}}}))
    return root, res.summary


def test_paper_table_is_the_paper_and_rows_match() -> None:
    assert PAPER_TABLE1["LivingRoom"]["Graph Embedding"][:2] == (0.919, 0.692)
    assert PAPER_TABLE1["Bathroom"]["Word2Vec"][4] is None
    assert paper_counterpart("reference-robocse") == "RoboCSE" and paper_counterpart("deepwalk") == "Graph Embedding"
    assert paper_counterpart("glove50") is None


def test_inline_code_spans_become_code_elements() -> None:
    assert inline_html("split `unseen` & <b>") == "split <code>unseen</code> &amp; &lt;b&gt;"


@pytest.mark.slow
def test_report_stage(nav_dir: tuple[Path, dict[str, Any]]) -> None:
    root, summary = nav_dir
    from stages.report import run

    run(StageContext(root=root, params=PARAMS))
    rep = root / "reports"
    md = (rep / "nav_eval.md").read_text()
    assert "0.919 / 0.692" in md and "0.942 / 0.686" in md  # the paper's living room, beside ours
    assert "successful episodes only" in md and "protocol `objectnav`" in md
    # the compact model metrics: link prediction per split, the intrinsic check against chance
    assert re.search(r"\| analogy \| test \| 646 \| 0\.610 \| 0\.410 \| 0\.620 \| 0\.850 \|", md)
    assert re.search(r"\| deepwalk \| 23 \| 3 \| 0\.522 \| 0\.322 \|", md) and "hits.CD" not in md
    t = table1(summary, "seed")
    graph_living = [r for r in t.rows if r[0] == "LivingRoom" and r[1] == "reference-graph"][0]
    sr = summary["protocols"]["seed"]["agents"]["reference-graph"]["LivingRoom"]["SR"]
    assert graph_living[3].startswith(f"{sr:.3f}")
    # the headline comes first: prior_gain per embedding on hard/objectnav, with the controls
    head = md.index("## Headline")
    assert head < md.index("## Table 1 layout") < md.index("## Strata") < md.index("## Controls")
    assert "prior_gain [95% CI]" in md and "| cooccurrence-prior |" in md and "inverted-reference-graph" in md
    assert "sign-flip" in md and "power line" in md
    # the scale: the floor, the static ceiling, static_gain; Holm beside every raw p; claims only where they survive
    assert "static_gain [95% CI]" in md and "| fixed-random |" in md and "| type-oracle-prior |" in md
    assert "Holm p" in md and ("Not shown" in md or "No comparison" in md) and "never exported or served" in md
    head_md = md[head:md.index("## The `val` scenes apart")]
    assert "on the `test` scenes" in head_md and md.index("## The `val` scenes apart") < md.index("## Table 1 layout")
    bench = summary["benchmark"]["protocols"]["objectnav"]["splits"]["test"]["sets"]["hard"]
    for c in bench["comparisons"]:
        claimed = f"`{c['a']}` {'above' if c['SPL_diff'] > 0 else 'below'} `{c['b']}` (ΔSPL"
        assert (claimed in head_md) == (c["sign_flip_p_holm"] < 0.05), (c["a"], c["b"])
    cov = md[md.index("## Coverage"):]
    assert "| reference-graph | candidate |" in cov and "types it has" in cov
    for png in PNGS:
        assert (rep / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
    for csv in ("prior_gain.csv", "headroom.csv", "sr_spl.csv", "spl_by_length.csv", "kg_neighbourhoods.csv"):
        assert len(pd.read_csv(rep / "plots" / csv)) > 0, csv
    page = (rep / "index.html").read_text()
    assert '<table id="headline">' in page and 'src="trajectory.png"' in page
    assert "`" not in re.sub(r"<[^>]+>", "", page.split("<body>")[1])  # no literal backticks
    assert "nan" not in re.sub(r"<[^>]+>", " ", page).lower().split()
    digests = {p.relative_to(rep): hashlib.sha256(p.read_bytes()).hexdigest() for p in rep.rglob("*") if p.is_file()}
    shutil.rmtree(rep)
    run(StageContext(root=root, params=PARAMS))
    assert digests == {p.relative_to(rep): hashlib.sha256(p.read_bytes()).hexdigest()
                       for p in rep.rglob("*") if p.is_file()}


@pytest.mark.slow
def test_report_gains_a_section_per_task_and_nothing_else_changes(
        nav_dir: tuple[Path, dict[str, Any]], ithor_scenes: Path, ithor_relations: Path) -> None:
    from models.store import load_embeddings
    from nav_eval.config import MultiConfig, SequentialConfig, TasksConfig
    from stages.report import run

    root, _ = nav_dir
    run(StageContext(root=root, params=PARAMS))
    rep = root / "reports"
    before = {p.relative_to(rep): p.read_bytes() for p in rep.rglob("*") if p.is_file()}
    embs = {n: load_embeddings(n, root=root / "store") for n in ("reference-graph", "reference-robocse")}
    scenes = pd.read_parquet(ithor_scenes / "scenes.parquet")
    objects = pd.read_parquet(ithor_scenes / "objects.parquet")
    reachable = pd.read_parquet(ithor_scenes / "reachable.parquet")
    vis = standin_visibility(objects, reachable, query_types())
    names = ["FloorPlan26", "FloorPlan227", "FloorPlan328", "FloorPlan429", "FloorPlan22", "FloorPlan223"]
    envs = build_scene_envs(scenes, objects, reachable, vis, query_types(), 0.01, scene_names=names)
    _, tasks = evaluate_all(envs, embs, NavConfig(split="all", bootstrap_samples=100, permutation_samples=500),
                            TasksConfig(MultiConfig(True, (2, 3), 5), SequentialConfig(True, 3, 5)),
                            pd.read_parquet(ithor_relations / "relations.parquet"))
    assert tasks is not None
    summary_path = root / "artifacts" / "nav_eval" / "task_summary.json"
    summary_path.write_text(json.dumps(tasks.summary, sort_keys=True))
    try:
        shutil.rmtree(rep)
        run(StageContext(root=root, params=PARAMS))
    finally:
        summary_path.unlink()
    after = {p.relative_to(rep): p.read_bytes() for p in rep.rglob("*") if p.is_file()}
    new = {Path("spl_by_n.png"), Path("spl_by_leg.png"), Path("plots/spl_by_n.csv"), Path("plots/spl_by_leg.csv")}
    assert set(after) == set(before) | new
    assert all(after[p] == before[p] for p in before if p.suffix not in (".md", ".html"))
    md, md0 = after[Path("nav_eval.md")].decode(), before[Path("nav_eval.md")].decode()
    multi, seq = md.index("## Multi-object search"), md.index("## Sequential search")
    end = md.index("## Figures")
    assert md[:multi] + md[end:] == md0  # the task sections are added, nothing else changes
    tasks_md = md[multi:end]
    for emb in ("reference-graph", "reference-robocse"):
        assert f"| {emb} | " in tasks_md[: seq - multi] and f"| {emb} | " in tasks_md[seq - multi:]
    assert "joint − greedy-sequential" in tasks_md and "memory gain" in tasks_md and "leg 2" in tasks_md
    assert "![SPL against the shortest tour" in tasks_md and "(spl_by_leg.png)" in tasks_md
    assert len(pd.read_csv(rep / "plots" / "spl_by_n.csv")) > 0 and len(pd.read_csv(rep / "plots" / "spl_by_leg.csv"))
    page = after[Path("index.html")].decode()
    assert '<section id="multi">' in page and '<section id="sequential">' in page
    assert "nan" not in re.sub(r"<[^>]+>", " ", page).lower().split()
    shutil.rmtree(rep)
    run(StageContext(root=root, params=PARAMS))  # leave the fixture's report as the other tests expect it


CHECK = """<script>
window.addEventListener("load", () => {
  const imgs = [...document.images];
  const cells = [...document.querySelectorAll("td, th")].map(c => c.textContent.trim());
  const out = {images: imgs.length, loaded: imgs.filter(i => i.complete && i.naturalWidth > 0).length,
               broken: imgs.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.getAttribute("src")),
               nan_cells: cells.filter(t => /\\bnan\\b/i.test(t)).length, cells: cells.length,
               headline_rows: document.querySelectorAll("#headline tbody tr").length};
  const pre = document.createElement("pre");
  pre.id = "browser-check";
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>"""


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


@pytest.mark.slow
def test_page_in_headless_chromium(nav_dir: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    browser = _chromium()
    if browser is None:
        pytest.skip("no chromium binary (Debian's `chromium` package; .ci/run installs it)")
    root, _ = nav_dir
    from stages.report import run

    run(StageContext(root=root, params=PARAMS))
    page = tmp_path / "page"
    shutil.copytree(root / "reports", page)
    html = (page / "index.html").read_text()
    (page / "checked.html").write_text(html.replace("</body>", CHECK + "\n</body>"))
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--allow-file-access-from-files",
             f"--user-data-dir={tmp_path / 'profile'}"]
    dom = subprocess.run([browser, *flags, "--virtual-time-budget=20000", "--dump-dom",
                          (page / "checked.html").as_uri()], capture_output=True, text=True, timeout=180)
    found = re.search(r'<pre id="browser-check">(.*?)</pre>', dom.stdout, re.S)
    assert found, f"no check result from chromium:\n{dom.stderr[-2000:]}"
    check = json.loads(found.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    assert check["images"] >= len(PNGS) and check["loaded"] == check["images"], check["broken"]
    assert check["cells"] > 100 and check["nan_cells"] == 0
    assert check["headline_rows"] >= 5  # the embeddings and the controls
    shot = tmp_path / "screenshot.png"
    subprocess.run([browser, *flags, "--window-size=1280,3000", f"--screenshot={shot}", (page / "index.html").as_uri()],
                   capture_output=True, text=True, timeout=180)
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
