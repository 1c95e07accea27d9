"""The `visibility` and `nav_eval` stages on ProcTHOR houses: the local executor (2
threads for visibility, 2 processes for nav_eval) against the ray executor on a two-node
loopback Ray cluster (1 CPU a node), in one run.

    .venv/bin/python benchmarks/scale_ray.py                  # 600 houses, 3 repeats (~45 min on 2 cores)
    .venv/bin/python benchmarks/scale_ray.py --houses 100 --repeats 1
    .venv/bin/python benchmarks/scale_ray.py --stages nav_eval

The houses are read in place from ../shared/data/procthor_1k/ (`-P data.source=procthor
-P data.path=...`) into a copy of this checkout in a temporary folder; `acquire` runs
once (and the rest of nav_eval's upstream once, locally; nav_eval plays every house:
`-P nav.split=all`, the houses being training scenes), then `pipeline run STAGE --force`
alternates between the executors, each run a fresh process (so each Ray run starts its
workers and ships the tables anew).
The cluster is tests/support/ray_cluster.py's: two `ray start` nodes in a private
network namespace with only 127.0.0.1, ended through their PIDs.

Printed, per stage: per run the stage's seconds and, for Ray, the executor's own figures
(tasks, work inside the tasks, shared-input put and fetch); the medians; ray / local; the
per-task overhead of Ray ((wall x CPUs - work) / tasks, i.e. scheduling, transfers,
(de)serialising and the idle tail), and the same for tasks that do nothing (a pure
scheduling + transfer probe); the machine's load average around each run. Every
run's outputs must be byte-identical (checked).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from kg.files import write_json  # noqa: E402
from tests.support.ray_cluster import LoopbackCluster, namespaces_available  # noqa: E402

SHARED_DATA = Path(os.environ.get("SPATIAL_SHARED_DATA", ROOT.parent / "shared" / "data"))
#: each benchmarked stage: the work item function its Ray line names, the outputs compared
STAGES = {"visibility": ("cast_one", ("data/visibility/visibility.parquet", "data/visibility/metrics.json")),
          "nav_eval": ("evaluate_scene", ("artifacts/nav_eval/episodes.parquet", "artifacts/nav_eval/summary.json",
                                          "artifacts/nav_eval/task_episodes.parquet"))}


def stage_line(stage: str) -> re.Pattern[str]:
    return re.compile(rf"^{stage}\s+ran\s+([\d.]+)", re.M)


def ray_line(fn: str) -> re.Pattern[str]:
    return re.compile(rf"ray: (\d+) tasks of {fn} in ([\d.]+) s on ([\d.]+) CPUs \(work ([\d.]+) s, shared inputs "
                      r"put ([\d.]+) s, fetched ([\d.]+) s\); overhead ([\d.]+) ms/task")

PROBE = """
import json, sys, time
from pathlib import Path
import pandas as pd
from nav_eval.sight.table import scene_tables
from pipeline.ray_executor import RayExecutor
from tests.support.mapped import noop
scenes = Path(sys.argv[2])
objects = pd.read_parquet(scenes / "objects.parquet")
reachable = pd.read_parquet(scenes / "reachable.parquet")
names = sorted(set(reachable["scene"]))
tables = scene_tables(objects, reachable, names)
ex = RayExecutor(sys.argv[1], Path(sys.argv[3]))
out = []
for _ in range(3):
    t0 = time.perf_counter()
    assert ex.map(noop, names, {"tables": tables}, 1, None) == names
    s = ex.last_map
    out.append({"wall_s": time.perf_counter() - t0, "tasks": s.tasks, "cpus": s.cpus, "put_s": s.put_s,
                "fetch_s": s.fetch_s, "overhead_ms": s.overhead_ms_per_task})
