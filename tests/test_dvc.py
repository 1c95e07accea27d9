"""dvc.yaml: the committed file equals the generated one, and real DVC accepts it."""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pipeline.dvcgen import CODE_DIR, code_deps, code_links, code_links_drift, dvc_document, render_dvc_yaml
from pipeline.project import load_project
from pipeline.testing import write_toy_project
from tests.support.e2e import WarmRun, copy_warm
from tests.test_report import nav_dir  # noqa: F401  (the real report, for `dvc plots show`)

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
DVC = shutil.which("dvc", path=str(BIN)) or shutil.which("dvc")


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("TOY_")}
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"  # `pipeline` for dvc's cmd
    env["DVC_NO_ANALYTICS"] = "1"
    return env


#: A guard against a hung subprocess only (a DVC command here runs one stage of the small
#: project at most, seconds): generous, so a loaded machine never fails a test on time.
SUBPROCESS_TIMEOUT_S = 900


def _sh(args: list[str], cwd: Path, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(args, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT_S)
    if check and proc.returncode != 0:
        raise AssertionError(f"{' '.join(args)} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


def _dvc_repo(folder: Path) -> None:
    _sh(["git", "init", "-q"], folder)
    _sh(["git", "config", "user.email", "t@example.com"], folder)
    _sh(["git", "config", "user.name", "t"], folder)
    _sh([DVC, "init", "-q"], folder)


def test_committed_dvc_yaml_equals_the_generated_one():
    committed = (ROOT / "dvc.yaml").read_text()
    assert committed == render_dvc_yaml(load_project(ROOT)), "dvc.yaml is out of date: run `pipeline dvc`"
    assert code_links_drift(load_project(ROOT)) == [], f"{CODE_DIR}/ is out of date: run `pipeline dvc`"


def test_dvc_document_mirrors_the_registry():
    project = load_project(ROOT)
    doc = dvc_document(project)
    assert list(doc["stages"]) == list(project.dag.order)
    for spec in project.stages:
        stage = doc["stages"][spec.name]
        assert stage["cmd"] == f"pipeline run {spec.name} --force --no-upstream"
        code = {key for key, path in project.code.closure(spec.entry.partition(":")[0]).files
                if Path(path).stat().st_size}  # an empty __init__.py has nothing to track
        # The code is one dep, the stage's folder of links to exactly those files.
        folder = f"{CODE_DIR}/{spec.name}"
        assert set(stage.get("deps", [])) == {folder, *(p.rstrip("/") for p in spec.deps)}
        linked = {link.removeprefix(folder + "/") for link in code_links(project) if link.startswith(folder + "/")}
        assert linked == code | set(spec.code) | set(spec.data) == set(code_deps(project, spec))
        for rel in linked:
            assert (ROOT / folder / rel).resolve() == (ROOT / rel).resolve()
        assert stage.get("params", []) == list(spec.params)
        plain = {o if isinstance(o, str) else next(iter(o)) for o in stage.get("outs", [])}
        outs = plain | {k for m in stage.get("metrics", []) + stage.get("plots", []) for k in m}
        assert outs == {o.rstrip("/") for o in spec.outs}
    # Metrics inside an out folder cannot be DVC outs of their own: top-level entries.
    inside = [m for s in project.stages for m in s.metrics if m not in s.outs]
    assert doc.get("metrics", []) == inside


def test_every_data_plot_names_its_axes():
    """A CSV plot without x/y is drawn by DVC as row number against the last column."""
    project = load_project(ROOT)
    tables = [p for s in project.stages for p in s.plot_entries if p.path.endswith((".csv", ".json", ".tsv"))]
    assert {Path(p.path).stem for p in tables} >= {"prior_gain", "sr_spl", "spl_by_length", "kg_neighbourhoods",
                                                    "spl_by_n", "spl_by_leg"}
    assert [p.path for p in tables if not (p.x and p.y and p.template)] == []
    declared = {next(iter(p)) if isinstance(p, dict) else p: p for p in dvc_document(project).get("plots", [])}
    for plot in tables:
        assert declared[plot.path] == {plot.path: plot.dvc_options()}


def _axes(content: dict) -> dict[str, str]:
    """The x and y fields of a rendered vega-lite plot (its first layer that encodes them)."""
    if "encoding" in content and "x" in content["encoding"]:
        return {axis: content["encoding"][axis]["field"] for axis in ("x", "y")}
    for layer in content.get("layer", []):
        found = _axes(layer)
        if found:
            return found
    return {}


@pytest.mark.slow
@pytest.mark.skipif(DVC is None, reason="dvc is not installed (pip install -e '.[test]')")
def test_dvc_plots_show_draws_the_report_tables_on_their_declared_columns(nav_dir, tmp_path: Path):  # noqa: F811
    """The real report's CSVs, rendered by `dvc plots show --json`: every table is
    declared, and drawn on columns it has."""
    import csv

    from pipeline.stage import StageContext
    from stages.report import run
    from tests.test_report import PARAMS

    root, _ = nav_dir
    run(StageContext(root=root, params=PARAMS))
    repo = tmp_path / "repo"
    repo.mkdir()
    for name in ("dvc.yaml", "params.yaml"):
        shutil.copy(ROOT / name, repo / name)
    shutil.copytree(root / "reports", repo / "reports")
    _dvc_repo(repo)
    shown = json.loads(_sh([DVC, "plots", "show", "--json"], repo).stdout)
    # (the fixture runs no multi-object or sequential task: their plots are missing, nothing else)
    errors = [e for e in shown.get("errors", []) if (repo / e["source"]).exists() or e["type"] != "FileNotFoundError"]
    assert errors == []
    written = sorted(p.relative_to(repo).as_posix() for p in (repo / "reports" / "plots").glob("*.csv"))
    assert len(written) >= 4
    plots = {p.path: p for s in load_project(ROOT).stages for p in s.plot_entries}
    for path in written:
        assert path in plots, f"{path} is written by the report but not declared"
        with open(repo / path, newline="") as fh:
            header = next(csv.reader(fh))
        axes = _axes(shown["data"][path][0]["content"])
        assert axes == {"x": plots[path].x, "y": plots[path].y} and set(axes.values()) <= set(header), (path, axes)


@pytest.mark.slow
@pytest.mark.skipif(DVC is None, reason="dvc is not installed (pip install -e '.[test]')")
def test_real_dvc_accepts_the_projects_dvc_yaml(tmp_path: Path):
    """`dvc dag` and `dvc repro --dry` on a copy of the project's dvc.yaml.

    DVC hashes every dep even in a dry run, so the copy gets the real code files and,
    for paths that only exist after a run (stage outputs) or whose code has not landed
    yet, empty placeholders: this checks the file, not the stages.
    """
    repo = tmp_path / "repo"
    repo.mkdir()
    for name in ("dvc.yaml", "params.yaml"):
        shutil.copy(ROOT / name, repo / name)
    shutil.copytree(ROOT / CODE_DIR, repo / CODE_DIR, symlinks=True)  # relative links: to the copy's files
    project = load_project(ROOT)
    for spec in project.stages:
        code = (*(key for key, _ in project.code.closure(spec.entry.partition(":")[0]).files), *spec.code, *spec.data)
        for path in code + spec.deps + spec.outs:
            src, dst = ROOT / path, repo / path
            if path in code and src.exists():
                if src.is_dir():
                    shutil.copytree(src, dst, dirs_exist_ok=True, ignore=shutil.ignore_patterns("__pycache__"))
                else:
                    dst.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy(src, dst)
            elif path.endswith("/"):
                dst.mkdir(parents=True, exist_ok=True)
            elif not dst.exists():
                dst.parent.mkdir(parents=True, exist_ok=True)
                dst.write_text("")
    _dvc_repo(repo)
    mermaid = _sh([DVC, "dag", "--md"], repo).stdout
    names = dict(re.findall(r'(node\d+)\["([^"]+)"\]', mermaid))
    dvc_edges = {(names[a], names[b]) for a, b in re.findall(r"(node\d+)-->(node\d+)", mermaid)}
    ours = {(up, name) for name in project.dag.order for up in project.dag.upstream[name]}
    assert dvc_edges == ours  # DVC derives the same DAG from dvc.yaml as the engine from the registry
    dry = _sh([DVC, "repro", "--dry"], repo).stdout
    for name in project.dag.order:
        assert f"pipeline run {name} --force --no-upstream" in dry
    order = [dry.index(f"Running stage '{name}'") for name in ("acquire", "extract", "report")]
    assert order == sorted(order)


@pytest.mark.slow
@pytest.mark.skipif(DVC is None, reason="dvc is not installed (pip install -e '.[test]')")
def test_dvc_repro_runs_the_engine_and_both_agree_on_staleness(tmp_path: Path):
    toy = write_toy_project(tmp_path / "toy")
    _sh([sys.executable, "-m", "pipeline", "dvc"], toy)
    doc = yaml.safe_load((toy / "dvc.yaml").read_text())
    assert doc["stages"]["count"]["metrics"] == [{"data/count.json": {"cache": False}}]
    assert doc["metrics"] == ["data/split/metrics.json"] and doc["plots"] == ["reports/report.md"]
    _dvc_repo(toy)
    _sh([DVC, "repro"], toy)
    assert (toy / "summary.txt").read_text() == "total 15 seed 7\n"
    assert _sh([sys.executable, "-m", "pipeline", "status"], toy, check=False).returncode == 0
    assert "up to date" in _sh([DVC, "status"], toy).stdout
    (toy / "raw" / "input.txt").write_text("1\n2\n5\n")
    ours = _sh([sys.executable, "-m", "pipeline", "status"], toy, check=False)
    assert ours.returncode == 1 and "prepare: stale" in ours.stdout and "dep raw/input.txt changed" in ours.stdout
    theirs = _sh([DVC, "status"], toy).stdout
    assert "prepare:" in theirs and "other:" in theirs


@pytest.mark.slow
@pytest.mark.skipif(DVC is None, reason="dvc is not installed (pip install -e '.[test]')")
def test_exp_show_has_params_and_metrics_and_a_code_change_is_still_a_change(tmp_path: Path):
    """`dvc exp show`: one code column per stage (its folder of links), none per file;
    an edit of a code file, in place or by writing a new file over it, makes DVC rerun
    exactly the stages whose code it is (and their downstream), as the engine says."""
    toy = write_toy_project(tmp_path / "toy")
    _sh([sys.executable, "-m", "pipeline", "dvc"], toy)
    _dvc_repo(toy)
    _sh([DVC, "repro", "-q"], toy)
    _commit_all(toy, "toy")
    header = _sh([DVC, "exp", "show", "--csv"], toy).stdout.splitlines()[0].split(",")
    shown = json.loads(_sh([DVC, "exp", "show", "--json"], toy).stdout)[0]["data"]
    specs = load_project(toy).stages
    assert not [c for c in header if c.endswith(".py")]
    code_folders = {f"{CODE_DIR}/{s.name}" for s in specs}
    assert set(shown["deps"]) == code_folders | {d.rstrip("/") for s in specs for d in s.deps}
    assert code_folders <= set(header) and "total" in header and "a.scale" in header  # metrics, params
    assert "up to date" in _sh([DVC, "status"], toy).stdout

    other = toy / "toystages" / "other.py"
    other.write_text(other.read_text() + "\n# an edit in place\n")
    theirs = _sh([DVC, "status"], toy).stdout
    assert f"{CODE_DIR}/other" in theirs and "prepare:" not in theirs
    ours = _sh([sys.executable, "-m", "pipeline", "status"], toy, check=False).stdout
    assert "other: stale" in ours and "prepare: stale" not in ours
    _sh([DVC, "repro", "-q"], toy)
    assert "up to date" in _sh([DVC, "status"], toy).stdout
    # An editor that saves by renaming a new file over the old one: still seen.
    fresh = other.with_name("other.py.new")
    fresh.write_text(other.read_text() + "# saved by rename\n")
    os.replace(fresh, other)
    assert f"{CODE_DIR}/other" in _sh([DVC, "status"], toy).stdout
    _sh([DVC, "repro", "-q"], toy)
    # A file every stage imports: every stage's folder changes.
    common = toy / "toystages" / "common.py"
    common.write_text(common.read_text() + "\n# shared\n")
    theirs = _sh([DVC, "status"], toy).stdout
    assert all(f"{s.name}:" in theirs for s in specs), theirs
    assert _sh([sys.executable, "-m", "pipeline", "dvc", "--check"], toy).returncode == 0


def test_pipeline_dvc_check_names_a_missing_or_wrong_link(tmp_path: Path):
    toy = write_toy_project(tmp_path / "toy")
    _sh([sys.executable, "-m", "pipeline", "dvc"], toy)
    link = next((toy / CODE_DIR / "other").rglob("other.py"))
    assert link.is_symlink() and link.resolve() == (toy / "toystages" / "other.py").resolve()
    link.unlink()
    (toy / CODE_DIR / "stray").mkdir()
    os.symlink("../toystages/common.py", toy / CODE_DIR / "stray" / "common.py")
    check = _sh([sys.executable, "-m", "pipeline", "dvc", "--check"], toy, check=False)
    assert check.returncode == 1 and f"{CODE_DIR} is out of date (2 links" in check.stderr, check.stderr
    again = _sh([sys.executable, "-m", "pipeline", "dvc"], toy)
    assert "wrote 2 links" in again.stdout and link.is_symlink() and not (toy / CODE_DIR / "stray").exists()
    assert _sh([sys.executable, "-m", "pipeline", "dvc", "--check"], toy).returncode == 0


def _commit_all(repo: Path, message: str) -> None:
    _sh(["git", "add", "-A"], repo)
    _sh(["git", "commit", "-q", "-m", message], repo)


def _dvc_project(tmp_path: Path, e2e_warm: WarmRun) -> Path:
    """A copy of the session's finished e2e project (tests/support/e2e.py) made a git + DVC
    repository whose outputs DVC tracks (data/, artifacts/, reports/ ignored by git, cached
    by DVC): `dvc commit` records the engine's outputs in dvc.lock, as if `dvc repro` had
    made them (test_dvc_repro_runs_the_engine_and_both_agree_on_staleness runs `dvc repro`)."""
    repo = copy_warm(e2e_warm, tmp_path / "repo")
    _dvc_repo(repo)
    _sh([sys.executable, "-m", "pipeline", "dvc"], repo)
    _sh([DVC, "commit", "-f", "-q"], repo)
    return repo


@pytest.mark.slow
@pytest.mark.skipif(DVC is None, reason="dvc is not installed (pip install -e '.[test]')")
def test_remote_round_trip_push_clone_pull_is_fresh_for_both_engines(tmp_path: Path, e2e_warm: WarmRun,
                                                                    shared_data: Path):
    repo = _dvc_project(tmp_path, e2e_warm)
    assert "Running stage" not in _sh([DVC, "repro"], repo).stdout  # both engines see the same fresh outputs
    assert _sh([sys.executable, "-m", "pipeline", "status"], repo, check=False).returncode == 0
    # As a DVC user versions results: both locks in git, the outputs in a remote.
    _sh(["git", "add", "-f", "pipeline.lock"], repo)
    _commit_all(repo, "pipeline outputs")
    remote = tmp_path / "remote"
    _sh([DVC, "remote", "add", "-d", "local", str(remote)], repo)
    _commit_all(repo, "remote")
    _sh([DVC, "push", "-q"], repo)
    clone = tmp_path / "clone"
    _sh(["git", "clone", "-q", str(repo), str(clone)], tmp_path)
    _sh([DVC, "pull", "-q"], clone)
    assert "up to date" in _sh([DVC, "status"], clone).stdout
    repro = _sh([DVC, "repro"], clone).stdout
    assert "Running stage" not in repro  # a no-op
    status = _sh([sys.executable, "-m", "pipeline", "status"], clone, check=False)
    assert status.returncode == 0, status.stdout
    # The store is an output both engines track: an import is a change both see.
    _sh([sys.executable, "-m", "pipeline", "embeddings", "import", "--format", "spatialembeddings-graph",
         str(shared_data / "spatialembeddings"), "--name", "reference-graph"], clone)
    assert "export" in _sh([DVC, "status"], clone).stdout
    assert _sh([sys.executable, "-m", "pipeline", "status", "export"], clone, check=False).returncode == 1


@pytest.mark.slow
@pytest.mark.skipif(DVC is None, reason="dvc is not installed (pip install -e '.[test]')")
def test_dvc_exp_run_with_a_param_keeps_params_yaml_readable(tmp_path: Path, e2e_warm: WarmRun):
    repo = _dvc_project(tmp_path, e2e_warm)
    _commit_all(repo, "project")
    # A key only the last stage reads: DVC runs the engine for `report` alone, then rewrites params.yaml.
    ran = _sh([DVC, "exp", "run", "-S", "report.main_protocol=objectnav"], repo).stdout
    assert re.findall(r"Running stage '(\w+)'", ran) == ["report"]
    text = (repo / "params.yaml").read_text()
    assert "main_protocol: objectnav" in text
    # DVC writes params.yaml back as YAML 1.2 (a bare `on`); the engine reads it the same way.
    status = _sh([sys.executable, "-m", "pipeline", "status"], repo, check=False)
    assert "kg.relations changed" not in status.stdout and status.returncode == 0, status.stdout
    again = _sh([sys.executable, "-m", "pipeline", "run", "all"], repo)
    assert "nothing to run" in again.stderr
    assert _sh([sys.executable, "-m", "pipeline", "params", "kg.relations"], repo).stdout.startswith(
        "kg.relations:\n- 'on'")
