"""The `export` stage body: trained vectors + GloVe baseline + the paper's vectors -> the store."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from kg.errors import InputError
from models.store import list_models, list_versions, load_embeddings
from models.store.formats import ImportedVectors, read_spatialembeddings_graph, read_spatialembeddings_robocse
from models.store.language import minilm_available
from models.store.names import kind_of, split_suffix, thor_name
from models.vectors import EntityVectors, read_vectors, write_vectors
from pipeline.stage import StageContext
from stages.export import run
from stages.params_schema import default_params


def _thor_rows(imp: ImportedVectors, suffixes: tuple[str, ...] = ("o", "r")) -> tuple[list[str], np.ndarray]:
    ents: list[str] = []
    rows: list[int] = []
    for i, e in enumerate(imp.entities):
        base, suffix = split_suffix(e)
        name = thor_name(base)
        if suffix in suffixes and name and name not in ents:
            ents.append(name)
            rows.append(i)
    return ents, imp.vectors[rows]


@pytest.fixture()
def project(tmp_path: Path, shared_data: Path) -> Path:
    """A project folder whose trained models are the paper's real vectors renamed to AI2-THOR types
    (its graph vectors stand in for both deepwalk and spatial)."""
    folder = shared_data / "spatialembeddings"
    graph = read_spatialembeddings_graph(folder)
    trained = (("deepwalk", graph), ("analogy", read_spatialembeddings_robocse(folder)), ("spatial", graph))
    for model, imp in trained:
        ents, vecs = _thor_rows(imp)
        if model == "analogy":  # a different entity set, so the baseline must take the union
            ents, vecs = ents[:-5], vecs[:-5]
        out = tmp_path / "artifacts" / "models" / model
        out.mkdir(parents=True)
        write_vectors(out / "vectors.parquet", EntityVectors(
            ents, [kind_of(e) for e in ents], vecs,
            {"model": model, "params": {"dim": int(vecs.shape[1])}, "metrics": {"rows": len(ents)},
             **({"layout": "real then complex"} if model == "analogy" else {})}))
    return tmp_path


def params(**export: Any) -> dict[str, Any]:
    return {"export": {**default_params()["export"], **export}}


def test_export_writes_versions_and_manifest(project: Path) -> None:
    # The engine gives the stage its code hash; the trained vectors here record none, so the
    # tables record the export's.
    run(StageContext(root=project, params=params(), code_hash="export-code"))
    manifest_path = project / "artifacts" / "export_manifest.json"
    manifest = json.loads(manifest_path.read_text())
    assert [v["model"] for v in manifest["versions"]] == ["deepwalk", "analogy", "spatial", "glove50"]
    store = project / "artifacts" / "embeddings"
    assert list_models(store) == ["analogy", "deepwalk", "glove50", "spatial"]
    dw = load_embeddings("deepwalk", root=store)
    an = load_embeddings("analogy", root=store)
    gl = load_embeddings("glove50", root=store)
    assert dw.meta.params == {"dim": 25} and dw.meta.metrics == {"rows": len(dw)}
    assert dw.meta.input_hash and dw.meta.code_hash
    assert dw.meta.code_hash == gl.meta.code_hash == "export-code"
    assert set(an.entities) < set(dw.entities)
    assert an.meta.params == {"dim": 25, "vectors_metadata": {"layout": "real then complex"}}
    assert gl.entities == sorted(set(dw.entities) | set(an.entities)) and gl.dim == 50
    assert gl.meta.metrics["coverage"] == 1.0 and manifest["language_coverage"]["glove50"]["missing"] == []
    assert gl.kinds[gl.entities.index("Kitchen")] == "room"
    for v in manifest["versions"]:
        assert (store / v["path"]).is_file() and v["version"] in v["path"]
    assert gl.similarity("Apple", "Tomato") > gl.similarity("Apple", "Toilet")


def test_rerun_is_a_no_op_and_new_vectors_append(project: Path) -> None:
    ctx = StageContext(root=project, params=params())
    run(ctx)
    manifest = (project / "artifacts" / "export_manifest.json").read_bytes()
    index = (project / "artifacts" / "embeddings" / "index.json").read_bytes()
    run(ctx)
    assert (project / "artifacts" / "export_manifest.json").read_bytes() == manifest
    assert (project / "artifacts" / "embeddings" / "index.json").read_bytes() == index
    store = project / "artifacts" / "embeddings"
    old = load_embeddings("deepwalk", root=store)
    # retrain deepwalk: new content -> a new version beside the old one
    path = project / "artifacts" / "models" / "deepwalk" / "vectors.parquet"
    ev = EntityVectors(old.entities, old.kinds, old.vectors[::-1].copy(), {"model": "deepwalk", "params": {"dim": 25}})
    write_vectors(path, ev)
    run(ctx)
    versions = list_versions("deepwalk", store)
    assert [e.version for e in versions][0] == old.version and len(versions) == 2
    assert load_embeddings("deepwalk", root=store).version == versions[1].version
    np.testing.assert_array_equal(load_embeddings("deepwalk", old.version, root=store).vectors, old.vectors)
    assert len(list_versions("glove50", store)) == 1  # same entities -> same baseline version
    new_manifest = json.loads((project / "artifacts" / "export_manifest.json").read_text())
    assert new_manifest["versions"][0]["version"] == versions[1].version


def test_trained_code_hash_is_kept(project: Path) -> None:
    """A trained table records its training code's hash (from its vectors), not the export's."""
    path = project / "artifacts" / "models" / "deepwalk" / "vectors.parquet"
    ev = read_vectors(path)
    write_vectors(path, EntityVectors(ev.entities, ev.kinds, ev.vectors, {**ev.metadata, "code_hash": "train-code"}))
    run(StageContext(root=project, params=params(language_baselines=[]), code_hash="export-code"))
    store = project / "artifacts" / "embeddings"
    assert load_embeddings("deepwalk", root=store).meta.code_hash == "train-code"
    assert load_embeddings("analogy", root=store).meta.code_hash == "export-code"


def test_reference_vectors_imported(project: Path, shared_data: Path) -> None:
    reference = str(shared_data / "spatialembeddings")
    run(StageContext(root=project, params=params(language_baselines=[], reference_path=reference)))
    manifest = json.loads((project / "artifacts" / "export_manifest.json").read_text())
    assert [v["model"] for v in manifest["versions"]] == ["deepwalk", "analogy", "spatial", "reference-graph",
                                                          "reference-robocse"]
    t = load_embeddings("reference-robocse", root=project / "artifacts" / "embeddings")
    assert t.meta.alias is not None and t.meta.alias["rule"] == "max" and sorted(t.resolve("Bed")) == ["bed.l", "bed.o"]
    run(StageContext(root=project, params=params(language_baselines=[], reference_path=str(project / "nowhere"))))
    manifest = json.loads((project / "artifacts" / "export_manifest.json").read_text())
    assert "reference" in manifest["skipped"]


def test_bad_inputs(project: Path) -> None:
    with pytest.raises(ValueError, match="unknown baseline 'bert'"):
        run(StageContext(root=project, params=params(language_baselines=["bert"])))
    (project / "artifacts" / "models" / "analogy" / "vectors.parquet").unlink()
    with pytest.raises(InputError, match="train_analogy"):
        run(StageContext(root=project, params=params()))


@pytest.mark.slow
def test_minilm_baseline_or_clean_skip(project: Path) -> None:
    run(StageContext(root=project, params=params(language_baselines=["minilm"])))
    manifest = json.loads((project / "artifacts" / "export_manifest.json").read_text())
    if minilm_available():
        t = load_embeddings("minilm", root=project / "artifacts" / "embeddings")
        assert t.dim == 384 and len(t) == manifest["entities"]
    else:
        assert "minilm" in manifest["skipped"] and "minilm" not in list_models(project / "artifacts" / "embeddings")


def test_stage_and_cli_imports_agree(project: Path, shared_data: Path) -> None:
    """The paper's vectors imported by the stage and by `embeddings import` are one version, not two."""
    from click.testing import CliRunner

    from app.cli.embeddings import embeddings

    reference = str(shared_data / "spatialembeddings")
    run(StageContext(root=project, params=params(language_baselines=[], reference_path=reference)))
    store = project / "artifacts" / "embeddings"
    r = CliRunner().invoke(embeddings, ["--root", str(store), "import", "--format", "spatialembeddings-graph",
                                        str(shared_data / "spatialembeddings"), "--name", "reference-graph"])
    assert r.exit_code == 0 and "already stored" in r.output
    assert len(list_versions("reference-graph", store)) == 1


