"""The PyKEEN backend: both evaluators agree on one trained model, the kge params are
checked before any training, training is deterministic, the train_kge stage writes
what export and the report read. A small KG built here (PyKEEN trains it in seconds)."""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
import yaml

from kg.errors import InputError
from kg.openke import write_openke
from models.kge.data import TripleSplits
from models.kge.zoo import PYKEEN_EXTRA, check_kge, kge_spec
from models.vectors import read_vectors
from pipeline.errors import ParamsError
from pipeline.params import apply_overrides, check_params
from pipeline.stage import StageContext
from stages.params_schema import SCHEMA

pk = pytest.importorskip("models.kge.pykeen_backend")
pytest.importorskip("pykeen")

ROOT = Path(__file__).resolve().parents[1]
PARAMS: dict[str, Any] = yaml.safe_load((ROOT / "params.yaml").read_text())
FAST = {"epochs": 3, "batch_size": 64, "embedding_dim": 8, "negatives": 2}


def small_kg(seed: int = 0, n: int = 30, R: int = 3, m: int = 360) -> TripleSplits:
    rng = np.random.default_rng(seed)
    heads = rng.integers(0, n, m)
    rels = rng.integers(0, R, m)
    tails = (heads * (rels + 2) + rng.integers(0, 3, m)) % n  # some structure to learn
    t = np.unique(np.stack([heads, rels, tails], axis=1), axis=0)
    t = t[rng.permutation(len(t))]
    k = len(t) // 10
    return TripleSplits(n, R, {"train": t[2 * k:], "valid": t[:k], "test": t[k:2 * k]},
                        tuple(f"E{i}" for i in range(n)), tuple(f"r{j}" for j in range(R)))


def settings(**overrides: Any) -> Any:
    section = {**PARAMS["kge"], "backend": "pykeen", "models": list(overrides.pop("models", ["transe"]))}
    section["pykeen"] = {**section["pykeen"], **FAST, **overrides}
    return kge_spec(section).pykeen


def trained(name: str, data: TripleSplits, **overrides: Any) -> Any:
    s = settings(models=[name], **overrides)
    factory = pk.triples_factory(data)
    return pk.train_model(pk.build_model(name, s, factory, 33), factory, s, 33)


@pytest.mark.parametrize("name", ["transe", "distmult", "complex", "rotate"])
@pytest.mark.slow
def test_our_evaluator_and_pykeens_agree_on_the_same_model(name: str) -> None:
    data = small_kg()
    model = trained(name, data).model
    for split in ("valid", "test"):
        ours, theirs = pk.ours(model, data, split), pk.theirs(model, data, split)
        assert ours["count"] == 2 * len(data.get(split))
        assert 0 < ours["mrr"] < 1
        assert pk.agreement(ours, theirs) <= 1e-6
        assert abs(ours["mean_rank"] - theirs["mean_rank"]) <= 1e-4


@pytest.mark.slow
def test_they_agree_on_tied_scores_with_realistic_ranks() -> None:
    """Entities 0..5 share one vector: every candidate among them ties. Realistic ranks
    (our `mean`) agree; the optimistic rank of the same scores is higher, so ties are really there."""
    data = small_kg(seed=1)
    model = trained("distmult", data).model
    with torch.no_grad():
        weight = model.entity_representations[0]._embeddings.weight
        weight[1:6] = weight[0]
    ours, theirs = pk.ours(model, data, "test"), pk.theirs(model, data, "test")
    assert pk.agreement(ours, theirs) <= 1e-6
    from models.kge.config import EvalConfig
    from models.kge.evaluation import evaluate

    optimistic = evaluate(pk.PykeenScorer(model), data, "test", EvalConfig(ties="optimistic"))
    assert optimistic["mrr"] > ours["mrr"] + 1e-4


