"""No-op speed of the engine against DVC on the same 6-stage DAG, as whole processes.

Makes a throwaway project (pipeline.testing's toy project: 6 stages, file and folder
outputs, params), generates its dvc.yaml with `pipeline dvc`, `git init` + `dvc init`,
brings both tools up to date once (`pipeline run all`, then `dvc repro`), then times,
interleaved round by round so that both see the same machine load:

    pipeline run all   vs   dvc repro      (nothing stale)
    pipeline status    vs   dvc status

and prints the medians, the minima and the ratios. Every timed command is checked to
have been a no-op (exit status, "up to date"). Python bytecode caching is left on
(PYTHONDONTWRITEBYTECODE is removed from the environment, as on a user's machine);
one extra row shows `pipeline status` with it off, one the bare interpreter start.

    .venv/bin/python benchmarks/engine_noop.py [--runs 7]
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BIN = Path(sys.executable).parent
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.testing import write_toy_project  # noqa: E402


def _env(bytecode: bool = True) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("TOY_")}
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    env["DVC_NO_ANALYTICS"] = "1"
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    if not bytecode:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def _tool(name: str) -> str:
    path = shutil.which(name, path=str(BIN)) or shutil.which(name)
    if path is None:
        sys.exit(f"{name} not found next to {sys.executable} nor on PATH")
    return path


def _run(cmd: list[str], cwd: Path, env: dict[str, str], ok_codes=(0,)) -> tuple[float, str]:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if proc.returncode not in ok_codes:
        sys.exit(f"{' '.join(cmd)} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}")
    return seconds, proc.stdout + proc.stderr


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7, help="timed runs per command (median reported; >= 5)")
    args = parser.parse_args()
    pipeline, dvc, git = _tool("pipeline"), _tool("dvc"), _tool("git")
    env = _env()
    with tempfile.TemporaryDirectory(prefix="engine-noop-") as tmp:
        root = write_toy_project(Path(tmp) / "toy")
        _run([pipeline, "dvc"], root, env)
        _run([git, "init", "-q"], root, env)
        _run([dvc, "init", "-q"], root, env)
        _run([pipeline, "-q", "run", "all"], root, env)
        _run([dvc, "repro", "-q"], root, env)  # dvc.lock; reruns the stages through the engine
        # Let the just-written outputs age past the hash cache's racy window, then warm
        # both tools once (bytecode, stat caches) so every timed run is a steady no-op.
        time.sleep(2.1)
        _run([pipeline, "status"], root, env)
        _run([dvc, "status"], root, env)

        cases = {
            "pipeline run all": ([pipeline, "run", "all"], "fresh"),
            "dvc repro": ([dvc, "repro"], "up to date"),
            "pipeline status": ([pipeline, "status"], "everything is fresh"),
            "dvc status": ([dvc, "status"], "up to date"),
        }
        times: dict[str, list[float]] = {name: [] for name in cases}
        times["pipeline status (no .pyc)"] = []
        times["python -c pass (startup)"] = []
        for _ in range(max(args.runs, 5)):
            for name, (cmd, expect) in cases.items():
                seconds, out = _run(cmd, root, env)
                if expect not in out or "running " in out:
                    sys.exit(f"{name} was not a no-op:\n{out}")
                times[name].append(seconds)
            seconds, _ = _run([pipeline, "status"], root, _env(bytecode=False))
            times["pipeline status (no .pyc)"].append(seconds)
            seconds, _ = _run([sys.executable, "-c", "pass"], root, env)
            times["python -c pass (startup)"].append(seconds)

    med = {name: statistics.median(ts) for name, ts in times.items()}
    print(f"no-op on a 6-stage DAG, whole processes, {len(times['dvc status'])} runs each (same run, interleaved)")
    print(f"{'command':<28} {'median s':>9} {'min s':>7}")
    for name, ts in times.items():
        print(f"{name:<28} {med[name]:>9.3f} {min(ts):>7.3f}")
    print(f"dvc repro / pipeline run all : {med['dvc repro'] / med['pipeline run all']:.1f}x")
    print(f"dvc status / pipeline status : {med['dvc status'] / med['pipeline status']:.1f}x")


if __name__ == "__main__":
    main()