def test_each_retraining_seed_is_a_version_of_the_model(project: Path) -> None:
    """bench.seeds: each seed's vectors (under seeds/<seed>/) become a version of the same
    model with its seed in the params; `current` stays the global seed's table, and the
    manifest maps model -> seed -> version (the stage then fails naming a missing seed)."""
    from stages.trained import seed_vectors, training_seeds

    seeded = {"seed": 33, "bench": {"seeds": [34, 33, 35]}}
    assert training_seeds(seeded) == (33, 34, 35)
    for model in ("deepwalk", "analogy", "spatial"):
        folder = project / "artifacts" / "models" / model
        main = read_vectors(folder / "vectors.parquet")
        write_vectors(folder / "vectors.parquet", EntityVectors(
            main.entities, main.kinds, main.vectors, {**main.metadata, "params": {"dim": 25, "seed": 33}}))
        for seed in (34, 35):
            path = project / seed_vectors(f"artifacts/models/{model}/", seed, 33)
            path.parent.mkdir(parents=True)
            rng = np.random.default_rng(seed)
            write_vectors(path, EntityVectors(main.entities, main.kinds,
                                              main.vectors + rng.normal(0, 0.1, main.vectors.shape).astype("f4"),
                                              {"model": model, "params": {"dim": 25, "seed": seed}}))
    run(StageContext(root=project, params={**params(language_baselines=[]), **seeded}))
    store = project / "artifacts" / "embeddings"
    manifest = json.loads((project / "artifacts" / "export_manifest.json").read_text())
    assert manifest["seeds"]["main"] == 33 and set(manifest["seeds"]["models"]) == {"deepwalk", "analogy", "spatial"}
    for model, by_seed in manifest["seeds"]["models"].items():
        assert list(by_seed) == ["33", "34", "35"] and len(set(by_seed.values())) == 3
        assert len(list_versions(model, store)) == 3
        assert load_embeddings(model, root=store).version == by_seed["33"]
        for seed, version in by_seed.items():
            assert load_embeddings(model, version, root=store).meta.params["seed"] == int(seed)
    (project / seed_vectors("artifacts/models/spatial/", 35, 33)).unlink()
    with pytest.raises(InputError, match=r"spatial/seeds/35/vectors.parquet \(bench.seeds 35\)"):
        run(StageContext(root=project, params={**params(language_baselines=[]), **seeded}))