@pytest.mark.slow
def test_training_is_deterministic_for_a_seed() -> None:
    data = small_kg()
    a, layout = pk.entity_vectors(trained("rotate", data).model)
    b, _ = pk.entity_vectors(trained("rotate", data).model)
    assert a.tobytes() == b.tobytes()
    c, _ = pk.entity_vectors(trained("rotate", data, lr=0.02).model)
    assert a.tobytes() != c.tobytes()
    assert a.shape == (30, 16) and "imaginary" in layout  # 8 complex coordinates -> real parts, imaginary parts


def _errors(section: dict[str, Any]) -> list[str]:
    return check_kge({**PARAMS["kge"], **section})


def test_unknown_models_and_keywords_are_named_before_training() -> None:
    assert _errors({"backend": "pykeen", "models": ["transe", "rotate"]}) == []
    [msg] = _errors({"backend": "pykeen", "models": ["transx"]})
    assert msg.startswith("kge.models[0]: unknown PyKEEN model 'transx' (did you mean 'transr'")
    assert "transe" in msg.split("; PyKEEN has: ")[1].split(", ")
    [msg] = _errors({"backend": "pykeen", "models": ["RotatE"]})
    assert msg.startswith("kge.models[0]: write PyKEEN's name 'rotate'")
    pykeen = {**PARAMS["kge"]["pykeen"], "model_kwargs": {"transe": {"embeding_dim": 4}, "rotate": {}}}
    msgs = _errors({"backend": "pykeen", "models": ["transe"], "pykeen": pykeen})
    assert msgs[0] == "kge.pykeen.model_kwargs.rotate: 'rotate' is not in kge.models ['transe']"
    assert msgs[1].startswith("kge.pykeen.model_kwargs.transe.embeding_dim: not a keyword of PyKEEN's TransE "
                              "(it takes: ") and "embedding_dim" in msgs[1]
    [msg] = _errors({"backend": "native", "models": ["transe"]})
    assert msg.startswith("kge.models: the native backend trains ANALOGY only") and "kge.backend=pykeen" in msg


def test_the_schema_check_names_the_override() -> None:
    overrides = ["kge.backend=pykeen", "kge.models=[transe, transx]"]
    with pytest.raises(ParamsError) as err:
        check_params(apply_overrides(PARAMS, overrides, check_kinds=False), SCHEMA, overrides)
    assert str(err.value).startswith("-P kge.models=[transe, transx]: kge.models[1]: unknown PyKEEN model 'transx'")
    assert "\n" not in str(err.value)


def test_a_bad_keyword_value_fails_before_any_model_trains() -> None:
    s = settings(models=["transe"], model_kwargs={"transe": {"entity_initializer": "no_such_init"}})
    with pytest.raises(InputError, match=r"^kge\.pykeen\.model_kwargs\.transe: PyKEEN's TransE\(.*\) failed"):
        pk.build_model("transe", s, pk.triples_factory(small_kg()), 33)


def test_without_the_extra_the_error_names_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pykeen", None)  # as if not installed: importing it fails
    monkeypatch.setitem(sys.modules, "pykeen.models", None)
    [msg] = _errors({"backend": "pykeen", "models": ["transe"]})
    assert msg == f"kge.backend: pykeen needs the optional extra: {PYKEEN_EXTRA}"
    assert "spatial-embeddings[pykeen]" in msg
    assert _errors({"backend": "native", "models": []}) == []  # the default never imports it


@pytest.fixture()
def kg_root(tmp_path: Path) -> Path:
    """tmp/data/kg/ laid out as build_kg writes it: openke/ and nodes.parquet."""
    data = small_kg()
    write_openke(tmp_path / "data" / "kg" / "openke", list(data.entities), list(data.relations),
                 {k: np.asarray(v) for k, v in data.splits.items()})
    pq.write_table(pa.table({"entity": list(data.entities), "kind": ["object"] * data.num_entities,
                             "degree": pa.array([1] * data.num_entities, pa.int64())}),
                   tmp_path / "data" / "kg" / "nodes.parquet")
    return tmp_path


