"""Every Python block of the README's "Consuming the embeddings" section runs as written
(numpy, torch, pandas, polars and duckdb recipes included), each in its own process,
against a store the real export stage made (the paper's vectors as its trained models)."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.stage import StageContext
from stages.export import run as run_export
from stages.params_schema import default_params
from tests.support.store_project import ROOT, write_trained


def blocks() -> list[str]:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    section = readme.split("## Consuming the embeddings", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, re.S)


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> Path:
    project = tmp_path_factory.mktemp("recipes")
    write_trained(project, shared_data)
    run_export(StageContext(root=project, params={"export": default_params()["export"]}))
    return project / "artifacts" / "embeddings"


def test_the_section_has_the_api_example_and_the_five_recipes() -> None:
    found = blocks()
    assert len(found) == 6
    for library in ("numpy", "torch", "pandas", "polars", "duckdb"):
        assert any(f"import {library}" in code for code in found), library
    assert not re.search(r"@[0-9a-f]{4,16}\b|\"[0-9a-f]{8,16}\"", "\n".join(found))  # no version ids


@pytest.mark.parametrize("index", range(6))
@pytest.mark.slow
def test_each_block_runs(store: Path, tmp_path: Path, index: int) -> None:
    code = blocks()[index]
    env = dict(os.environ, SPATIAL_EMBEDDINGS_ROOT=str(store), PYTHONPATH=str(ROOT), PYTHONWARNINGS="error")
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, f"{code}\n{proc.stderr}"
    if "list_models()" in code:
        assert "deepwalk" in proc.stdout and "Neighbour(rank=1" in proc.stdout
    if "\"room\"" in code:
        assert "Kitchen" in proc.stdout
