"""The project as an installed tool: `pip install .` (not editable) into a fresh venv,
`pipeline init` in an empty folder, then the pipeline runs there with code hashes
taken from the installed modules."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

from stages.template import TOOL_PIPELINE, project_files

ROOT = Path(__file__).resolve().parents[1]
SCENES = "data.scenes=[FloorPlan1, FloorPlan26]"


def test_the_template_matches_the_repository():
    assert project_files()["params.yaml"] == (ROOT / "params.yaml").read_text()
    ours = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pipeline"]
    assert tomllib.loads(TOOL_PIPELINE)["tool"]["pipeline"] == ours


def _sh(args: list[str], cwd: Path, env: dict[str, str] | None = None,
        check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    if check and proc.returncode != 0:
        raise AssertionError(f"{' '.join(args)} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}")
    return proc


@pytest.mark.slow
def test_pip_install_then_init_then_run_in_an_empty_folder(tmp_path: Path, wheelhouse: Path):
    # Build the wheel from a copy (a build leaves build/ and *.egg-info in its source).
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".git", ".venv", ".bench-venvs", "data", "artifacts", "reports", ".pipeline", "build", "*.egg-info",
        "__pycache__", "pipeline.lock"))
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
    python = venv / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}

    def pipeline(*args: str, check: bool = True) -> subprocess.CompletedProcess:
        return _sh([str(python), "-m", "pipeline", *args], project, env, check)

    project = tmp_path / "empty"
    project.mkdir()
    assert "spatial-embeddings" in pipeline("--version").stdout
    pipeline("init")
    assert (project / "params.yaml").read_text() == (ROOT / "params.yaml").read_text()
    pipeline("run", "extract", "-P", SCENES, "-P", f"data.wheelhouse={wheelhouse}",
             "-P", f"data.cache_dir={tmp_path / 'cache'}")
    assert (project / "data" / "relations" / "relations.parquet").is_file()
    installed = site / "kg" / "scenes" / "model.py"
    lock = (project / "pipeline.lock").read_text()
    assert "kg/scenes/model.py:" in lock and "null" not in lock.split("params:")[0]
    status = pipeline("status", "extract", "-P", SCENES, "-P", f"data.wheelhouse={wheelhouse}",
                      "-P", f"data.cache_dir={tmp_path / 'cache'}", check=False)
    assert status.returncode == 0, status.stdout
    installed.write_text(installed.read_text() + "\n# edited in site-packages\n")
    status = pipeline("status", "extract", "-P", SCENES, "-P", f"data.wheelhouse={wheelhouse}",
                      "-P", f"data.cache_dir={tmp_path / 'cache'}", check=False)
    assert status.returncode == 1 and "code kg/scenes/model.py changed" in status.stdout
    pipeline("dvc")
    assert "stages/" not in (project / "dvc.yaml").read_text()  # no deps on files this folder lacks
    # The adapters ship too: the commands the template registers run from the installed app package.
    assert (site / "app" / "cli" / "embeddings.py").is_file() and (site / "app" / "serve" / "app.py").is_file()
    assert "Usage: pipeline embeddings" in pipeline("embeddings", "--help").stdout
    assert "Usage: pipeline serve" in pipeline("serve", "--help").stdout