ex.close()
print(json.dumps(out))
"""


def copy_checkout(dest: Path) -> Path:
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT, check=True,
                           capture_output=True).stdout.decode().split("\0")
    for rel in filter(None, files):
        if (ROOT / rel).is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, dest / rel)
    (dest / "pipeline.lock").unlink(missing_ok=True)
    return dest


def output_hash(project: Path, stage: str) -> str:
    h = hashlib.sha256()
    for rel in STAGES[stage][1]:
        h.update((project / rel).read_bytes())
    return h.hexdigest()


def load() -> float:
    return os.getloadavg()[0]


def summarise(stage: str, rows: list[dict], houses: int) -> dict:
    med = statistics.median
    local = [r["stage_s"] for r in rows if r["executor"] == "local"]
    ray = [r for r in rows if r["executor"] == "ray"]
    return {
        "stage": stage, "local_stage_s": med(local), "ray_stage_s": med([r["stage_s"] for r in ray]),
        "ratio_ray_over_local": med([r["stage_s"] for r in ray]) / med(local),
        "ray_tasks": ray[0]["tasks"],
        "ray_map_s": med([r["map_s"] for r in ray]), "ray_work_s": med([r["work_s"] for r in ray]),
        "ray_overhead_ms_per_task": med([r["overhead_ms"] for r in ray]),
        "ray_put_s": med([r["put_s"] for r in ray]), "ray_fetch_s": med([r["fetch_s"] for r in ray]),
        "work_s_per_house": med([r["work_s"] for r in ray]) / houses,
        "outputs_identical": len({r["hash"] for r in rows}) == 1,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--houses", type=int, default=600, help="the first N ProcTHOR houses (default 600)")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each executor (default 3)")
    ap.add_argument("--stages", default="visibility,nav_eval", help="comma-separated, of " + ", ".join(STAGES))
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args()
    stages = [s for s in args.stages.split(",") if s]
    unknown = sorted(set(stages) - set(STAGES))
    if unknown:
        sys.exit(f"--stages: unknown {unknown}; known: {sorted(STAGES)}")
    why = namespaces_available()
    if why:
        sys.exit(f"the loopback cluster needs a network namespace: {why}")
    source = SHARED_DATA / "procthor_1k"
    with tempfile.TemporaryDirectory(prefix="scale-ray-") as tmp:
        work = Path(tmp)
        project = copy_checkout(work / "project")
        base = [sys.executable, "-m", "pipeline", "--project", str(project)]
        params = ["-P", "data.source=procthor", "-P", f"data.path={source}", "-P", f"data.max_houses={args.houses}",
                  "-P", f"data.wheelhouse={SHARED_DATA / 'wheels'}", "-P", "nav.split=all",
                  "--workers", "2"]
        env = dict(os.environ, XDG_CACHE_HOME=str(work / "cache"))
        setup = "nav_eval" if "nav_eval" in stages else "acquire"
        subprocess.run([*base, "run", setup, *params], env=env, check=True, capture_output=True, text=True)
        rows: dict[str, list[dict]] = {stage: [] for stage in stages}
        with LoopbackCluster(work / "cluster", nodes=2, cpus=1, object_store_mb=500) as cluster:
            ray_env = cluster.environ(env)
            for stage in stages:
                fn = STAGES[stage][0]
                for rep in range(args.repeats):
                    for executor in ("local", "ray"):
                        extra = ["--executor", "ray", "--address", cluster.address] if executor == "ray" else []
                        argv = [*base, "run", stage, "--force", *params, *extra]
                        before = load()
                        t0 = time.perf_counter()
                        proc = subprocess.run(cluster.command(argv) if executor == "ray" else argv,
                                              env=ray_env if executor == "ray" else env, capture_output=True,
                                              text=True)
                        wall = time.perf_counter() - t0
                        out = proc.stdout + proc.stderr
                        if proc.returncode != 0:
                            sys.exit(f"{stage} {executor} run failed:\n{out[-4000:]}")
                        ran = stage_line(stage).search(out)
                        assert ran is not None, out[-2000:]
                        row: dict = {"stage": stage, "repeat": rep, "executor": executor,
                                     "stage_s": float(ran.group(1)), "process_s": wall, "load_before": before,
                                     "load_after": load(), "hash": output_hash(project, stage)}
                        m = ray_line(fn).search(out)
                        if m:
                            row.update(tasks=int(m.group(1)), map_s=float(m.group(2)), cpus=float(m.group(3)),
                                       work_s=float(m.group(4)), put_s=float(m.group(5)), fetch_s=float(m.group(6)),
                                       overhead_ms=float(m.group(7)))
                        elif executor == "ray":
                            sys.exit(f"{stage} on ray printed no executor line:\n{out[-2000:]}")
                        rows[stage].append(row)
                        print(json.dumps(row), flush=True)
            probe = subprocess.run(cluster.command([sys.executable, "-c", PROBE, cluster.address,
                                                    str(project / "data" / "scenes"), str(ROOT)]),
                                   env=ray_env, capture_output=True, text=True, cwd=ROOT)
            if probe.returncode != 0:
                sys.exit(f"probe failed:\n{probe.stderr[-4000:]}")
            noop = json.loads(probe.stdout.strip().splitlines()[-1])
    med = statistics.median
    loads = [r[k] for rs in rows.values() for r in rs for k in ("load_before", "load_after")]
    summary = {
        "houses": args.houses, "repeats": args.repeats, "cpus": os.cpu_count(),
        "stages": {stage: summarise(stage, rs, args.houses) for stage, rs in rows.items()},
        "noop_overhead_ms_per_task_cold": noop[0]["overhead_ms"],
        "noop_overhead_ms_per_task_warm": med([p["overhead_ms"] for p in noop[1:]]),
        "noop_put_s": med([p["put_s"] for p in noop]),
        "load_median": med(loads), "load_max": max(loads),
    }
    print()
    print(f"{args.houses} ProcTHOR houses, {args.repeats} runs of each executor, medians "
          f"(machine: {os.cpu_count()} cores, load average median {summary['load_median']:.2f}, "
          f"max {summary['load_max']:.2f})")
    local_kind = {"visibility": "2 threads", "nav_eval": "2 processes"}
    for stage, st in summary["stages"].items():
        print(f"{stage} ({st['ray_tasks']} tasks)")
        print(f"  local, {local_kind[stage]:<14}   {st['local_stage_s']:8.1f} s")
        print(f"  ray, 2 nodes x 1 CPU      {st['ray_stage_s']:8.1f} s   ray / local = "
              f"{st['ratio_ray_over_local']:.3f}")
        print(f"  ray map {st['ray_map_s']:.1f} s, work in the tasks {st['ray_work_s']:.1f} s "
              f"({1000 * st['work_s_per_house']:.0f} ms a house), put {st['ray_put_s']:.2f} s, "
              f"fetch {st['ray_fetch_s']:.2f} s, per-task overhead {st['ray_overhead_ms_per_task']:.1f} ms")
        print(f"  outputs byte-identical across all runs: {st['outputs_identical']}")
    print(f"no-op tasks (scheduling + transfer probe): {summary['noop_overhead_ms_per_task_cold']:.1f} ms cold, "
          f"{summary['noop_overhead_ms_per_task_warm']:.1f} ms warm per task")
    if args.json:
        write_json({"summary": summary, "runs": rows, "noop": noop}, args.json, indent=2)
    if not all(st["outputs_identical"] for st in summary["stages"].values()):
        sys.exit("the executors' outputs differ")


if __name__ == "__main__":
    main()
