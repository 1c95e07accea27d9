"""`pipeline embeddings ...` through click's CliRunner on the group object, on real and gensim-written files."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner, Result

from models.store import list_versions, load_embeddings
from models.store.cli import embeddings


def cli(root: Path, *args: object) -> Result:
    result = CliRunner().invoke(embeddings, ["--root", str(root), *map(str, args)], catch_exceptions=False)
    return result


@pytest.fixture()
def store(tmp_path: Path, shared_data: Path) -> Path:
    root = tmp_path / "store"
    folder = shared_data / "spatialembeddings"
    r = cli(root, "import", "--format", "spatialembeddings-graph", folder, "--name", "reference-graph")
    assert r.exit_code == 0, r.output
    r = cli(root, "import", "--format", "spatialembeddings-robocse", folder / "robocse_vectors.npy",
            "--name", "reference-robocse")
    assert r.exit_code == 0, r.output
    return root


def test_import_list_show_similar(store: Path, shared_data: Path) -> None:
    r = cli(store, "list")
    assert r.exit_code == 0
    assert "reference-graph@" in r.output and "reference-robocse@" in r.output and "(current, latest)" in r.output
    listed = json.loads(cli(store, "list", "--json").output)
    assert [e["rows"] for e in listed["models"]["reference-graph"]] == [210]
    assert listed["current"]["reference-graph"] == listed["models"]["reference-graph"][0]["version"]
    again = cli(store, "import", "--format", "spatialembeddings-graph", shared_data / "spatialembeddings",
                "--name", "reference-graph")
    assert "already stored" in again.output and len(list_versions("reference-graph", store)) == 1
    shown = json.loads(cli(store, "show", "reference-robocse").output)
    assert shown["dim"] == 25 and shown["rows"] == 210 and shown["alias"]["rule"] == "max"
    version = shown["version"]
    assert json.loads(cli(store, "show", f"reference-robocse@{version[:8]}").output)["version"] == version
    r = cli(store, "similar", "reference-graph", "credit card", "-k", "3")
    assert r.exit_code == 0
    table = load_embeddings("reference-graph", root=store)
    assert r.output.startswith(f"# reference-graph@{table.version} (current): nearest to 'credit card'")
    rows = [ln.split(None, 3) for ln in r.output.splitlines()[2:]]
    assert [name for _, _, _, name in rows] == [n for n, _ in table.most_similar("CreditCard", 3)]
    assert [int(rank) for rank, _, _, _ in rows] == [1, 2, 3]
    assert [float(cos) for _, cos, _, _ in rows] == pytest.approx([c for _, c in table.most_similar("CreditCard", 3)],
                                                                  abs=5e-5)


def test_errors_are_clear(store: Path, tmp_path: Path) -> None:
    r = cli(store, "show", "nosuch")
    assert r.exit_code == 2 and "no model 'nosuch'" in r.output
    r = cli(store, "show", "reference-graph@ffffffff")
    assert r.exit_code == 2 and "no version 'ffffffff'" in r.output
    r = cli(store, "similar", "reference-graph", "Spaceship")
    assert r.exit_code == 2 and "'Spaceship' is not in reference-graph" in r.output
    bad = tmp_path / "bad.txt"
    bad.write_text("not a header\n")
    r = cli(store, "import", "--format", "word2vec", bad, "--name", "w")
    assert r.exit_code == 2 and "<count> <dim>" in r.output
    r = cli(store, "import", "--format", "spatialembeddings-robocse", tmp_path, "--name", "x")
    assert r.exit_code == 2 and "no such file" in r.output


def test_export_word2vec_and_csv_round_trip(store: Path, tmp_path: Path) -> None:
    from gensim.models import KeyedVectors

    table = load_embeddings("reference-robocse", root=store)
    for binary in (False, True):
        out = tmp_path / f"v{int(binary)}.w2v"
        args = ["export", "reference-robocse", "--format", "word2vec", out] + (["--binary"] if binary else [])
        assert cli(store, *args).exit_code == 0
        kv = KeyedVectors.load_word2vec_format(str(out), binary=binary)
        assert kv.index_to_key == table.entities
        np.testing.assert_allclose(kv.vectors, table.vectors, atol=1e-6 if not binary else 0)
    out = tmp_path / "t.csv"
    assert cli(store, "export", "reference-robocse", "--format", "csv", out).exit_code == 0
    df = pd.read_csv(out)
    assert list(df.columns[:3]) == ["entity", "kind", "v0"] and df.shape == (210, 27)
    np.testing.assert_allclose(df.iloc[:, 2:].to_numpy(), table.vectors, rtol=1e-7)
    # the stored table itself is plain Parquet for pyarrow / pandas
    entry = list_versions("reference-robocse", store)[-1]
    assert pq.read_table(store / entry.path).num_rows == 210
    assert pd.read_parquet(store / entry.path)["entity"].iloc[0] == "alarmclock.o"


def _sentences() -> list[list[str]]:
    rooms = [["fridge", "counter", "apple", "tomato", "knife", "kitchen"], ["bed", "pillow", "lamp", "bedroom", "book"],
             ["toilet", "towel", "soap", "sink", "bathroom"], ["sofa", "television", "remote", "living", "room"]]
    return [s for _ in range(30) for s in rooms]


def test_import_word2vec_text_and_binary(tmp_path: Path) -> None:
    from gensim.models import Word2Vec

    model = Word2Vec(_sentences(), vector_size=12, min_count=1, window=3, seed=7, workers=1, epochs=3)
    kv = model.wv
    root = tmp_path / "store"
    for binary in (False, True):
        path = tmp_path / ("w.bin" if binary else "w.txt")
        kv.save_word2vec_format(str(path), binary=binary)
        r = cli(root, "import", "--format", "word2vec", path, "--name", f"w2v{int(binary)}")
        assert r.exit_code == 0, r.output
        t = load_embeddings(f"w2v{int(binary)}", root=root)
        assert t.meta.params["binary"] is binary and set(t.entities) == set(kv.index_to_key)
        np.testing.assert_allclose(t.vector("fridge"), kv["fridge"], atol=1e-6)
        assert t.similarity("bed", "pillow") == pytest.approx(float(kv.similarity("bed", "pillow")), abs=1e-5)
    # a truncated binary file is a clear error, not a short table
    data = (tmp_path / "w.bin").read_bytes()
    (tmp_path / "cut.bin").write_bytes(data[: len(data) // 2])
    r = cli(root, "import", "--format", "word2vec", tmp_path / "cut.bin", "--name", "cut")
    assert r.exit_code == 2 and "not a binary word2vec file" in r.output, r.output
    # projected onto THOR names: CamelCase split, averaged over covered words
    names = tmp_path / "names.txt"
    names.write_text("Fridge\nLivingRoom\nSpaceship\n")
    path = tmp_path / "w.txt"
    r = cli(root, "import", "--format", "word2vec", path, "--name", "w2v-thor", "--names", names)
    assert r.exit_code == 0, r.output
    t = load_embeddings("w2v-thor", root=root)
    assert t.entities == ["Fridge", "LivingRoom"] and t.meta.metrics["missing"] == ["Spaceship"]
    np.testing.assert_allclose(t.vector("LivingRoom"), (kv["living"] + kv["room"]) / 2, atol=1e-6)
    assert t.kinds == ["object", "room"]


def test_import_fasttext(tmp_path: Path) -> None:
    from gensim.models import FastText
    from gensim.models.fasttext import load_facebook_vectors, save_facebook_model

    model = FastText(_sentences(), vector_size=12, min_count=1, window=3, seed=7, workers=1, epochs=3, bucket=2000)
    path = tmp_path / "ft.bin"
    save_facebook_model(model, str(path))
    ref = load_facebook_vectors(str(path))
    root = tmp_path / "store"
    r = cli(root, "import", "--format", "fasttext", path, "--name", "fasttext")
    assert r.exit_code == 0, r.output
    t = load_embeddings("fasttext", root=root)
    assert set(t.entities) == set(ref.index_to_key)
    np.testing.assert_allclose(t.vector("sofa"), ref["sofa"], atol=1e-6)
    # with --names thor, fastText builds out-of-vocabulary words from n-grams
    r = cli(root, "import", "--format", "fasttext", path, "--name", "fasttext-thor", "--names", "thor")
    assert r.exit_code == 0, r.output
    t = load_embeddings("fasttext-thor", root=root)
    assert len(t) == 122 and "CreditCard" in t
    np.testing.assert_allclose(t.vector("CreditCard"), (ref["credit"] + ref["card"]) / 2, atol=1e-6)
    bad = tmp_path / "nope.bin"
    bad.write_bytes(b"\x00" * 64)
    r = cli(root, "import", "--format", "fasttext", bad, "--name", "ft2")
    assert r.exit_code == 2 and "fastText" in r.output
