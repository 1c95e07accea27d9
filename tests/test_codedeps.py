"""Stage code derived from imports (pipeline/codedeps.py), and what the lock makes of it."""
from __future__ import annotations

import ast
import os
import subprocess
import textwrap
import time
from pathlib import Path

from pipeline.codedeps import CodeIndex, PackageVersions, module_imports
from pipeline.engine import run
from pipeline.hashing import HashCache
from pipeline.lock import read_lock
from pipeline.project import load_project
from pipeline.stage import StageContext
from pipeline.status import compute_status
from pipeline.testing import write_toy_project
from tests.support.engine import clean_env, pipeline_process

ROOT = Path(__file__).resolve().parents[1]


def _age(*paths: Path) -> None:
    """Move mtimes out of the racy window, as after any pause."""
    old = time.time() - 10
    for p in paths:
        os.utime(p, (old, old))


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text).lstrip())


def test_imports_anywhere_in_a_module_are_found():
    tree = ast.parse(textwrap.dedent("""
        import a.b
        from c import d, e as f
        from . import sibling
        from ..up import thing
        NAME = "lit.eral"
        def fn():
            import g
            from h.i import j
            importlib.import_module("k.l")
            __import__(NAME)
        if False:
            from m import *
    """))
    found = set(module_imports(tree, "pkg.sub.mod", is_package=False))
    assert {"a.b", "c", "c.d", "c.e", "pkg.sub", "pkg.sub.sibling", "pkg.up", "pkg.up.thing", "g", "h.i", "h.i.j",
            "k.l", "lit.eral", "m"} <= found


def test_closure_follows_own_packages_only_and_includes_package_inits(tmp_path: Path):
    _write(tmp_path, {
        "app/__init__.py": "",
        "app/entry.py": "import numpy\nfrom app.lib import helper\ndef run(ctx):\n    from app.sub.deep import x\n",
        "app/lib.py": "import json\ndef helper(): ...\n",
        "app/sub/__init__.py": "",
        "app/sub/deep.py": "from ..lib import helper\nimport yaml\nx = 1\n",
        "app/unused.py": "import torch\n",
        "pipeline/__init__.py": "",
    })
    closure = CodeIndex(tmp_path).closure("app.entry")
    assert [k for k, _ in closure.files] == [
        "app/__init__.py", "app/entry.py", "app/lib.py", "app/sub/__init__.py", "app/sub/deep.py"]
    assert closure.external == ("numpy", "yaml")  # json is stdlib, torch is never imported


def test_parse_cache_makes_a_no_op_parse_nothing(tmp_path: Path, monkeypatch):
    _write(tmp_path, {"app/__init__.py": "", "app/entry.py": "from app import lib\n", "app/lib.py": "import numpy\n"})
    _age(*tmp_path.rglob("*.py"))
    cache = tmp_path / "codedeps.json"
    first = CodeIndex(tmp_path, cache)
    expected = first.closure("app.entry")
    first.save()
    parsed = []
    real_parse = ast.parse
    monkeypatch.setattr(ast, "parse", lambda *a, **k: parsed.append(a) or real_parse(*a, **k))
    assert CodeIndex(tmp_path, cache).closure("app.entry") == expected
    assert parsed == []
    (tmp_path / "app/lib.py").write_text("import numpy\nimport scipy\n")
    assert CodeIndex(tmp_path, cache).closure("app.entry").external == ("numpy", "scipy")
    assert len(parsed) == 1


def test_editing_a_function_locally_imported_module_makes_its_stage_stale(tmp_path: Path):
    toy = write_toy_project(tmp_path / "toy")
    run(load_project(toy))
    lock = read_lock(toy / "pipeline.lock")
    assert "toystages/scaling.py" in lock["prepare"].code  # no list names it: derived from `from .scaling import`
    (toy / "toystages/scaling.py").write_text("def scale(value, factor):\n    return value * factor + 0\n")
    project = load_project(toy)
    status = compute_status(project, HashCache(toy), read_lock(project.lock_path))
    assert status["prepare"].reasons == ("code toystages/scaling.py changed",)
    assert not status["other"].reasons  # it never imports scaling
    assert {n for n, s in status.items() if not s.fresh} == {"prepare", "split", "count", "report", "summary"}


