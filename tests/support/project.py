"""A throwaway copy of this checkout to run the real `pipeline` on, in-process or as a
subprocess (what a clone holds: tracked and untracked-but-not-ignored files)."""
from __future__ import annotations

import contextlib
import io
import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
PIPELINE = Path(sys.executable).with_name("pipeline")


def copy_checkout(dest: Path) -> Path:
    """The tracked and untracked-but-not-ignored files of this checkout (what a clone
    holds), without pipeline.lock."""
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT, check=True, capture_output=True
    ).stdout.decode().split("\0")
    for rel in filter(None, files):
        src = ROOT / rel
        if src.is_file() or src.is_symlink():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel, follow_symlinks=False)  # a link stays a link, as in a clone
    (dest / "pipeline.lock").unlink(missing_ok=True)
    return dest


def set_params(project: Path, **sections: dict) -> None:
    """Update params.yaml sections key by key."""
    params = yaml.safe_load((project / "params.yaml").read_text())
    for name, values in sections.items():
        params[name].update(values)
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))


def run_subprocess(project: Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, XDG_CACHE_HOME=str(project.parent / f"{project.name}-cache"))
    return subprocess.run([str(PIPELINE), "--project", str(project), *args], env=env, text=True, capture_output=True)


def run_in_process(project: Path, *args: str) -> tuple[int, str]:
    """(exit status, stdout + stderr) of `pipeline --project PROJECT ARGS` run in this process."""
    from pipeline.cli_app import run_click

    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        try:
            code = run_click(["--project", str(project), "-q", *args])
        except SystemExit as e:  # the click commands exit with their status
            code = e.code if isinstance(e.code, int) else 1
    return code, out.getvalue()
