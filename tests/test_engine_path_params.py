"""A param that names an input file (`data.path`, `kg.openke_path`, ...) is tracked by
content, like a dep: editing the file it points at makes the stage stale."""
from __future__ import annotations

import textwrap
from pathlib import Path

from pipeline.engine import RunOptions, run
from pipeline.hashing import HashCache
from pipeline.lock import read_lock
from pipeline.project import load_project
from pipeline.status import compute_status


def write_project(root: Path, package: str) -> Path:
    (root / package).mkdir(parents=True)
    (root / package / "__init__.py").write_text("")
    (root / package / "copy.py").write_text(textwrap.dedent('''
        from pathlib import Path

        def run(ctx):
            src = Path(ctx.root, ctx.param("src.path"))
            ctx.out("out.txt").write_text(src.read_text().upper())
    '''))
    (root / package / "registry.py").write_text(textwrap.dedent(f'''
        from pipeline.stage import StageSpec
        STAGES = [StageSpec(name="copy", entry="{package}.copy:run", outs=("out.txt",),
                            params=("src",), path_params=("src.path",), code=("{package}/copy.py",))]
    '''))
    (root / "pyproject.toml").write_text(
        f'[project]\nname = "p"\nversion = "0"\n[tool.pipeline]\nstages = "{package}.registry:STAGES"\n')
    (root / "params.yaml").write_text("src:\n  path: inputs/a.txt\n")
    (root / "inputs").mkdir()
    (root / "inputs" / "a.txt").write_text("hello\n")
    return root


def reasons(root: Path) -> tuple[str, ...]:
    project = load_project(root)
    return compute_status(project, HashCache(root), read_lock(project.lock_path))["copy"].reasons


def test_editing_the_file_a_param_names_makes_the_stage_stale(tmp_path: Path):
    root = write_project(tmp_path / "proj", "pathparam_pkg_a")
    report = run(load_project(root), RunOptions())
    assert [r.action for r in report.results] == ["ran"]
    assert reasons(root) == ()
    (root / "inputs" / "a.txt").write_text("hello again\n")
    assert any("inputs/a.txt changed" in r for r in reasons(root))
    run(load_project(root), RunOptions())
    assert (root / "out.txt").read_text() == "HELLO AGAIN\n"
    assert reasons(root) == ()


def test_a_missing_file_named_by_a_param_fails_the_stage_and_keeps_the_output(tmp_path: Path):
    root = write_project(tmp_path / "proj", "pathparam_pkg_b")
    run(load_project(root), RunOptions())
    (root / "inputs" / "a.txt").unlink()
    report = run(load_project(root), RunOptions())
    assert report.results[0].action == "failed" and "inputs/a.txt" in report.results[0].error
    assert (root / "out.txt").read_text() == "HELLO\n"