def test_stage_gets_the_code_hash_the_lock_holds(tmp_path: Path):
    toy = write_toy_project(tmp_path / "toy")
    (toy / "toystages" / "other.py").write_text(
        "import json\nfrom pipeline.stage import StageContext\n\n\n"
        "def run(ctx: StageContext) -> None:\n"
        "    ctx.out('data/other.txt').write_text(json.dumps(ctx.code_hash))\n"
    )
    run(load_project(toy))
    lock = read_lock(toy / "pipeline.lock")
    assert (toy / "data/other.txt").read_text() == f'"{lock["other"].code_hash()}"'
    assert lock["other"].code_hash() != lock["prepare"].code_hash()
    assert StageContext(toy, {}).code_hash is None  # a hand-built context has none


def _fake_distribution(site: Path, version: str) -> None:
    """A real installed distribution `fakedist` (module `fakemod`) in a site-packages folder."""
    for old in site.glob("fakedist-*.dist-info"):
        for f in old.iterdir():
            f.unlink()
        old.rmdir()
    info = site / f"fakedist-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: fakedist\nVersion: {version}\n")
    (info / "top_level.txt").write_text("fakemod\n")
    (info / "RECORD").write_text("fakemod/__init__.py,,\n")
    (site / "fakemod").mkdir(exist_ok=True)
    (site / "fakemod" / "__init__.py").write_text("")


def test_a_changed_package_version_is_a_reason(tmp_path: Path):
    toy = write_toy_project(tmp_path / "toy")
    site = tmp_path / "env" / "site-packages"
    _fake_distribution(site, "1.0")
    count = toy / "toystages" / "count.py"
    count.write_text("import fakemod  # noqa: F401\n" + count.read_text())
    env = clean_env(PYTHONPATH=os.pathsep.join([str(site), str(ROOT)]))

    def pipeline(*args: str) -> subprocess.CompletedProcess:
        return pipeline_process(toy, *args, env=env)

    assert pipeline("run").returncode == 0
    assert read_lock(toy / "pipeline.lock")["count"].packages == {"fakedist": "1.0"}
    time.sleep(0.01)
    _fake_distribution(site, "1.1")
    status = pipeline("status", "count")
    assert status.returncode == 1 and "package fakedist 1.0 -> 1.1" in status.stdout


def test_package_versions_cache_follows_installs(tmp_path: Path, monkeypatch):
    site = tmp_path / "site-packages"
    _fake_distribution(site, "2.0")
    monkeypatch.syspath_prepend(str(site))
    cache = tmp_path / "packages.json"
    versions = PackageVersions(cache)
    assert versions.versions(("fakemod", "no_such_module_xyz")) == {"fakedist": "2.0"}
    versions.save()
    assert PackageVersions(cache).versions(("fakemod",)) == {"fakedist": "2.0"}
    time.sleep(0.01)
    _fake_distribution(site, "2.1")
    assert PackageVersions(cache).versions(("fakemod",)) == {"fakedist": "2.1"}


def test_a_copied_state_folder_does_not_vouch_for_the_originals_code(tmp_path: Path):
    import shutil

    toy = write_toy_project(tmp_path / "toy")
    _age(*toy.rglob("*.py"))
    run(load_project(toy, use_parse_cache=True))
    copy = tmp_path / "copy"
    shutil.copytree(toy, copy)  # .pipeline/ (its remembered closures) comes along
    closure = load_project(copy, use_parse_cache=True).code.closure("toystages.count")
    assert all(path.startswith(str(copy)) for _, path in closure.files)