def _stage_params(**kge: Any) -> dict[str, Any]:
    params = json.loads(json.dumps(PARAMS))
    params["kge"] = {**params["kge"], **kge}
    params["kge"]["pykeen"] = {**params["kge"]["pykeen"], **FAST}
    return params


@pytest.mark.slow
def test_stage_writes_each_model_and_the_same_bytes_twice(kg_root: Path) -> None:
    from stages.train_kge import run
    from stages.trained import trained_models

    params = _stage_params(backend="pykeen", models=["transe", "complex"])
    run(StageContext(root=kg_root, params=params, code_hash="train-kge-code"))
    where = trained_models(params)
    assert [m for m, w in where.items() if w.stage == "train_kge"] == ["transe", "complex"]
    first = {}
    for name in ("transe", "complex"):
        folder = kg_root / where[name].folder
        ev = read_vectors(folder / "vectors.parquet")
        summary = json.loads((folder / "summary.json").read_text())
        assert ev.entities == list(small_kg().entities) and ev.metadata["model"] == name
        assert ev.dim == (16 if name == "complex" else 8) and ev.metadata["layout"] == summary["layout"]
        assert summary["evaluator_max_difference"] <= 1e-6 and summary["ties"] == "mean"
        assert summary["test"]["mrr"] == pytest.approx(summary["pykeen_evaluator"]["test"]["mrr"], abs=1e-6)
        first[name] = {p.name: p.read_bytes() for p in folder.iterdir()}
    run(StageContext(root=kg_root, params=params, code_hash="train-kge-code"))
    for name in first:
        folder = kg_root / where[name].folder
        assert {p.name: p.read_bytes() for p in folder.iterdir()} == first[name]


def test_stage_with_no_models_writes_an_empty_folder(kg_root: Path) -> None:
    from stages.train_kge import run

    run(StageContext(root=kg_root, params=_stage_params(), code_hash="x"))
    assert list((kg_root / "artifacts" / "models" / "kge").iterdir()) == []


def test_the_trained_model_list_has_one_owner() -> None:
    from stages.registry import STAGES
    from stages.trained import KGE_FOLDER, NATIVE, trained_models

    assert list(trained_models(PARAMS)) == list(NATIVE)  # the default run: the native models only
    where = trained_models({"kge": {"models": ["transe"]}})
    assert where["transe"].folder == f"{KGE_FOLDER}transe/" and where["transe"].stage == "train_kge"
    by_name = {s.name: s for s in STAGES}
    for reader in ("export", "report"):
        assert KGE_FOLDER in by_name[reader].deps and "kge.models" in by_name[reader].params
    assert by_name["train_kge"].outs == (KGE_FOLDER,)
    with pytest.raises(ValueError, match=r"kge\.models: \['analogy'\] clash"):
        trained_models({"kge": {"models": ["analogy"]}})


@pytest.mark.slow
def test_stage_trains_each_retraining_seed_beside_the_main_tables(kg_root: Path, tmp_path: Path) -> None:
    """bench.seeds: each model once more per seed, its vectors under seeds/<seed>/ with
    that seed in their params; the main tables are the bytes of a run without seeds."""
    from stages.train_kge import run
    from stages.trained import seed_vectors, trained_models

    params = _stage_params(backend="pykeen", models=["transe"])
    folder = kg_root / trained_models(params)["transe"].folder
    run(StageContext(root=kg_root, params=params, code_hash="c"))
    main = (folder / "vectors.parquet").read_bytes()
    run(StageContext(root=kg_root, params={**params, "bench": {"seeds": [34]}}, code_hash="c"))
    assert (folder / "vectors.parquet").read_bytes() == main
    seeded = read_vectors(folder / seed_vectors("", 34, int(params["seed"])))
    assert seeded.metadata["params"]["seed"] == 34
    assert not np.allclose(seeded.vectors, read_vectors(folder / "vectors.parquet").vectors)
