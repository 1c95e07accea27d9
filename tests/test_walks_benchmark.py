"""benchmarks/walks.py without the PecanPy environment: ours is measured, and the
script says how to create the other one, instead of ending in a traceback."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_walks_benchmark_without_pecanpy_says_how_to_get_it(tmp_path: Path) -> None:
    missing = tmp_path / "no-venv" / "bin" / "python"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "walks.py"), "--pecanpy-python", str(missing), "--nodes", "500",
         "--edges", "5000", "--repeats", "1", "--workers", "1"],
        cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "python -m venv .bench-venvs/pecanpy && .bench-venvs/pecanpy/bin/pip install pecanpy" in proc.stderr
    results = json.loads(proc.stdout[:proc.stdout.rindex("}") + 1])
    assert str(missing) in results["pecanpy"]["error"] and results["ours_w1"]["kernel_s"] > 0
    node2vec = results["node2vec_ours_w1"]
    assert node2vec["kernel_s"] > 0 and results["node2vec_params"] == {"p": 0.5, "q": 2.0}
    assert 0 < node2vec["return_rate"] < 1
