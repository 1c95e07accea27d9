"""The embedding store: versions, immutability, index, validation, the consumer API.

Vectors are the paper's released ones (../shared/data/spatialembeddings), real data.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from models.store import (
    CorruptTableError,
    StoreError,
    UnknownModelError,
    UnknownVersionError,
    list_models,
    list_versions,
    load_embeddings,
)
from models.store.formats import ImportedVectors, read_spatialembeddings_graph, read_spatialembeddings_robocse
from models.store.index import FORMAT, ROOT_ENV, read_index
from models.store.names import thor_name
from models.store.versions import StoredVersion, read_table_file, write_version

#: (entities, kinds, vectors) of a table
ThorRows = tuple[list[str], list[str], np.ndarray]


@pytest.fixture(scope="module")
def graph(shared_data: Path) -> ImportedVectors:
    return read_spatialembeddings_graph(shared_data / "spatialembeddings")


@pytest.fixture(scope="module")
def thor_graph(graph: ImportedVectors) -> ThorRows:
    """The paper's graph vectors of the object rows, renamed to AI2-THOR types (like a trained table)."""
    ents: list[str] = []
    rows: list[int] = []
    for i, e in enumerate(graph.entities):
        name = thor_name(e[:-2])
        if e.endswith(".o") and name:
            ents.append(name)
            rows.append(i)
    return ents, ["object"] * len(ents), graph.vectors[rows]


def put(root: Path | None, model: str, ents: list[str], kinds: list[str], vecs: np.ndarray, **kw: Any) -> StoredVersion:
    return write_version(model, ents, kinds, vecs, params={"dim": int(vecs.shape[1])}, input_hash="kg123",
                         code_hash="code456", metrics={"mrr": 0.5}, source="test", root=root, **kw)


def test_round_trip_and_metadata(tmp_path: Path, thor_graph: ThorRows) -> None:
    ents, kinds, vecs = thor_graph
    sv = put(tmp_path, "deepwalk", ents, kinds, vecs)
    assert sv.created_new and sv.entry.rows == len(ents) and sv.entry.dim == 25
    path = tmp_path / "deepwalk" / sv.entry.version / "embeddings.parquet"
    assert path.is_file() and sv.entry.path == f"deepwalk/{sv.entry.version}/embeddings.parquet"
    assert path.stat().st_mode & 0o222 == 0  # stored read-only
    t = load_embeddings("deepwalk", root=tmp_path)
    assert (t.model, t.version, t.dim) == ("deepwalk", sv.entry.version, 25)
    assert t.entities == ents
    np.testing.assert_array_equal(t.vectors, vecs.astype(np.float32))
    # readable as-is by pyarrow and pandas, schema as documented
    at = pq.read_table(path)
    assert at.schema.field("vector").type == pa.list_(pa.float32(), 25)
    meta = {k.decode(): json.loads(v) for k, v in at.schema.metadata.items() if not k.startswith(b"ARROW")}
    assert meta["model"] == "deepwalk" and meta["version"] == sv.entry.version and meta["dim"] == 25
    assert meta["input_hash"] == "kg123" and meta["code_hash"] == "code456" and meta["metrics"] == {"mrr": 0.5}
    assert meta["alias"] is None
    import pandas as pd

    df = pd.read_parquet(path)
    assert list(df.columns) == ["entity", "kind", "vector"] and len(df) == len(ents)
    np.testing.assert_allclose(np.stack(df["vector"].to_numpy()), vecs, rtol=0, atol=0)
    assert t.to_pandas()["entity"].tolist() == ents


def test_same_content_same_version_byte_identical(tmp_path: Path, thor_graph: ThorRows) -> None:
    ents, kinds, vecs = thor_graph
    a = put(tmp_path / "a", "deepwalk", ents, kinds, vecs)
    b = put(tmp_path / "b", "deepwalk", ents, kinds, vecs)
    assert a.entry.version == b.entry.version
    fa = (tmp_path / "a" / a.entry.path).read_bytes()
    assert fa == (tmp_path / "b" / b.entry.path).read_bytes()
    index_before = (tmp_path / "a" / "index.json").read_bytes()
    again = put(tmp_path / "a", "deepwalk", ents, kinds, vecs)
    assert not again.created_new and again.entry == a.entry
    assert (tmp_path / "a" / "index.json").read_bytes() == index_before  # no duplicate entry
    assert len(list_versions("deepwalk", tmp_path / "a")) == 1


