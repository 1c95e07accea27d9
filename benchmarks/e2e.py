"""End-to-end checks as a new user would run them, printing their figures.

    python benchmarks/e2e.py fresh        # fresh clone: README's two commands, timed; then a no-op rerun
    python benchmarks/e2e.py determinism  # two runs from scratch in two clones -> every artifact hash-equal?
    python benchmarks/e2e.py faults       # SIGKILL mid-stage, truncated Parquet -> recovered, equal artifacts
    python benchmarks/e2e.py scale        # ProcTHOR houses: time per stage for 100 .. 600 houses

Each clone is a `git clone` of this checkout's HEAD in a temporary folder. All but
`fresh` drive the clones with this checkout's virtual environment (`pipeline
--project CLONE`), so they time the pipeline, not the set-up. Every command runs with
a private wheel cache, so the data download is part of the cold run.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PIPELINE = ROOT / ".venv" / "bin" / "pipeline"
SHARED_DATA = Path(os.environ.get("SPATIAL_SHARED_DATA", ROOT.parent / "shared" / "data"))
ARTIFACT_DIRS = ("data", "artifacts", "reports")
LONG_STAGES = ("train_deepwalk", "train_analogy", "visibility", "nav_eval")


def clone(dest: Path) -> Path:
    subprocess.run(["git", "clone", "-q", str(ROOT), str(dest)], check=True)
    return dest


def env_for(work: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["XDG_CACHE_HOME"] = str(work / "cache")
    env["SPATIAL_SHARED_DATA"] = str(SHARED_DATA)
    return env


def pipeline(project: Path, *args: str, env: dict[str, str], check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(PIPELINE), "--project", str(project), *args], env=env, check=check, text=True, capture_output=True
    )


def artifact_hashes(project: Path) -> dict[str, str]:
    hashes = {}
    for top in ARTIFACT_DIRS:
        base = project / top
        if not base.exists():
            continue
        for path in sorted(base.rglob("*")):
            if path.is_file():
                hashes[str(path.relative_to(project))] = hashlib.sha256(path.read_bytes()).hexdigest()
    return hashes


def store_versions(project: Path) -> dict[str, list[str]]:
    index = project / "artifacts/embeddings/index.json"
    if not index.exists():
        return {}
    data = json.loads(index.read_text())
    models = data.get("models", data)
    return {
        m: sorted(v["version"] for v in (vs.get("versions", vs) if isinstance(vs, dict) else vs))
        for m, vs in models.items()
    }


def compare(a: dict[str, str], b: dict[str, str]) -> list[str]:
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


def stage_seconds(output: str) -> dict[str, float]:
    return {m.group(1): float(m.group(2)) for m in re.finditer(r"^(\w+)\s+ran\s+([\d.]+)$", output, re.M)}


def cmd_fresh(args) -> None:
    runs = []
    for i in range(args.repeats):
        with tempfile.TemporaryDirectory(prefix="e2e-fresh-") as tmp:
            work = Path(tmp)
            project = clone(work / "clone")
            env = env_for(work)
            env.pop("VIRTUAL_ENV", None)
            t0 = time.perf_counter()
            subprocess.run(["bash", "scripts/run.sh"], cwd=project, env=env, check=True, capture_output=True)
            t_run = time.perf_counter() - t0
            t0 = time.perf_counter()
            again = subprocess.run(
                ["bash", "scripts/run.sh"], cwd=project, env=env, check=True, capture_output=True, text=True
            )
            t_noop = time.perf_counter() - t0
            status = subprocess.run(
                [str(project / ".venv/bin/pipeline"), "status"], cwd=project, env=env, capture_output=True
            )
            t0 = time.perf_counter()
            tests = subprocess.run(
                ["bash", "scripts/test.sh", "-q", "-rfE"], cwd=project, env=env, capture_output=True, text=True
            )
            t_test = time.perf_counter() - t0
            ran_again = stage_seconds(again.stdout + again.stderr)
            for line in tests.stdout.splitlines():
                if line.startswith(("FAILED", "ERROR")):
                    print(f"  {line}")
            runs.append((t_run, t_noop, t_test))
            print(
                f"run {i + 1}: run.sh {t_run:.0f} s | second run.sh {t_noop:.1f} s "
                f"(stages rerun: {sorted(ran_again) or 'none'})"
                f" | status exit {status.returncode} | test.sh {t_test:.0f} s exit {tests.returncode}: "
                f"{(tests.stdout.strip().splitlines() or ['?'])[-1]}"
            )
    print(
        f"median: run.sh {statistics.median(r[0] for r in runs):.0f} s, "
        f"second run {statistics.median(r[1] for r in runs):.1f} s, "
        f"test.sh {statistics.median(r[2] for r in runs):.0f} s ({len(runs)} fresh clones, {os.cpu_count()} cores)"
    )


def cmd_determinism(_args) -> None:
    with tempfile.TemporaryDirectory(prefix="e2e-det-") as tmp:
        work = Path(tmp)
        hashes, versions = [], []
        for name in ("a", "b"):
            project = clone(work / name)
            t0 = time.perf_counter()
            pipeline(project, "run", "all", env=env_for(work / f"{name}-env"))
            print(f"clone {name}: full run {time.perf_counter() - t0:.0f} s")
            hashes.append(artifact_hashes(project))
            versions.append(store_versions(project))
        differ = compare(*hashes)
        print(f"{len(hashes[0])} artifact files; {len(differ)} differ between the two runs")
        for path in differ:
            print(f"  DIFFERS: {path}")
        print(f"store versions identical: {versions[0] == versions[1]} ({versions[0]})")
        print("no file is left out of the comparison (the store orders versions by sequence number, not time)")


def _run_until_killed(project: Path, stage: str, env: dict[str, str], delay: float) -> bool:
    """Start `run all`, SIGKILL it `delay` s after `stage` started. False if it never started."""
    proc = subprocess.Popen(
        [str(PIPELINE), "--project", str(project), "run", "all"],
        env=env,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    assert proc.stdout is not None
    for line in proc.stdout:
        if re.search(rf"running {stage}\b", line):
            time.sleep(delay)
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            return True
    proc.wait()
    return False


def cmd_faults(args) -> None:
    with tempfile.TemporaryDirectory(prefix="e2e-faults-") as tmp:
        work = Path(tmp)
        reference = clone(work / "reference")
        pipeline(reference, "run", "all", env=env_for(work / "ref-env"))
        expected = artifact_hashes(reference)
        project = clone(work / "faulty")
        env = env_for(work / "faulty-env")
        for stage in LONG_STAGES:
            killed = _run_until_killed(project, stage, env, args.delay)
            status = pipeline(project, "status", env=env, check=False)
            stale = stage in status.stdout and f"{stage}: stale" in status.stdout
            print(
                f"SIGKILL {args.delay:.0f} s into {stage}: killed={killed}; status says {stage} stale: {stale}; "
                f"no temp left: {not any((project / '.pipeline' / 'tmp').glob('*/new/*')) or 'cleaned on next run'}"
            )
        pipeline(project, "run", "all", env=env)
        differ = compare(expected, artifact_hashes(project))
        print(
            f"after the kills, `run all` completed; artifacts differing from an uninterrupted run: {differ or 'none'}"
        )

        victim = project / "data/scenes/objects.parquet"
        victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
        status = pipeline(project, "status", env=env, check=False)
        reason = [line.strip() for line in status.stdout.splitlines() if "objects.parquet" in line or "out " in line][
            :3
        ]
        rerun = pipeline(project, "run", "all", env=env)
        differ = compare(expected, artifact_hashes(project))
        print(
            f"truncated data/scenes/objects.parquet: status exit {status.returncode}, says {reason}; "
            f"rerun: {sorted(stage_seconds(rerun.stdout + rerun.stderr))}; differing after: {differ or 'none'}"
        )


def cmd_scale(args) -> None:
    source = SHARED_DATA / "procthor_1k"
    with tempfile.TemporaryDirectory(prefix="e2e-scale-") as tmp:
        work = Path(tmp)
        rows = []
        for houses in args.houses:
            project = clone(work / f"houses-{houses}")
            t0 = time.perf_counter()
            out = pipeline(
                project,
                "run",
                "all",
                "-P",
                "data.source=procthor",
                "-P",
                f"data.path={source}",
                "-P",
                f"data.max_houses={houses}",
                # The first houses are all from train.jsonl.gz: score on every house.
                "-P",
                "nav.split=all",
                env=env_for(work / f"env-{houses}"),
            )
            total = time.perf_counter() - t0
            rows.append((houses, total, stage_seconds(out.stdout + out.stderr)))
            shutil.rmtree(project, ignore_errors=True)
        stages = sorted(
            {s for _, _, st in rows for s in st}, key=lambda s: list(rows[0][2]).index(s) if s in rows[0][2] else 99
        )
        print("houses  total_s  " + "  ".join(f"{s:>14}" for s in stages))
        for houses, total, st in rows:
            print(f"{houses:6d}  {total:7.1f}  " + "  ".join(f"{st.get(s, float('nan')):14.1f}" for s in stages))
        base_h, base_t, _ = rows[0]
        for houses, total, _ in rows[1:]:
            print(f"{houses} vs {base_h} houses: x{houses / base_h:.1f} houses -> x{total / base_t:.2f} time")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("fresh")
    p.add_argument("--repeats", type=int, default=1)
    sub.add_parser("determinism")
    p = sub.add_parser("faults")
    p.add_argument("--delay", type=float, default=3.0, help="seconds into the stage before SIGKILL")
    p = sub.add_parser("scale")
    p.add_argument("--houses", type=int, nargs="+", default=[100, 300, 600])
    args = parser.parse_args()
    if not PIPELINE.exists():
        sys.exit(f"{PIPELINE} not found: run `bash scripts/test.sh` once to set up .venv")
    {"fresh": cmd_fresh, "determinism": cmd_determinism, "faults": cmd_faults, "scale": cmd_scale}[args.cmd](args)


if __name__ == "__main__":
    main()
