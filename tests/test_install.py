"""The project as an installed tool: `pip install .` (not editable) into a fresh venv,
`pipeline init` in an empty folder, then the pipeline runs there with code hashes
taken from the installed modules."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import sysconfig
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

from stages.template import TOOL_PIPELINE, project_files

ROOT = Path(__file__).resolve().parents[1]
SCENES = "data.scenes=[FloorPlan1, FloorPlan26]"


def test_the_template_matches_the_repository():
    assert project_files()["params.yaml"] == (ROOT / "params.yaml").read_text()
    ours = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pipeline"]
    assert tomllib.loads(TOOL_PIPELINE)["tool"]["pipeline"] == ours


def test_the_installed_commands_are_the_projects_commands():
    """What `pipeline` offers outside a project (entry points) is what a project registers."""
    from pipeline.cli_app import COMMAND_GROUP, command_name

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    installed = project["entry-points"][COMMAND_GROUP]
    ours = tomllib.loads(TOOL_PIPELINE)["tool"]["pipeline"]["commands"]
    assert installed == {command_name(ref): ref for ref in ours}


def _sh(args: list[str], cwd: Path, env: dict[str, str] | None = None,
        check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    if check and proc.returncode != 0:
        raise AssertionError(f"{' '.join(args)} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}")
    return proc


@dataclass(frozen=True)
class Installed:
    """A venv holding the wheel of this checkout (not editable), its dependencies from this environment."""
    python: Path
    site: Path
    env: dict[str, str]

    def pipeline(self, *args: str, cwd: Path, check: bool = True,
                 env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
        return _sh([str(self.python), "-m", "pipeline", *args], cwd, {**self.env, **(env or {})}, check)


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Installed:
    tmp_path = tmp_path_factory.mktemp("install")
    # Build the wheel from a copy (a build leaves build/ and *.egg-info in its source).
    src = tmp_path / "src"
    top_level = {".git", ".venv", ".bench-venvs", "data", "artifacts", "reports", ".pipeline", "build", "tests",
                 "benchmarks", "docs", "pipeline.lock"}
    anywhere = shutil.ignore_patterns("*.egg-info", "__pycache__")

    def ignore(folder: str, names: list[str]) -> set[str]:
        # Only the checkout's own data/ is left out: kg/data/ is package data.
        return anywhere(folder, names) | (top_level & set(names) if Path(folder) == ROOT else set())

    shutil.copytree(ROOT, src, ignore=ignore)
    dist = tmp_path / "dist"
    _sh([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(dist), str(src)],
        tmp_path)
    venv = tmp_path / "venv"
    _sh([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp_path)
    site = venv / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    _sh([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site),
         *map(str, dist.glob("*.whl"))], tmp_path)
    # The dependencies (torch, gensim, ...) come from this environment's site-packages,
    # after the installed copy, so that the copy, not the checkout, is what runs.
    (site / "zz-dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "SPATIAL_EMBEDDINGS_ROOT", "PIPELINE_FAULT")}
    return Installed(venv / "bin" / "python", site, env)


@pytest.mark.slow
def test_the_consumer_commands_work_outside_any_project(installed: Installed, tmp_path: Path,
                                                         shared_data: Path):
    """Only the package installed, in a folder with no project above it: the store is found
    by --root, by $SPATIAL_EMBEDDINGS_ROOT, and the service answers the client."""
    from tests.support.serve import HOST, free_port, make_store

    store = make_store(tmp_path / "store", shared_data)
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    listed = installed.pipeline("--help", cwd=outside).stdout
    assert all(name in listed for name in ("embeddings", "serve", "kge-eval"))
    by_env = installed.pipeline("embeddings", "list", cwd=outside, env={"SPATIAL_EMBEDDINGS_ROOT": str(store)})
    by_root = installed.pipeline("embeddings", "--root", str(store), "list", cwd=outside)
    assert "reference-graph" in by_env.stdout and by_env.stdout == by_root.stdout
    nowhere = installed.pipeline("embeddings", "list", cwd=outside, check=False)
    assert nowhere.returncode == 2 and "--root" in nowhere.stderr and "Traceback" not in nowhere.stderr
    assert "kge-eval" in installed.pipeline("kge-eval", "--help", cwd=outside).stdout

    port = free_port()
    log = tmp_path / "serve.log"
    with open(log, "w") as out:
        server = subprocess.Popen([str(installed.python), "-m", "pipeline", "serve", "--root", str(tmp_path),
                                   "--store", str(store), "--host", HOST, "--port", str(port)],
                                  cwd=outside, env=installed.env, stdout=out, stderr=subprocess.STDOUT)
    try:
        url = f"http://{HOST}:{port}"
        name = _first_entity(store)
        deadline = time.monotonic() + 60
        while True:
            asked = installed.pipeline("embeddings", "similar", "reference-graph", name, "-k", "3", "--url", url,
                                       cwd=outside, check=False)
            if asked.returncode == 0 or time.monotonic() > deadline or server.poll() is not None:
                break
            time.sleep(0.5)
        assert asked.returncode == 0, f"{asked.stderr}\n{log.read_text()}"
        assert len([line for line in asked.stdout.splitlines() if line.strip()]) >= 3
    finally:
        os.kill(server.pid, signal.SIGTERM)
        try:
            server.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.kill(server.pid, signal.SIGKILL)
            server.wait(timeout=15)


def _first_entity(store: Path) -> str:
    from models.store.versions import load_embeddings

    return load_embeddings("reference-graph", "current", root=store).entities[0]


@pytest.mark.slow
def test_dvc_in_an_init_folder_tracks_only_the_projects_files(installed: Installed, tmp_path: Path):
    """The package's own files (type lists, templates, code) are the installed version's,
    which the lock records: dvc.yaml lists none of them, so `dvc repro` finds every dep."""
    import shutil as sh

    dvc = sh.which("dvc", path=str(Path(sys.executable).parent)) or sh.which("dvc")
    if dvc is None:
        pytest.skip("dvc is not installed (pip install -e '.[test]')")
    project = tmp_path / "empty"
    project.mkdir()
    installed.pipeline("init", cwd=project)
    for args in (["git", "init", "-q"], [dvc, "init", "-q"]):
        _sh(args, project, installed.env)
    installed.pipeline("dvc", cwd=project)
    import yaml

    stages = yaml.safe_load((project / "dvc.yaml").read_text())["stages"]
    deps = {dep for stage in stages.values() for dep in stage.get("deps", [])}
    assert deps and not [d for d in deps if d.startswith(("kg/", "stages/", "models/", "nav_eval/"))]
    # DVC hashes every dep even in a dry run: the outputs a run would make stand in empty.
    outs = [o if isinstance(o, str) else next(iter(o)) for stage in stages.values()
            for o in stage.get("outs", []) + stage.get("metrics", []) + stage.get("plots", [])]
    made = [d for d in deps if any(d == o or d.startswith(o + "/") for o in outs)]
    for rel in sorted(set(outs) | set(made), key=lambda r: -len(Path(r).suffix)):
        path = project / rel
        if path.suffix and not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text("")
        elif not path.suffix:
            path.mkdir(parents=True, exist_ok=True)
    env = {**installed.env, "PATH": f"{installed.python.parent}{os.pathsep}{installed.env.get('PATH', '')}"}
    dry = _sh([dvc, "repro", "--dry", "export"], project, env)
    assert "Running stage 'export'" in dry.stdout and "is empty" not in dry.stderr, dry.stderr


@pytest.mark.slow
def test_pip_install_then_init_then_run_in_an_empty_folder(installed: Installed, tmp_path: Path, wheelhouse: Path):
    site = installed.site

    def pipeline(*args: str, check: bool = True) -> subprocess.CompletedProcess:
        return installed.pipeline(*args, cwd=project, check=check)

    project = tmp_path / "empty"
    project.mkdir()
    assert "spatial-embeddings" in pipeline("--version").stdout
    pipeline("init")
    assert (project / "params.yaml").read_text() == (ROOT / "params.yaml").read_text()
    pipeline("run", "extract", "-P", SCENES, "-P", f"data.wheelhouse={wheelhouse}",
             "-P", f"data.cache_dir={tmp_path / 'cache'}")
    assert (project / "data" / "relations" / "relations.parquet").is_file()
    model_py = site / "kg" / "scenes" / "model.py"
    lock = (project / "pipeline.lock").read_text()
    assert "kg/scenes/model.py:" in lock and "null" not in lock.split("params:")[0]
    status = pipeline("status", "extract", "-P", SCENES, "-P", f"data.wheelhouse={wheelhouse}",
                      "-P", f"data.cache_dir={tmp_path / 'cache'}", check=False)
    assert status.returncode == 0, status.stdout
    model_py.write_text(model_py.read_text() + "\n# edited in site-packages\n")
    status = pipeline("status", "extract", "-P", SCENES, "-P", f"data.wheelhouse={wheelhouse}",
                      "-P", f"data.cache_dir={tmp_path / 'cache'}", check=False)
    assert status.returncode == 1 and "code kg/scenes/model.py changed" in status.stdout
    pipeline("dvc")
    assert "stages/" not in (project / "dvc.yaml").read_text()  # no deps on files this folder lacks
    # The adapters ship too: the commands the template registers run from the installed app package.
    assert (site / "app" / "cli" / "embeddings.py").is_file() and (site / "app" / "serve" / "app.py").is_file()
    assert "Usage: pipeline embeddings" in pipeline("embeddings", "--help").stdout
    assert "Usage: pipeline serve" in pipeline("serve", "--help").stdout
