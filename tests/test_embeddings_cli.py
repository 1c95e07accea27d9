"""`pipeline embeddings ...` through click's CliRunner on the group object, on real and gensim-written files."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner, Result

from app.cli.embeddings import embeddings
from models.store import list_versions, load_embeddings
from models.store.index import read_index
from tests.support.store_project import STORE, make_store_project, pipeline, run_export, tree_hashes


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


@pytest.mark.parametrize("binary", [False, True])
def test_word2vec_export_then_import_gives_the_same_version(store: Path, tmp_path: Path, binary: bool,
                                                            caplog: pytest.LogCaptureFixture) -> None:
    table = load_embeddings("reference-robocse", root=store)
    assert "word" not in table.kinds and len(set(table.kinds)) > 1 and table.meta.alias is not None
    out = tmp_path / "v.w2v"
    caplog.set_level("WARNING")
    r = cli(store, "export", "reference-robocse", "--format", "word2vec", out, *(["--binary"] if binary else []))
    assert r.exit_code == 0, r.output
    assert not [rec for rec in caplog.records if rec.levelname == "WARNING"], caplog.text  # gensim's "count" one
    assert f"{out}.store.json" in r.output
    other = tmp_path / "other"
    r = cli(other, "import", "--format", "word2vec", out, "--name", "reference-robocse")
    assert r.exit_code == 0, r.output
    back = load_embeddings("reference-robocse", root=other)
    assert back.version == table.version and back.kinds == table.kinds and back.meta == table.meta
    assert cli(other, "similar", "reference-robocse", "apple.o", "--kind", "object").exit_code == 0
    # Under another name: a new version (the name is part of it), the kinds still there.
    assert cli(other, "import", "--format", "word2vec", out, "--name", "renamed").exit_code == 0
    assert load_embeddings("renamed", root=other).kinds == table.kinds
    # Vectors changed after the export: the kinds hold, the metadata is the import's.
    kv_bytes = bytearray(out.read_bytes())
    kv_bytes[-2] ^= 1
    out.write_bytes(bytes(kv_bytes))
    assert cli(other, "import", "--format", "word2vec", out, "--name", "edited").exit_code == 0
    edited = load_embeddings("edited", root=other)
    assert edited.kinds == table.kinds and edited.meta.source == "import:word2vec" and edited.meta.alias is None
    # A record that lists other words is refused by name.
    record = Path(f"{out}.store.json")
    data = json.loads(record.read_text())
    data["entities"][0] = "spaceship.o"
    record.write_text(json.dumps(data))
    r = cli(other, "import", "--format", "word2vec", out, "--name", "stale")
    assert r.exit_code == 2 and f"{record}: lists other words than {out}" in r.output, r.output


@pytest.mark.slow
def test_fsck_prints_the_command_that_repairs_a_flipped_byte(exported: Path, tmp_path: Path) -> None:
    import os
    import re
    import shlex

    project = tmp_path / "p"
    shutil.copytree(exported, project, symlinks=True)
    store = project / STORE
    entry = list_versions("deepwalk", store)[0]
    table = store / entry.path
    stat = table.stat()
    data = bytearray(table.read_bytes())
    data[len(data) // 2] ^= 0x01  # inside the vectors: same size, same mtime
    table.chmod(0o644)
    table.write_bytes(bytes(data))
    table.chmod(0o444)
    os.utime(table, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    check = pipeline(project, "embeddings", "fsck")
    assert check.returncode == 1 and f"damaged  deepwalk@{entry.version}" in check.stdout, check.stdout
    command = re.search(r"`(pipeline [^`]+)` exports it again", check.stdout)
    assert command is not None and command.group(1) == "pipeline run export --force", check.stdout
    # The printed command, as a user runs it (this project's training stages never ran: not upstream).
    run_export(project, *shlex.split(command.group(1))[3:])
    assert pipeline(project, "embeddings", "fsck").returncode == 0
    assert tree_hashes(store) == tree_hashes(exported / STORE)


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
    # a header claiming 2e9 hash buckets is refused before gensim allocates them
    import struct

    data = bytearray(path.read_bytes())
    struct.pack_into("<i", data, 40, 2_000_000_000)  # args.bucket
    huge = tmp_path / "huge.bin"
    huge.write_bytes(bytes(data))
    r = cli(root, "import", "--format", "fasttext", huge, "--name", "ft3")
    assert r.exit_code == 2 and f"{huge}: not a Facebook fastText .bin model file: its header claims" in r.output
    assert "2,000,00" in r.output and "MemoryError" not in r.output


# --------------------------------------------------------------------------- the real command in a project


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> Path:
    """A project copy whose export ran (the paper's vectors as its trained models)."""
    project = make_store_project(tmp_path_factory.mktemp("cli") / "p", shared_data)
    run_export(project)
    return project


@pytest.mark.slow
def test_import_goes_to_the_project_store_and_says_so(exported: Path, shared_data: Path, tmp_path: Path) -> None:
    elsewhere = tmp_path / "elsewhere"
    proc = pipeline(exported, "embeddings", "import", "--format", "spatialembeddings-graph",
                    str(shared_data / "spatialembeddings"), "--name", "reference-graph", cwd=exported / "stages",
                    env={"SPATIAL_EMBEDDINGS_ROOT": str(elsewhere)})
    assert proc.returncode == 0, proc.stderr
    store = exported / STORE
    version = load_embeddings("reference-graph", root=store).version
    assert f"reference-graph@{version}: 210 x 25, new version; now reference-graph@current" in proc.stdout
    assert f"stored in {store}" in proc.stdout
    assert "$SPATIAL_EMBEDDINGS_ROOT" in proc.stderr and str(elsewhere) in proc.stderr and not elsewhere.exists()
    entry = list_versions("reference-graph", store)[0]
    assert entry.origin == {"by": "import", "format": "spatialembeddings-graph",
                            "path": str((shared_data / "spatialembeddings").resolve()), "names": None}
    # The store is export's out: it changed, so export (and what reads the store) is stale.
    status = pipeline(exported, "status", "export")
    assert status.returncode == 1 and "out artifacts/embeddings/ changed" in status.stdout


def test_without_a_project_the_store_must_be_named(tmp_path: Path, shared_data: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """The group on its own (no `pipeline` project around it): --root or $SPATIAL_EMBEDDINGS_ROOT."""
    monkeypatch.delenv("SPATIAL_EMBEDDINGS_ROOT", raising=False)
    args = ["import", "--format", "spatialembeddings-graph", str(shared_data / "spatialembeddings"),
            "--name", "reference-graph"]
    nowhere = CliRunner().invoke(embeddings, args)
    assert nowhere.exit_code == 2 and "not inside a project" in nowhere.output and "--root" in nowhere.output
    monkeypatch.setenv("SPATIAL_EMBEDDINGS_ROOT", str(tmp_path / "s"))
    there = CliRunner().invoke(embeddings, args)
    assert there.exit_code == 0, there.output
    assert "which is no project's store: the pipeline does not read it" in there.output
    assert load_embeddings("reference-graph", root=tmp_path / "s").dim == 25


@pytest.mark.slow
def test_reserved_names_leave_the_store_whole(exported: Path, shared_data: Path) -> None:
    before = tree_hashes(exported / STORE)
    for name in ("index.json", ".hidden", "latest"):
        proc = pipeline(exported, "embeddings", "import", "--format", "spatialembeddings-graph",
                        str(shared_data / "spatialembeddings"), "--name", name)
        assert proc.returncode == 2 and f"{name!r}" in proc.stderr, proc.stderr
    assert tree_hashes(exported / STORE) == before
    assert pipeline(exported, "embeddings", "list").returncode == 0


@pytest.mark.slow
def test_queries_name_the_version_and_suggest_names(exported: Path) -> None:
    store = exported / STORE
    deepwalk = load_embeddings("deepwalk", root=store)
    proc = pipeline(exported, "embeddings", "similar", "deepwalk", "sink basin", "-k", "3", "--kind", "object")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith(f"# deepwalk@{deepwalk.version} (current): nearest to 'sink basin' (SinkBasin) "
                               "of kind 'object'; z = (cosine - mean) / sd")
    assert lines[1].split() == ["rank", "cosine", "z", "name"]
    hits = deepwalk.neighbours("SinkBasin", 3, kind="object")
    assert [ln.split() for ln in lines[2:]] == [[str(h.rank), f"{h.cosine:.4f}", f"{h.z:+.2f}", h.name] for h in hits]
    typo = pipeline(exported, "embeddings", "similar", "deepwalk", "Toastr")
    assert typo.returncode == 2 and "did you mean 'Toaster'" in typo.stderr
    typo = pipeline(exported, "embeddings", "show", "deepwalks")
    assert typo.returncode == 2 and "did you mean 'deepwalk'" in typo.stderr
    shown = json.loads(pipeline(exported, "embeddings", "show", "analogy@latest").stdout)
    assert shown["ref"] == f"analogy@{shown['version']} (latest)"
    out = pipeline(exported, "embeddings", "export", "analogy", "--format", "csv", str(exported / "a.csv"))
    assert out.returncode == 0 and f"wrote analogy@{shown['version']} (current)" in out.stdout
    listed = pipeline(exported, "embeddings", "list").stdout
    assert f"deepwalk@{deepwalk.version}" in listed and "(current, latest)" in listed


@pytest.mark.slow
def test_fsck_lists_damage_and_repairs_what_it_can(exported: Path, tmp_path: Path) -> None:
    project = tmp_path / "p"
    shutil.copytree(exported, project, symlinks=True)
    store = project / STORE
    assert pipeline(project, "embeddings", "fsck").returncode == 0
    index = (store / "index.json").read_bytes()
    (store / "index.json").write_bytes(index[:40])
    (store / "deepwalk" / ".tmp-deepwalk-1").mkdir()
    entry = list_versions("analogy", exported / STORE)[0]
    (store / entry.path).chmod(0o644)
    (store / entry.path).write_bytes(b"PAR1 broken")
    check = pipeline(project, "embeddings", "fsck")
    assert check.returncode == 1
    assert f"damaged  analogy@{entry.version}" in check.stdout
    assert "`pipeline run export --force` exports it again" in check.stdout
    assert "leftover deepwalk/.tmp-deepwalk-1" in check.stdout and "index    index.json" in check.stdout
    repaired = pipeline(project, "embeddings", "fsck", "--repair")
    assert repaired.returncode == 1  # the damaged table is left for the export
    assert "repaired rewrote index.json" in repaired.stdout and "repaired removed deepwalk/.tmp-deepwalk-1" in \
        repaired.stdout
    assert (store / "index.json").read_bytes() == index  # pins restored from the export manifest
    run_export(project)
    assert pipeline(project, "embeddings", "fsck").returncode == 0
    assert tree_hashes(store) == tree_hashes(exported / STORE)


@pytest.mark.parametrize("fmt, make", [
    ("word2vec", lambda p: p.write_bytes(b"2000000000 300\n" + b"x" * 100)),
    ("word2vec", lambda p: p.write_text("2000000000 300\nword 0.1 0.2\n")),
    ("spatialembeddings-robocse", None),
])
@pytest.mark.slow
def test_headers_claiming_absurd_sizes_are_refused_before_allocating(exported: Path, tmp_path: Path, fmt: str,
                                                                     make) -> None:
    if make is None:  # an .npy header claiming 2e9 x 300 floats, beside a valid entity2id.txt
        path = tmp_path / "robocse_vectors.npy"
        header = np.lib.format.header_data_from_array_1_0(np.zeros((1, 300), np.float32))
        header["shape"] = (2_000_000_000, 300)
        with open(path, "wb") as fh:
            np.lib.format.write_array_header_1_0(fh, header)
            fh.write(b"\0" * 1200)
        (tmp_path / "entity2id.txt").write_text("1\napple.o\t0\n")
    else:
        path = tmp_path / "vectors.bin"
        make(path)
    proc = pipeline(exported, "embeddings", "--root", str(tmp_path / "store"), "import", "--format", fmt, str(path),
                    "--name", "huge")
    assert proc.returncode == 2, proc.stderr
    assert str(path) in proc.stderr and "claims" in proc.stderr and "but the file holds" in proc.stderr
    assert "2,000,000,000" in proc.stderr and "Traceback" not in proc.stderr and "MemoryError" not in proc.stderr
    assert not (tmp_path / "store").exists()


@pytest.mark.slow
def test_import_waits_for_a_run_that_holds_the_project(exported: Path, tmp_path: Path, shared_data: Path) -> None:
    import subprocess
    import sys
    import time

    from pipeline.engine import root_lock

    project = tmp_path / "p"
    shutil.copytree(exported, project, symlinks=True)
    with root_lock(project):  # as a `pipeline run` holds it
        proc = subprocess.Popen(
            [sys.executable, "-m", "pipeline", "--project", str(project), "embeddings", "import", "--format",
             "spatialembeddings-graph", str(shared_data / "spatialembeddings"), "--name", "queued"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(3)
        assert proc.poll() is None  # waiting, not writing under the run
        assert "queued" not in read_index(project / STORE).models
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "waiting for the other" in err and "queued" in read_index(project / STORE).models
