"""models.deepwalk (config, walk graph, skip-gram, intrinsic check) and the train_deepwalk stage:
real gensim, small graphs written here and the real iTHOR KG."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kg.graph.build import kg_from_relations
from kg.graph.config import KGConfig
from kg.graph.io import write_kg
from models.deepwalk.config import DeepWalkConfig
from models.deepwalk.graph import kg_walk_graph
from models.deepwalk.intrinsic import receptacle_check, small_pickupable_types
from models.deepwalk.skipgram import deepwalk, train_skipgram
from models.deepwalk.walks import CSRGraph
from models.vectors import read_vectors
from pipeline.stage import StageContext
from stages.params_schema import default_params
from tests.conftest import ROOT


def two_cliques(k: int = 12) -> tuple[CSRGraph, int]:
    a = [(i, j) for i in range(k) for j in range(i + 1, k)]
    b = [(i + k, j + k) for i, j in a]
    e = np.array(a + b + [(0, k)])  # one bridge
    return CSRGraph.from_edges(e[:, 0], e[:, 1], 2 * k), k


@pytest.mark.slow
def test_skipgram_separates_communities() -> None:
    g, k = two_cliques()
    vec, walks = deepwalk(g, DeepWalkConfig(num_walks=40, walk_length=10, dim=16, epochs=10, seed=3))
    assert vec.shape == (2 * k, 16) and vec.dtype == np.float32
    u = vec / np.linalg.norm(vec, axis=1, keepdims=True)
    sim = u @ u.T
    grp = np.arange(2 * k) >= k
    same = grp[:, None] == grp[None, :]
    off = ~np.eye(2 * k, dtype=bool)
    assert sim[same & off].mean() > sim[~same].mean() + 0.3
    again, _ = deepwalk(g, DeepWalkConfig(num_walks=40, walk_length=10, dim=16, epochs=10, seed=3))
    assert np.array_equal(vec, again)
    other, _ = deepwalk(g, DeepWalkConfig(num_walks=40, walk_length=10, dim=16, epochs=10, seed=4))
    assert not np.array_equal(vec, other)


def test_config_validation_and_params() -> None:
    params = default_params()
    cfg = DeepWalkConfig.from_params(params["deepwalk"], params["seed"])
    assert cfg == DeepWalkConfig(seed=params["seed"])  # params.yaml holds the dataclass's defaults
    with pytest.raises(ValueError, match="walk_length"):
        DeepWalkConfig(walk_length=1)
    with pytest.raises(ValueError, match="triple_splits"):
        DeepWalkConfig(triple_splits=("val",))
    with pytest.raises(ValueError, match="no vector"):
        train_skipgram(np.array([[0, 1], [1, 0]]), 3, DeepWalkConfig())


def tiny_relations() -> pd.DataFrame:
    """Two kitchens and a bathroom (train), one held-out kitchen and bathroom."""
    spec = []
    for scene, room, split in (("FloorPlan1", "Kitchen", "train"), ("FloorPlan2", "Kitchen", "train"),
                               ("FloorPlan401", "Bathroom", "train"), ("FloorPlan21", "Kitchen", "val"),
                               ("FloorPlan426", "Bathroom", "test")):
        if room == "Kitchen":
            rel = [("Egg", "in", "Fridge"), ("Egg", "on", "CounterTop"), ("Fork", "on", "CounterTop"),
                   ("Knife", "on", "CounterTop"), ("Fork", "in", "Drawer"), ("Fridge", "on", "Floor")]
            objs = ["Egg", "Fridge", "CounterTop", "Fork", "Knife", "Drawer", "Floor"]
        else:
            rel = [("SoapBar", "on", "Sink"), ("SoapBar", "on", "Toilet"), ("ToiletPaper", "on", "ToiletPaperHanger"),
                   ("Toilet", "on", "Floor")]
            objs = ["SoapBar", "Sink", "Toilet", "ToiletPaper", "ToiletPaperHanger", "Floor"]
        spec += [(h, r, t, scene, room, split, 1) for h, r, t in rel]
        spec += [(o, "in_room", room, scene, room, split, 1) for o in objs]
        if room == "Kitchen":
            spec += [("Fork", "near", "Knife", scene, room, split, 1), ("Knife", "near", "Fork", scene, room, split, 1)]
    return pd.DataFrame(spec, columns=["head", "relation", "tail", "scene", "room_type", "split", "count"])


def tiny_objects() -> pd.DataFrame:
    size = {"Egg": 0.05, "Fork": 0.05, "Knife": 0.06, "SoapBar": 0.06, "ToiletPaper": 0.1, "Fridge": 1.0}
    return pd.DataFrame([dict(object_type=t, pickupable=t != "Fridge", aabb_sx=s, aabb_sy=s, aabb_sz=s)
                         for t, s in size.items()])


def test_walk_graph_merges_relations() -> None:
    kg = kg_from_relations(tiny_relations(), KGConfig(valid_fraction=0, test_fraction=0))
    g = kg_walk_graph(kg)
    i = kg.entity_index
    # Fork-Knife: on? no; near both ways (2 train kitchens x 1 each, twice) -> one edge of weight 4
    nb = g.neighbours(i["Fork"]).tolist()
    assert nb.count(i["Knife"]) == 1
    assert g.weights is not None
    w = g.weights[g.indptr[i["Fork"]] + nb.index(i["Knife"])]
    assert w == 4.0
    assert (g.degree() > 0).all()
    only_train = kg_walk_graph(kg, ("valid",))
    assert only_train.num_edges == 0


def test_small_types_and_receptacle_check_on_known_vectors() -> None:
    assert small_pickupable_types(tiny_objects(), 0.001) == ["Egg", "Fork", "Knife", "SoapBar"]
    rel = tiny_relations()
    kg = kg_from_relations(rel, KGConfig(valid_fraction=0, test_fraction=0))
    ents = list(kg.entities)
    rng = np.random.default_rng(0)
    vec = rng.standard_normal((len(ents), 8))
    # put every query exactly on one true held-out receptacle of it
    for q, r in (("Egg", "Fridge"), ("Fork", "Drawer"), ("SoapBar", "Sink")):
        vec[ents.index(q)] = vec[ents.index(r)]
    res = receptacle_check(vec, ents, rel, ["Egg", "Fork", "Knife", "SoapBar"],
                           DeepWalkConfig(intrinsic_k=1, intrinsic_random_trials=50, seed=1))
    assert res["queries"] == 4  # Knife sits on CounterTop in FloorPlan21
    assert res["hits"]["Egg"] and res["hits"]["Fork"] and res["hits"]["SoapBar"]
    assert res["hit_rate"] >= 0.75 and "Floor" not in sum(res["top"].values(), [])
    assert 0.0 <= res["random_vectors"]["mean"] <= 1.0 and 0.0 < res["chance"] < 1.0
    # chance = expected top-1 hit rate of a random ranking; random vectors agree on average
    many = receptacle_check(vec, ents, rel, ["Egg", "Fork", "Knife", "SoapBar"],
                            DeepWalkConfig(intrinsic_k=1, intrinsic_random_trials=2000, seed=2))
    assert abs(many["random_vectors"]["mean"] - many["chance"]) < 0.03


def make_root(root: Path) -> None:
    (root / "data/scenes").mkdir(parents=True)
    (root / "data/relations").mkdir(parents=True)
    rel = tiny_relations()
    rel.to_parquet(root / "data/relations/relations.parquet")
    tiny_objects().to_parquet(root / "data/scenes/objects.parquet")
    write_kg(root / "data/kg", kg_from_relations(rel, KGConfig()))


RUN = """
import sys, yaml
from pathlib import Path
from pipeline.stage import StageContext
from stages.train_deepwalk import run
root, out = Path(sys.argv[1]), Path(sys.argv[2])
params = yaml.safe_load((Path(sys.argv[3]) / "params.yaml").read_text())
params["deepwalk"]["num_walks"] = 50
run(StageContext(root=root, params=params, out_paths={"artifacts/models/deepwalk/": out}))
"""


@pytest.mark.slow
def test_fresh_processes_with_different_hash_seeds_give_identical_bytes(tmp_path: Path) -> None:
    make_root(tmp_path)
    outs = []
    for hs in ("1", "12345"):
        out = tmp_path / f"out{hs}"
        env = dict(os.environ, PYTHONHASHSEED=hs)
        subprocess.run([sys.executable, "-c", RUN, str(tmp_path), str(out), str(ROOT)], env=env, check=True,
                       cwd=ROOT, capture_output=True)
        outs.append(out)
    a, b = outs
    assert (a / "vectors.parquet").read_bytes() == (b / "vectors.parquet").read_bytes()
    assert (a / "metrics.json").read_bytes() == (b / "metrics.json").read_bytes()
    assert (a / "summary.json").read_bytes() == (b / "summary.json").read_bytes()
    ev = read_vectors(a / "vectors.parquet")
    assert ev.dim == 25 and ev.metadata["model"] == "deepwalk" and ev.metadata["params"]["num_walks"] == 50
    assert dict(zip(ev.entities, ev.kinds))["Bathroom"] == "room"
    assert np.abs(ev.vectors).sum() > 0


def test_stage_errors_name_the_missing_file(tmp_path: Path) -> None:
    from stages.train_deepwalk import run

    make_root(tmp_path)
    (tmp_path / "data/scenes/objects.parquet").unlink()
    params = default_params()
    with pytest.raises(FileNotFoundError, match="objects.parquet"):
        run(StageContext(root=tmp_path, params=params))
    with pytest.raises(Exception, match="nodes.parquet"):
        run(StageContext(root=tmp_path / "empty", params=params))


@pytest.mark.slow
def test_real_ithor_kg_deepwalk(tmp_path: Path, ithor_relations: Path, ithor_scenes: Path) -> None:
    import stages.build_kg
    import stages.train_deepwalk

    (tmp_path / "data").mkdir()
    (tmp_path / "data/relations").symlink_to(ithor_relations)
    (tmp_path / "data/scenes").symlink_to(ithor_scenes)
    params = default_params()
    stages.build_kg.run(StageContext(root=tmp_path, params=params))
    stages.train_deepwalk.run(StageContext(root=tmp_path, params=params))
    out = tmp_path / "artifacts/models/deepwalk"
    ev = read_vectors(out / "vectors.parquet")
    nodes = pd.read_parquet(tmp_path / "data/kg/nodes.parquet")
    assert ev.entities == nodes["entity"].tolist() and ev.dim == 25
    m = json.loads((out / "summary.json").read_text())
    check = m["intrinsic_receptacle_top_k"]
    assert check["queries"] >= 15 and 0.0 <= check["hit_rate"] <= 1.0
    assert {"CreditCard", "Pencil", "Egg"} <= set(check["hits"])
    # object types seen in exactly one room type: their most similar room is that room
    # far more often than chance (1 in 4)
    trip = pd.read_parquet(tmp_path / "data/kg/triples.parquet")
    rooms = ["Kitchen", "LivingRoom", "Bedroom", "Bathroom"]
    one = trip[trip.relation == "in_room"].groupby("head")["tail"].agg(list)
    one = one[one.map(len) == 1]
    idx = {e: i for i, e in enumerate(ev.entities)}
    u = ev.vectors / np.linalg.norm(ev.vectors, axis=1, keepdims=True)
    r = u[[idx[x] for x in rooms]]
    best = [rooms[int(np.argmax(r @ u[idx[h]]))] for h in one.index]
    acc = np.mean([b == t[0] for b, t in zip(best, one)])
    assert len(one) >= 30 and acc >= 0.5, acc


def test_int_corpus_and_bincount_vocab_match_gensims_own_scan() -> None:
    from gensim.models import Word2Vec

    from models.deepwalk.skipgram import token_counts, walks_to_corpus
    from models.deepwalk.walks import random_walks

    g, _ = two_cliques(6)
    walks = random_walks(g, 5, 7, seed=0)
    corpus = walks_to_corpus(walks)
    assert len(corpus) == len(walks) and corpus[3] == walks[3].tolist() and type(corpus[0][0]) is int
    scanned = Word2Vec(vector_size=4, min_count=0, sg=1, workers=1, seed=0)
    scanned.build_vocab(corpus)
    given = Word2Vec(vector_size=4, min_count=0, sg=1, workers=1, seed=0)
    given.build_vocab_from_freq(token_counts(walks, g.num_nodes))
    assert sorted(scanned.wv.index_to_key) == sorted(given.wv.index_to_key) == list(range(g.num_nodes))
    for key in range(g.num_nodes):
        assert scanned.wv.get_vecattr(key, "count") == given.wv.get_vecattr(key, "count")
    assert scanned.corpus_total_words == sum(token_counts(walks, g.num_nodes).values()) == walks.size


@pytest.mark.slow
def test_thor_u_deepwalk_rebuilds_the_papers_graph_embedding(shared_data: Path) -> None:
    """DeepWalk on RoboCSE's THOR_U KB (the paper's source) with the paper's settings:
    the pairwise cosine similarities agree with the paper's released vectors far beyond
    chance (random vectors: ~0)."""
    from scipy.stats import spearmanr

    from kg.graph.build import kg_from_openke

    kg = kg_from_openke(shared_data / "robocse_thor_u")
    params = default_params()
    vec, _ = deepwalk(kg_walk_graph(kg), DeepWalkConfig.from_params(params["deepwalk"], params["seed"]))
    names = (shared_data / "spatialembeddings" / "graph_columns.tsv").read_text().split()
    ref = np.loadtxt(shared_data / "spatialembeddings" / "graph_vectors.tsv")
    ours = vec[[kg.entity_index[n] for n in names]]

    def cos(x: np.ndarray) -> np.ndarray:
        u = x / np.linalg.norm(x, axis=1, keepdims=True)
        pairs: np.ndarray = (u @ u.T)[np.triu_indices(len(x), 1)]
        return pairs

    rho = spearmanr(cos(ours), cos(ref)).statistic
    rand = spearmanr(cos(np.random.default_rng(0).standard_normal(ours.shape)), cos(ref)).statistic
    assert rho > 0.6 and abs(rand) < 0.1, (rho, rand)


@pytest.mark.slow
def test_p_q_one_gives_deepwalks_vectors_file_byte_for_byte(tmp_path: Path) -> None:
    """params.yaml's p = q = 1 against a deepwalk section without them (DeepWalk as it
    was): the same vectors file, bytes and all; a biased setting trains other vectors
    and records p and q."""
    from stages.train_deepwalk import run

    make_root(tmp_path)
    params = default_params()
    assert (params["deepwalk"]["p"], params["deepwalk"]["q"]) == (1.0, 1.0)
    plain = {**params, "deepwalk": {k: v for k, v in params["deepwalk"].items() if k not in ("p", "q")}}
    biased = {**params, "deepwalk": {**params["deepwalk"], "p": 0.25, "q": 4.0}}
    files = {}
    for name, ps in (("default", params), ("plain", plain), ("biased", biased)):
        out = tmp_path / name
        run(StageContext(root=tmp_path, params=ps, out_paths={"artifacts/models/deepwalk/": out}))
        files[name] = (out / "vectors.parquet").read_bytes()
    assert files["default"] == files["plain"]
    assert files["biased"] != files["default"]
    meta = read_vectors(tmp_path / "biased" / "vectors.parquet").metadata["params"]
    assert (meta["p"], meta["q"]) == (0.25, 4.0)
    assert "p" not in read_vectors(tmp_path / "default" / "vectors.parquet").metadata["params"]


@pytest.mark.parametrize("value", [0, -1.0, float("nan"), float("inf"), "1", True])
def test_node2vec_biases_must_be_positive_numbers(value: object) -> None:
    with pytest.raises(ValueError, match=r"deepwalk\.p: .* must be a number > 0"):
        DeepWalkConfig(p=value)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"deepwalk\.q: .* must be a number > 0"):
        DeepWalkConfig(q=value)  # type: ignore[arg-type]


def test_retraining_seeds_train_other_vectors_beside_the_same_main_table(tmp_path: Path) -> None:
    """bench.seeds: each seed's vectors under seeds/<seed>/, trained with that seed (other
    vectors, the seed in their params); the main table is the same file as without them."""
    from stages.params_schema import default_params
    from stages.train_deepwalk import run
    from stages.trained import seed_vectors

    make_root(tmp_path)
    params = default_params()
    seeded = {**params, "bench": {"seeds": [34, params["seed"]]}}
    for name, ps in (("one", params), ("seeded", seeded)):
        run(StageContext(root=tmp_path, params=ps, out_paths={"artifacts/models/deepwalk/": tmp_path / name}))
    assert (tmp_path / "one" / "vectors.parquet").read_bytes() == (tmp_path / "seeded" / "vectors.parquet").read_bytes()
    assert not (tmp_path / "one" / "seeds").exists()
    assert sorted(p.name for p in (tmp_path / "seeded" / "seeds").iterdir()) == ["34"]
    main = read_vectors(tmp_path / "seeded" / "vectors.parquet")
    other = read_vectors(tmp_path / "seeded" / seed_vectors("", 34, params["seed"]))
    assert other.entities == main.entities and not np.allclose(other.vectors, main.vectors)
    assert other.metadata["params"] == {**main.metadata["params"], "seed": 34}