def test_new_content_appends_latest_moves(tmp_path: Path, thor_graph: ThorRows) -> None:
    ents, kinds, vecs = thor_graph
    v1 = put(tmp_path, "deepwalk", ents, kinds, vecs).entry
    v2 = put(tmp_path, "deepwalk", ents, kinds, vecs * 2).entry
    v3 = write_version("deepwalk", ents, kinds, vecs, params={"dim": 99}, root=tmp_path).entry  # params differ
    assert len({v1.version, v2.version, v3.version}) == 3
    assert [e.version for e in list_versions("deepwalk", tmp_path)] == [v1.version, v2.version, v3.version]
    assert load_embeddings("deepwalk", root=tmp_path).version == v3.version
    old = load_embeddings("deepwalk", v1.version, root=tmp_path)
    np.testing.assert_array_equal(old.vectors, vecs)  # old versions untouched
    assert load_embeddings("deepwalk", v2.version[:6], root=tmp_path).version == v2.version  # unique prefix
    assert load_embeddings("deepwalk", "latest", root=tmp_path).version == v3.version
    idx = json.loads((tmp_path / "index.json").read_text())
    # Creation order is a counter, never a wall-clock time.
    assert [e["seq"] for e in idx["models"]["deepwalk"]] == [0, 1, 2]
    assert not any("created" in e for e in idx["models"]["deepwalk"])
    assert list_models(tmp_path) == ["deepwalk"]


def test_unknown_model_and_version(tmp_path: Path, thor_graph: ThorRows) -> None:
    with pytest.raises(UnknownModelError, match="no embedding store"):
        load_embeddings("deepwalk", root=tmp_path)
    ents, kinds, vecs = thor_graph
    put(tmp_path, "deepwalk", ents, kinds, vecs)
    with pytest.raises(UnknownModelError, match="no model 'analogy'.*deepwalk"):
        load_embeddings("analogy", root=tmp_path)
    with pytest.raises(UnknownVersionError, match="no version 'ffff'"):
        load_embeddings("deepwalk", "ffff", root=tmp_path)
    assert list_models(tmp_path / "nothing") == []


def test_root_from_environment(tmp_path: Path, thor_graph: ThorRows, monkeypatch: pytest.MonkeyPatch) -> None:
    ents, kinds, vecs = thor_graph
    monkeypatch.setenv(ROOT_ENV, str(tmp_path))
    put(None, "deepwalk", ents, kinds, vecs)
    assert (tmp_path / "index.json").is_file()
    assert load_embeddings("deepwalk").dim == 25


def test_bad_input_is_refused(tmp_path: Path, thor_graph: ThorRows) -> None:
    ents, kinds, vecs = thor_graph
    bad = vecs.copy()
    bad[3, 2] = np.nan
    with pytest.raises(CorruptTableError, match="NaN/inf.*" + ents[3]):
        put(tmp_path, "m", ents, kinds, bad)
    bad[3, 2] = np.inf
    with pytest.raises(CorruptTableError, match="NaN/inf"):
        put(tmp_path, "m", ents, kinds, bad)
    with pytest.raises(CorruptTableError, match="duplicate entities.*Apple"):
        put(tmp_path, "m", ents[:-1] + ["Apple"], kinds, vecs)
    with pytest.raises(CorruptTableError, match="entities"):
        put(tmp_path, "m", ents[:-1], kinds, vecs)
    with pytest.raises(StoreError, match="invalid model name"):
        put(tmp_path, "../evil", ents, kinds, vecs)
    with pytest.raises(StoreError, match="finite JSON"):
        write_version("m", ents, kinds, vecs, metrics={"x": float("nan")}, root=tmp_path)
    assert not (tmp_path / "index.json").exists()  # nothing half-written


