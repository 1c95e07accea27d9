"""A persisted folder out (an append-only store): each run starts from the current
content, adds to it, and is installed by the same atomic swap as any out."""
from __future__ import annotations

import os
import textwrap
from pathlib import Path

import pytest

from pipeline.dag import build_dag
from pipeline.engine import RunOptions, run
from pipeline.errors import DagError
from pipeline.project import load_project
from pipeline.stage import StageSpec


def write_project(root: Path, package: str = "persiststages") -> Path:
    (root / package).mkdir(parents=True)
    (root / package / "__init__.py").write_text("")
    (root / package / "append.py").write_text(textwrap.dedent('''
        import os

        def run(ctx):
            # Idempotent, as a persisted out's stage must be: the same input adds nothing twice.
            store = ctx.out("store/")
            tag = ctx.param("tag")
            item = store / f"item-{tag}.txt"
            if not item.exists():
                item.write_text(f"{tag}\\n")
                os.chmod(item, 0o444)  # immutable once written, as the embedding store's tables
            (store / "index.txt").write_text("".join(p.read_text() for p in sorted(store.glob("item-*.txt"))))
            if os.environ.get("PERSIST_FAIL"):
                raise RuntimeError("failed after writing")
    '''))
    (root / package / "registry.py").write_text(textwrap.dedent(f'''
        from pipeline.stage import StageSpec
        STAGES = [StageSpec(name="append", entry="{package}.append:run", outs=("store/",), persist=("store/",),
                            params=("tag",))]
    '''))
    (root / "pyproject.toml").write_text(
        f'[project]\nname = "p"\nversion = "0"\n[tool.pipeline]\nstages = "{package}.registry:STAGES"\n')
    (root / "params.yaml").write_text("tag: a\n")
    return root


def test_each_run_adds_to_the_current_content_and_shares_immutable_files(tmp_path: Path, monkeypatch):
    root = write_project(tmp_path / "p")
    run(load_project(root))
    first = root / "store" / "item-a.txt"
    inode = first.stat().st_ino
    (root / "params.yaml").write_text("tag: b\n")
    run(load_project(root))
    assert sorted(p.name for p in (root / "store").iterdir()) == ["index.txt", "item-a.txt", "item-b.txt"]
    assert (root / "store" / "index.txt").read_text() == "a\nb\n"
    assert first.stat().st_ino == inode  # hard-linked into the new copy, not rewritten
    run(load_project(root), RunOptions(force=True))
    assert (root / "store" / "index.txt").read_text() == "a\nb\n"  # a rerun adds nothing
    # A failed run leaves the current content exactly as it was.
    before = {p.name: p.read_bytes() for p in (root / "store").iterdir()}
    monkeypatch.setenv("PERSIST_FAIL", "1")
    report = run(load_project(root), RunOptions(force=True))
    assert report.results[0].action == "failed"
    assert {p.name: p.read_bytes() for p in (root / "store").iterdir()} == before
    assert not (root / ".pipeline" / "tmp" / "append").exists()


def test_files_written_by_hand_into_a_persisted_out_survive_a_rerun(tmp_path: Path):
    root = write_project(tmp_path / "p")
    run(load_project(root))
    (root / "store" / "imported.txt").write_text("added by a user command\n")
    report = run(load_project(root))
    assert report.results[0].action == "ran"  # the out changed: the stage repairs/extends it
    assert (root / "store" / "imported.txt").read_text() == "added by a user command\n"
    assert os.access(root / "store" / "imported.txt", os.W_OK)  # writable files are copied, not linked


def test_persist_must_name_an_out():
    with pytest.raises(DagError, match="persist entry 'x/' is not one of its outs"):
        build_dag([StageSpec("a", "m:f", outs=("store/",), persist=("x/",))])
