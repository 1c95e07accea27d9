"""A copy of this checkout that can run the real `export` stage in seconds: its
trained models are the paper's released vectors renamed to AI2-THOR types (real
data), written where train_deepwalk / train_analogy put theirs, and the language
baseline is left out (loading GloVe takes a few seconds a run). Commands run as a
user runs them: ``python -m pipeline`` in a subprocess."""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml

from stages.trained import KGE_FOLDER
from tests.support.project import copy_checkout

ROOT = Path(__file__).resolve().parents[2]
STORE = Path("artifacts") / "embeddings"


def thor_rows(entities: list[str], vectors: np.ndarray, suffixes: tuple[str, ...] = ("o", "r")
              ) -> tuple[list[str], np.ndarray]:
    """The rows of a RoboCSE-named table whose names are AI2-THOR types, renamed to them."""
    from models.store.names import split_suffix, thor_name

    names: list[str] = []
    rows: list[int] = []
    for i, e in enumerate(entities):
        base, suffix = split_suffix(e)
        name = thor_name(base)
        if suffix in suffixes and name and name not in names:
            names.append(name)
            rows.append(i)
    return names, vectors[rows]


def write_trained(project: Path, shared_data: Path) -> None:
    """artifacts/models/{deepwalk,analogy,spatial}/vectors.parquet from the paper's vectors
    (its graph vectors stand in for deepwalk and spatial)."""
    from models.store.formats import read_spatialembeddings_graph, read_spatialembeddings_robocse
    from models.store.names import kind_of
    from models.vectors import EntityVectors, write_vectors

    folder = shared_data / "spatialembeddings"
    graph = read_spatialembeddings_graph(folder)
    for model, imp in (("deepwalk", graph), ("analogy", read_spatialembeddings_robocse(folder)), ("spatial", graph)):
        names, vecs = thor_rows(imp.entities, imp.vectors)
        if model == "analogy":
            names, vecs = names[:-5], vecs[:-5]
        out = project / "artifacts" / "models" / model
        out.mkdir(parents=True, exist_ok=True)
        write_vectors(out / "vectors.parquet", EntityVectors(
            names, [kind_of(e) for e in names], vecs,
            {"model": model, "params": {"dim": int(vecs.shape[1])}, "metrics": {"rows": len(names)}}))
    # train_kge's folder, empty as it leaves it for an empty kge.models list
    (project / KGE_FOLDER).mkdir(parents=True, exist_ok=True)


def make_store_project(dest: Path, shared_data: Path) -> Path:
    project = copy_checkout(dest)
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["export"]["language_baselines"] = []
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    write_trained(project, shared_data)
    return project


def pipeline(project: Path, *args: str, fault: str | None = None, cwd: Path | None = None,
             env: dict[str, str] | None = None, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """``python -m pipeline --project PROJECT ARGS`` (no --project when ``cwd`` is given)."""
    run_env = {k: v for k, v in os.environ.items() if k not in ("PIPELINE_FAULT", "SPATIAL_EMBEDDINGS_ROOT")}
    run_env.update(env or {})
    if fault:
        run_env["PIPELINE_FAULT"] = fault
    head = [sys.executable, "-m", "pipeline"] + ([] if cwd is not None else ["--project", str(project)])
    return subprocess.run([*head, *args], cwd=cwd or project, env=run_env, capture_output=True, text=True,
                          timeout=timeout)


def run_export(project: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    proc = pipeline(project, "run", "export", "--no-upstream", *extra)
    if proc.returncode != 0:
        raise AssertionError(f"run export exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}")
    return proc


def tree_hashes(folder: Path) -> dict[str, str]:
    """relative path -> sha256 of every file under ``folder``."""
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def own_reasons(project: Path, stage: str) -> list[str]:
    """Why `pipeline status` says ``stage`` is stale, leaving out its upstream (here the
    training stages never ran: their outputs were written by the test)."""
    import json

    proc = pipeline(project, "status", "--json", stage)
    return [r for r in json.loads(proc.stdout)[stage]["reasons"] if not r.startswith("upstream ")]