def test_corrupted_and_truncated_files(tmp_path: Path, thor_graph: ThorRows) -> None:
    ents, kinds, vecs = thor_graph
    e = put(tmp_path, "deepwalk", ents, kinds, vecs).entry
    path = tmp_path / e.path
    data = path.read_bytes()
    path.chmod(0o644)
    path.write_bytes(data[: len(data) // 2])  # truncated
    with pytest.raises(CorruptTableError, match="content changed"):
        load_embeddings("deepwalk", root=tmp_path)
    with pytest.raises(CorruptTableError, match="not a readable Parquet"):
        load_embeddings("deepwalk", root=tmp_path, verify=False)
    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0xFF
    path.write_bytes(bytes(flipped))
    with pytest.raises(CorruptTableError):
        load_embeddings("deepwalk", root=tmp_path)
    path.write_bytes(data)
    assert load_embeddings("deepwalk", root=tmp_path).version == e.version
    # Writing the same content again restores a damaged folder of that version (same
    # bytes, same creation order), instead of refusing or leaving it half-true.
    path.write_bytes(data[:100])
    again = put(tmp_path, "deepwalk", ents, kinds, vecs)
    assert again.repaired and not again.created_new and again.entry == e
    assert path.read_bytes() == data and path.stat().st_mode & 0o222 == 0
    assert load_embeddings("deepwalk", root=tmp_path).version == e.version


def _write_raw(path: Path, ents: list[str], vecs: np.ndarray, meta: dict[str, Any],
               vtype: pa.DataType | None = None) -> None:
    dim = vecs.shape[1]
    flat = pa.array(vecs.reshape(-1).astype(np.float32))
    vec_col = pa.FixedSizeListArray.from_arrays(flat, dim) if vtype is None else pa.array(vecs.tolist(), vtype)
    t = pa.table({"entity": ents, "kind": ["object"] * len(ents), "vector": vec_col})
    full = {"model": "m", "version": "0" * 16, "dim": dim, "params": {}, "input_hash": None, "code_hash": None,
            "metrics": {}, "alias": None, "source": "", "format": FORMAT, **meta}
    t = t.replace_schema_metadata({k: json.dumps(v) for k, v in full.items()})
    pq.write_table(t, path)


def test_table_file_validation(tmp_path: Path, thor_graph: ThorRows) -> None:
    ents, _, vecs = thor_graph
    p = tmp_path / "t.parquet"
    _write_raw(p, ents, vecs, {"dim": 50})
    with pytest.raises(CorruptTableError, match="dim mismatch: metadata says 50, vectors have 25"):
        read_table_file(p)
    _write_raw(p, ents, vecs, {}, vtype=pa.list_(pa.float64()))
    with pytest.raises(CorruptTableError, match="expected fixed_size_list<float32>"):
        read_table_file(p)
    bad = vecs.copy()
    bad[0, 0] = np.nan
    _write_raw(p, ents, bad, {})
    with pytest.raises(CorruptTableError, match="NaN/inf"):
        read_table_file(p)
    _write_raw(p, ents[:-1] + [ents[0]], vecs, {})
    with pytest.raises(CorruptTableError, match="duplicate"):
        read_table_file(p)
    pq.write_table(pa.table({"entity": ents}), p)
    with pytest.raises(CorruptTableError, match="not an embedding-store table"):
        read_table_file(p)
    p.write_bytes(b"PAR1 not really")
    with pytest.raises(CorruptTableError, match="not a readable Parquet"):
        read_table_file(p)


def test_names_similarity_most_similar(tmp_path: Path, thor_graph: ThorRows) -> None:
    ents, kinds, vecs = thor_graph
    put(tmp_path, "deepwalk", ents, kinds, vecs)
    t = load_embeddings("deepwalk", root=tmp_path)
    for spelling in ("CreditCard", "credit card", "creditcard", "CREDIT_CARD"):
        assert t.has(spelling)
        np.testing.assert_array_equal(t.vector(spelling), vecs[ents.index("CreditCard")])
    assert "Fridge" in t and not t.has("Spaceship")
    with pytest.raises(KeyError, match="Spaceship"):
        t.vector("Spaceship")
    with pytest.raises(KeyError):
        t.similarity("Apple", "Spaceship")
    a, b = vecs[ents.index("Apple")].astype(np.float64), vecs[ents.index("Tomato")].astype(np.float64)
    assert t.similarity("Apple", "tomato") == pytest.approx(a @ b / np.linalg.norm(a) / np.linalg.norm(b), abs=1e-6)
    # most_similar = brute-force cosine ranking, itself excluded
    unit = vecs / np.linalg.norm(vecs, axis=1, keepdims=True)
    sims = unit @ unit[ents.index("Apple")]
    order = [ents[i] for i in np.argsort(-sims) if ents[i] != "Apple"][:7]
    got = t.most_similar("apple", k=7)
    assert [n for n, _ in got] == order
    assert [s for _, s in got] == pytest.approx(sorted(sims[[ents.index(n) for n in order]], reverse=True), abs=1e-6)
    assert len(t.most_similar("Apple", k=10_000)) == len(ents) - 1
    with pytest.raises(ValueError):
        t.most_similar("Apple", k=0)
    # batch helper: NaN for missing candidates, KeyError for a missing query
    many = t.similarity_to_many("Apple", ["Tomato", "Spaceship", "Fridge"])
    assert many.dtype == np.float64 and np.isnan(many[1]) and not np.isnan(many[[0, 2]]).any()
    assert many[0] == pytest.approx(t.similarity("Apple", "Tomato"))
    with pytest.raises(KeyError):
        t.similarity_to_many("Spaceship", ["Apple"])
    # gensim agrees
    kv = t.to_keyed_vectors()
    assert kv.similarity("Apple", "Tomato") == pytest.approx(t.similarity("Apple", "Tomato"), abs=1e-6)
    assert [n for n, _ in kv.most_similar("Apple", topn=5)] == order[:5]


def test_robocse_alias_rule_is_max(tmp_path: Path, shared_data: Path) -> None:
    imp = read_spatialembeddings_robocse(shared_data / "spatialembeddings")
    write_version("reference-robocse", imp.entities, imp.kinds, imp.vectors, alias=imp.alias, root=tmp_path)
    t = load_embeddings("reference-robocse", root=tmp_path)
    assert sorted(t.resolve("Bed")) == ["bed.l", "bed.o"]
    assert t.resolve("apple") == ["apple.o"] and t.resolve("living room") == ["living_room.r"]
    assert t.resolve("bed.l") == ["bed.l"]  # a raw row name means that row
    assert "Apple" in t.names and "Bed" in t.names and "LivingRoom" in t.names and "bed.o" not in t.names
    v = {e: imp.vectors[i].astype(np.float64) for i, e in enumerate(imp.entities)}

    def cos(x: np.ndarray, y: np.ndarray) -> float:
        return float(x @ y / np.linalg.norm(x) / np.linalg.norm(y))

    expect = max(cos(v["bed.o"], v["pillow.o"]), cos(v["bed.l"], v["pillow.o"]))
    assert t.similarity("Bed", "Pillow") == pytest.approx(expect, abs=1e-6)
    assert t.similarity("Bed", "Pillow") > min(cos(v["bed.o"], v["pillow.o"]), cos(v["bed.l"], v["pillow.o"]))
    expect2 = max(cos(v[a], v[b]) for a in ("bed.o", "bed.l") for b in ("sofa.o", "sofa.l"))
    assert t.similarity("Bed", "Sofa") == pytest.approx(expect2, abs=1e-6)
    np.testing.assert_array_equal(t.vector("Bed"), imp.vectors[imp.entities.index("bed.o")])  # .o first
    top = t.most_similar("Bed", k=5)
    assert all(n != "Bed" for n, _ in top)
    many = t.similarity_to_many("Bed", [n for n, _ in top])
    assert many == pytest.approx([s for _, s in top], abs=1e-6)


def test_index_survives_reload_and_rejects_garbage(tmp_path: Path, thor_graph: ThorRows) -> None:
    ents, kinds, vecs = thor_graph
    put(tmp_path, "deepwalk", ents, kinds, vecs)
    assert set(read_index(tmp_path).models) == {"deepwalk"}
    assert not list(tmp_path.glob("**/.tmp-*"))  # no temporary folder left behind
    (tmp_path / "index.json").write_text("{not json")
    with pytest.raises(StoreError, match="not a valid embedding-store index"):
        read_index(tmp_path)


def test_io_benchmark_runs_small(capsys: pytest.CaptureFixture[str]) -> None:
    import runpy

    bench = runpy.run_path(str(Path(__file__).resolve().parents[1] / "benchmarks" / "embeddings_io.py"))
    res = bench["main"](["--entities", "300", "--dim", "16", "--repeats", "1", "--queries", "3"])
    assert set(res) >= {"store_load_s", "store_save_s", "store_most_similar_s", "gensim_load_w2v_bin_s",
                        "gensim_save_w2v_bin_s"}
    assert all(v > 0 for v in res.values())
    assert "same top-10 as gensim: True" in capsys.readouterr().out


def test_current_is_what_the_producer_pinned_latest_is_the_newest(tmp_path: Path, thor_graph: ThorRows) -> None:
    """`current` (the default) = the version the export made; `latest` = the newest stored."""
    ents, kinds, vecs = thor_graph
    made = put(tmp_path, "deepwalk", ents, kinds, vecs).entry  # the current export's table
    other = put(tmp_path, "deepwalk", ents, kinds, vecs * 2, make_current=False).entry  # stored, not current
    assert load_embeddings("deepwalk", root=tmp_path).version == made.version
    assert load_embeddings("deepwalk", "current", root=tmp_path).version == made.version
    assert load_embeddings("deepwalk", "latest", root=tmp_path).version == other.version
    assert read_index(tmp_path).current == {"deepwalk": made.version}
    # storing known content again moves `current` back to it, adding nothing
    again = put(tmp_path, "deepwalk", ents, kinds, vecs * 2)
    assert not again.created_new and load_embeddings("deepwalk", root=tmp_path).version == other.version
    assert [e.seq for e in list_versions("deepwalk", tmp_path)] == [0, 1]


def test_same_writes_give_the_same_bytes_everywhere(tmp_path: Path, thor_graph: ThorRows) -> None:
    """No wall-clock time in any stored file: two stores made by the same writes are byte-equal."""
    ents, kinds, vecs = thor_graph

    def files(root: Path) -> dict[str, bytes]:
        return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}

    for root in (tmp_path / "a", tmp_path / "b"):
        put(root, "deepwalk", ents, kinds, vecs)
        put(root, "analogy", ents[:50], kinds[:50], vecs[:50])
    assert files(tmp_path / "a") == files(tmp_path / "b")
    assert sorted(files(tmp_path / "a")) == sorted(
        [f"{m}/{v}/{f}" for m, v in ((e.model, e.version) for e in read_index(tmp_path / "a").entries())
         for f in ("embeddings.parquet", "entry.json")] + ["index.json"])


@pytest.mark.parametrize("name", ["index.json", "INDEX.JSON", ".hidden", "current", "latest", "notes.json",
                                  "x.tmp", "a/b", "..", "bad@name"])
def test_reserved_and_invalid_model_names_are_refused(tmp_path: Path, thor_graph: ThorRows, name: str) -> None:
    ents, kinds, vecs = thor_graph
    with pytest.raises(StoreError, match="reserved|invalid model name"):
        put(tmp_path, name, ents, kinds, vecs)
    assert not tmp_path.exists() or list(tmp_path.iterdir()) == []


def test_vectors_are_a_read_only_view_copies_are_writable(tmp_path: Path, thor_graph: ThorRows) -> None:
    import warnings

    import torch

    ents, kinds, vecs = thor_graph
    put(tmp_path, "deepwalk", ents, kinds, vecs)
    t = load_embeddings("deepwalk", root=tmp_path)
    assert t.vectors.dtype == np.float32 and t.vectors.shape == (len(ents), 25)
    assert not t.vectors.flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        t.vectors[0, 0] = 1.0
    mine = np.array(t.vectors)  # the documented way to a writable copy
    mine[0, 0] = 1.0
    assert t.vectors[0, 0] == vecs[0, 0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # torch.tensor copies: no "non-writable" warning
        tensor = torch.tensor(t.vectors)
    assert tensor.shape == (len(ents), 25) and float(tensor[3, 4]) == float(vecs[3, 4])
    with pytest.warns(UserWarning, match="not writable"):
        torch.from_numpy(t.vectors)  # what the docs say not to do, and why


def test_neighbours_rank_cosine_z_and_kind(tmp_path: Path, shared_data: Path) -> None:
    imp = read_spatialembeddings_robocse(shared_data / "spatialembeddings")
    write_version("reference-robocse", imp.entities, imp.kinds, imp.vectors, alias=imp.alias, root=tmp_path)
    t = load_embeddings("reference-robocse", root=tmp_path)
    hits = t.neighbours("Apple", k=5)
    assert [h.rank for h in hits] == [1, 2, 3, 4, 5]
    assert [(h.name, h.cosine) for h in hits] == t.most_similar("Apple", 5)
    # z = (cosine - mean) / sd over Apple's cosines to every other name
    others = [n for n in t.names if n != "Apple"]
    sims = np.array([t.similarity("Apple", n) for n in others])
    assert hits[0].z == pytest.approx((hits[0].cosine - sims.mean()) / sims.std(), abs=1e-4)
    assert all(a.z >= b.z for a, b in zip(hits, hits[1:]))
    # --kind: only rows of that kind compete (a name's score is the max over its rows of that kind)
    def kinds_of(name: str) -> set[str]:
        return {t.kinds[t.entities.index(row)] for row in t.resolve(name)}

    for kind in ("location", "room"):
        hits_of_kind = t.most_similar("Apple", k=1000, kind=kind)
        assert hits_of_kind and all(kind in kinds_of(n) for n, _ in hits_of_kind)
        assert len(hits_of_kind) == sum(kind in kinds_of(n) for n in t.names if n != "Apple")
    bed = dict(t.most_similar("Apple", k=1000, kind="location"))["Bed"]
    assert bed == pytest.approx(t.similarity("Apple", "bed.l"), abs=1e-6)  # bed.l, not bed.o
    with pytest.raises(KeyError, match="no entity of kind 'locaton'.*did you mean 'location'"):
        t.most_similar("Apple", kind="locaton")


def test_unknown_names_and_models_suggest_close_ones(tmp_path: Path, thor_graph: ThorRows) -> None:
    ents, kinds, vecs = thor_graph
    put(tmp_path, "deepwalk", ents, kinds, vecs)
    with pytest.raises(KeyError, match="'Toastr' is not in deepwalk@.*did you mean 'Toaster'"):
        load_embeddings("deepwalk", root=tmp_path).vector("Toastr")
    with pytest.raises(UnknownModelError, match="no model 'deepwalks'.*did you mean 'deepwalk'"):
        load_embeddings("deepwalks", root=tmp_path)


def test_loading_imports_neither_pandas_nor_gensim(tmp_path: Path, thor_graph: ThorRows) -> None:
    import subprocess
    import sys

    ents, kinds, vecs = thor_graph
    put(tmp_path, "deepwalk", ents, kinds, vecs)
    code = ("import sys; from models.store import load_embeddings; t = load_embeddings('deepwalk', root=sys.argv[1]);"
            " t.most_similar('Apple', 3); print(sorted({m.split('.')[0] for m in sys.modules}))")
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=root, capture_output=True, text=True,
                         check=True).stdout
    assert "'pandas'" not in out and "'gensim'" not in out and "'numpy'" in out
