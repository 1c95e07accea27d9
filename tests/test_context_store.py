"""The versioned scorer store (models.store.scorers): a real contextual model, trained on
real iTHOR scenes, stored, loaded, checked and repaired."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pyarrow as pa
import pytest

from models.context.spec import MODEL_FILE, SPEC_FILE
from models.store.errors import CorruptTableError, UnknownModelError, UnknownVersionError
from models.store.scorers import (
    INDEX_NAME,
    load_scorer,
    read_scorer_index,
    repair_scorers,
    resolve_scorer,
    scan_scorers,
    store_scorer,
)
from tests.test_context import tables, trained_json

__all__ = ["tables"]


def files_of(text: str) -> dict[str, bytes]:
    spec = json.loads(text)["spec"]
    return {MODEL_FILE: text.encode(), SPEC_FILE: (json.dumps(spec, indent=1, sort_keys=True) + "\n").encode()}


@pytest.fixture(scope="module")
def two_models(tables: dict[str, pa.Table]) -> tuple[str, str]:
    return trained_json(tables), trained_json(tables, max_iter=5)


def test_same_model_same_version_and_current_follows_the_last(two_models: tuple[str, str], tmp_path: Path) -> None:
    a, b = two_models
    first, new = store_scorer(tmp_path, "context", files_of(a), {"code_hash": "x"})
    assert new and first.seq == 1
    again, new_again = store_scorer(tmp_path, "context", files_of(a), {"code_hash": "x"})
    assert again == first and not new_again
    index_bytes = (tmp_path / INDEX_NAME).read_bytes()
    second, _ = store_scorer(tmp_path, "context", files_of(b), {})
    assert second.version != first.version and second.seq == 2
    assert resolve_scorer("context", "current", tmp_path) == second
    assert resolve_scorer("context", first.version[:6], tmp_path) == first
    assert resolve_scorer("context", "latest", tmp_path) == second
    # back to the first model: no new version, current moves back, the index as before
    store_scorer(tmp_path, "context", files_of(a), {"code_hash": "x"})
    assert resolve_scorer("context", root=tmp_path) == first
    assert len(read_scorer_index(tmp_path).scorers["context"]) == 2
    assert (tmp_path / INDEX_NAME).read_bytes() != index_bytes  # it lists the second version too
    assert load_scorer("context", root=tmp_path).to_json() == a
    assert load_scorer("context", second.version, tmp_path).to_json() == b
    assert scan_scorers(tmp_path).clean


def test_unknown_names_and_versions_are_named(two_models: tuple[str, str], tmp_path: Path) -> None:
    with pytest.raises(UnknownModelError, match="no scorer 'context'"):
        load_scorer("context", root=tmp_path)
    entry, _ = store_scorer(tmp_path, "context", files_of(two_models[0]), {})
    with pytest.raises(UnknownModelError, match="unknown scorer 'contxt'"):
        load_scorer("contxt", root=tmp_path)
    with pytest.raises(UnknownVersionError, match="unknown version 'ffff'"):
        load_scorer("context", "ffff", tmp_path)
    assert load_scorer("context", entry.version, tmp_path).to_json() == two_models[0]


def test_a_changed_file_is_refused_named_and_found_by_the_scan(two_models: tuple[str, str], tmp_path: Path) -> None:
    entry, _ = store_scorer(tmp_path, "context", files_of(two_models[0]), {})
    path = tmp_path / "context" / entry.version / MODEL_FILE
    text = path.read_text()
    path.write_text(text.replace('"learning_rate":0.1', '"learning_rate":0.2'))
    with pytest.raises(CorruptTableError, match=rf"context@{entry.version}: context/{entry.version}/model.json: "
                                                "changed since it was stored; run `pipeline run train_context -f`"):
        load_scorer("context", root=tmp_path)
    scan = scan_scorers(tmp_path)
    assert not scan.clean and any("model.json: changed" in f for f in scan.findings)
    # storing the same model again rewrites the damaged copy
    again, new = store_scorer(tmp_path, "context", files_of(two_models[0]), {})
    assert new and again.version == entry.version and again.seq == entry.seq
    assert load_scorer("context", root=tmp_path).to_json() == two_models[0] and scan_scorers(tmp_path).clean


def test_repair_rebuilds_a_lost_index_and_removes_leftovers(two_models: tuple[str, str], tmp_path: Path) -> None:
    a, b = two_models
    first, _ = store_scorer(tmp_path, "context", files_of(a), {})
    store_scorer(tmp_path, "context", files_of(b), {})
    store_scorer(tmp_path, "context", files_of(a), {})  # current: the first again
    before = (tmp_path / INDEX_NAME).read_bytes()
    (tmp_path / "context" / ".tmp-half").mkdir()
    (tmp_path / INDEX_NAME).write_text("{not json")
    scan = scan_scorers(tmp_path)
    assert any("unreadable scorer index" in f for f in scan.findings) and any(".tmp-half" in f for f in scan.findings)
    with pytest.raises(Exception, match="fsck --repair"):
        load_scorer("context", root=tmp_path)
    fixed = repair_scorers(tmp_path)
    assert fixed.clean and fixed.versions == 2 and not (tmp_path / "context" / ".tmp-half").exists()
    # without the old index, current is the newest; the versions and records are the same
    assert resolve_scorer("context", root=tmp_path).seq == 2
    assert {e.version for e in read_scorer_index(tmp_path).scorers["context"].values()} == \
        {e["version"] for e in json.loads(before)["scorers"]["context"]["versions"]}
    # a lost version folder is reported, and repair drops it from the index
    shutil.rmtree(tmp_path / "context" / first.version)
    assert any("folder is gone" in f for f in scan_scorers(tmp_path).findings)
    assert repair_scorers(tmp_path).clean and len(read_scorer_index(tmp_path).scorers["context"]) == 1


def test_fsck_checks_the_scorers_beside_the_store(two_models: tuple[str, str], tmp_path: Path) -> None:
    from click.testing import CliRunner

    from app.cli.embeddings import embeddings

    entry, _ = store_scorer(tmp_path / "scorers", "context", files_of(two_models[0]), {})

    def fsck(*extra: str) -> tuple[int, str]:
        r = CliRunner().invoke(embeddings, ["--root", str(tmp_path / "embeddings"), "fsck", *extra])
        return r.exit_code, r.output

    vectors = tmp_path / "tiny.txt"
    vectors.write_text("2 3\nApple 1 0 0\nBowl 0 1 0\n", encoding="utf-8")
    r = CliRunner().invoke(embeddings, ["--root", str(tmp_path / "embeddings"), "import", "--format", "word2vec",
                                        str(vectors), "--name", "tiny"])
    assert r.exit_code == 0, r.output
    code, out = fsck()
    assert code == 0 and "scorers" in out and "1 version(s); whole" in out
    (tmp_path / "scorers" / INDEX_NAME).unlink()
    code, out = fsck()
    assert code == 1 and f"scorers: context/{entry.version}: not in index.json" in out
    code, out = fsck("--repair")
    assert code == 0 and "repaired scorers: rewrote index.json" in out
    assert resolve_scorer("context", root=tmp_path / "scorers") == entry
