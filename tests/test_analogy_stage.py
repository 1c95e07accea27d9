"""The train_analogy stage body and the `kge-eval` command, on a real KB laid out like data/kg/."""
from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from app.cli.kge_eval import kge_eval
from kg.openke import read_openke
from models.vectors import read_vectors
from pipeline.stage import StageContext
from stages.params_schema import default_params

ROOT = Path(__file__).resolve().parents[1]
FAST = {"dim": 16, "epochs": 4, "eval_every": 2, "negatives": 5, "batch_size": 256}


@pytest.fixture()
def kg_root(shared_data: Path, tmp_path: Path) -> Path:
    """tmp/data/kg/openke = THOR_U's files (mixed separators); nodes.parquet lists all but one entity."""
    src = shared_data / "robocse_thor_u"
    dst = tmp_path / "data" / "kg" / "openke"
    dst.mkdir(parents=True)
    for name in ("entity2id.txt", "relation2id.txt", "train2id.txt", "valid2id.txt", "test2id.txt"):
        shutil.copy(src / name, dst / name)
    ents = read_openke(dst).entities
    kinds = ["room" if e.endswith(".l") else "object" for e in ents]
    pq.write_table(
        pa.table({"entity": ents[1:], "kind": kinds[1:], "degree": pa.array([1] * (len(ents) - 1), pa.int64())}),
        tmp_path / "data" / "kg" / "nodes.parquet",
    )
    return tmp_path


def _params(**analogy: Any) -> dict[str, Any]:
    params: dict[str, Any] = default_params()
    params["analogy"] = {**params["analogy"], **FAST, **analogy}
    return params


@pytest.mark.slow
def test_stage_writes_vectors_and_metrics(kg_root: Path) -> None:
    from stages.train_analogy import run

    ctx = StageContext(root=kg_root, params=_params(), code_hash="train-analogy-code")
    run(ctx)
    out = kg_root / "artifacts" / "models" / "analogy"
    ev = read_vectors(out / "vectors.parquet")
    ents = read_openke(kg_root / "data" / "kg" / "openke").entities
    assert ev.entities == ents and ev.dim == 16
    assert ev.kinds[0] == "object"  # not in nodes.parquet
    assert [k for e, k in zip(ents, ev.kinds) if e.endswith(".l")] == ["room"] * sum(e.endswith(".l") for e in ents)
    assert np.isfinite(ev.vectors).all() and ev.vectors.std() > 0
    assert ev.metadata["model"] == "analogy" and ev.metadata["params"]["dim"] == 16
    assert ev.metadata["code_hash"] == "train-analogy-code"  # the engine's hash of the stage's code
    m = json.loads((out / "summary.json").read_text())
    for split in ("valid", "test"):
        assert 0 < m[split]["mrr"] <= 1 and m[split]["hits@1"] <= m[split]["hits@3"] <= m[split]["hits@10"] <= 1
        assert m[split]["per_relation"]
    assert m["ties"] == "mean" and m["filter_splits"] == ["train", "valid", "test"]
    first = (out / "vectors.parquet").read_bytes()
    run(ctx)
    assert (out / "vectors.parquet").read_bytes() == first  # deterministic, byte-identical


def test_stage_rejects_bad_params(kg_root: Path) -> None:
    from stages.train_analogy import run

    with pytest.raises(ValueError, match="unknown key"):
        run(StageContext(root=kg_root, params=_params(lrr=0.1)))


def test_kge_eval_prints_one_json_line(kg_root: Path) -> None:
    folder = kg_root / "data" / "kg" / "openke"
    args = ["--openke", str(folder), "--params", str(ROOT / "params.yaml")]
    for k, v in FAST.items():
        args += ["-P", f"analogy.{k}={v}"]
    res = CliRunner().invoke(kge_eval, args)
    assert res.exit_code == 0, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1
    out = json.loads(lines[0])
    for key in ("mrr", "hits@1", "hits@3", "hits@10", "seconds"):
        assert key in out
    assert 0 < out["mrr"] <= 1 and out["split"] == "test" and out["settings"]["dim"] == 16
    # A preset replaces the params section; -P still applies.
    res = CliRunner().invoke(kge_eval, ["--openke", str(folder), "--preset", "thor_u", "-P", "epochs=2", "-P", "dim=8"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output.strip().splitlines()[-1])
    assert out["settings"]["loss"] == "cross_entropy" and out["settings"]["dim"] == 8


def test_kge_eval_errors_are_clear(kg_root: Path) -> None:
    folder = kg_root / "data" / "kg" / "openke"
    res = CliRunner().invoke(kge_eval, ["--openke", str(folder), "-P", "dimm=3"])
    assert res.exit_code != 0 and "dimm" in res.output
    res = CliRunner().invoke(kge_eval, ["--openke", str(folder), "-P", "nonsense"])
    assert res.exit_code != 0 and "KEY=VALUE" in res.output
    text = (folder / "train2id.txt").read_text().splitlines()
    text[3] = "12,x,3"
    (folder / "train2id.txt").write_text("\n".join(text) + "\n")
    res = CliRunner().invoke(kge_eval, ["--openke", str(folder), "-P", "epochs=1"])
    assert res.exit_code != 0 and "train2id.txt:4" in res.output
    res = CliRunner().invoke(kge_eval, ["--openke", str(kg_root / "nowhere")])
    assert res.exit_code != 0 and "not a folder" in res.output
