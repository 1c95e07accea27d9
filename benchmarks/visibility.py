"""Benchmark of the `visibility` stage: cold stage time and views/s for every view
of the 120 iTHOR scenes (14,642 cells x 4), at the render size params.yaml sets,
with the fast caster's agreement with the exact 300x300 reference.

    .venv/bin/python benchmarks/visibility.py                  # all of it
    .venv/bin/python benchmarks/visibility.py --agreement-views 200 --sizes 300,150,100
    .venv/bin/python benchmarks/visibility.py --scenes-dir data/scenes --skip-stage
    .venv/bin/python benchmarks/visibility.py --rss --scenes-dir data/scenes --rss-houses 100,300

``--rss``: the driver's peak RSS of the stage, streamed (the stage as it is: each
scene's rows written into the Parquet file as they arrive) against gathered (the
peer, measured in the same run: every scene's table held, concatenated,
written at once, and the summary computed from the whole table as pandas), on the
120 iTHOR scenes and on the first N ProcTHOR houses of ../shared/data/procthor_1k;
each run a fresh process on 2 threads, the numba cache warmed first; the two forms'
tables and summaries must be equal (checked).

"Cold" = a fresh process, an empty output folder and an empty numba cache (the
kernel's compile time is included). The scene tables are made by the real
`acquire` stage offline from the shared wheelhouse unless --scenes-dir is given.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

STAGE_SCRIPT = """
import json, sys, time, yaml
from pathlib import Path
t0 = time.perf_counter()
from pipeline.stage import StageContext
from stages.visibility import run
root = Path(sys.argv[1]); params = yaml.safe_load(open(sys.argv[2]))
run(StageContext(root=root, params=params, workers=int(sys.argv[3])))
print(json.dumps({"process_seconds": time.perf_counter() - t0}))
"""


def acquire(root: Path, wheelhouse: Path) -> Path:
    from pipeline.stage import StageContext
    from stages.acquire import run

    params = {"data": {"source": "ithor", "path": None, "wheelhouse": str(wheelhouse),
                       "cache_dir": str(root / "wheel-cache"), "max_houses": None}}
    run(StageContext(root=root, params=params))
    return root / "data" / "scenes"


def cold_stage(scenes_dir: Path, workers: int, root: Path) -> dict:
    """Run the stage cold in a fresh process under ``root`` (its outputs stay there)."""
    if True:
        (root / "data").mkdir()
        (root / "data" / "scenes").symlink_to(scenes_dir.resolve())
        env = dict(os.environ, NUMBA_CACHE_DIR=str(root / "numba-cache"))
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", STAGE_SCRIPT, str(root), str(ROOT / "params.yaml"),
                               str(workers)], env=env, cwd=ROOT, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode:
            raise RuntimeError(proc.stderr[-3000:])
        metrics = json.loads((root / "data" / "visibility" / "summary.json").read_text())
        size = (root / "data" / "visibility" / "visibility.parquet").stat().st_size
    keep = ("scenes", "views", "rows", "seconds", "views_per_s", "render_size", "workers", "overflow_pixels",
            "never_seen_count", "never_seen_reasons")
    out = {k: metrics[k] for k in keep if k in metrics}
    # Whole cold process (start-up, numba compile, casting, writing): the stage's metrics
    # file holds no timings, so that it is byte-identical across runs.
    out.update(cold_wall_seconds=round(wall, 1), views_per_s=round(metrics["views"] / wall, 1),
               ms_per_view=round(1000 * wall / metrics["views"], 3),
               parquet_bytes=size,
               per_room_type={r: {k: v for k, v in d.items() if k != "types_never_above_threshold"}
                              for r, d in metrics["per_room_type"].items()},
               types_never_above_threshold={r: d["types_never_above_threshold"]
                                            for r, d in metrics["per_room_type"].items()})
    return out


RSS_SCRIPT = """
import json, resource, sys, time, yaml
from pathlib import Path
from pipeline.stage import StageContext
root, mode, limit = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
params = yaml.safe_load(open(sys.argv[4]))
import pandas as pd
names = sorted(set(pd.read_parquet(root / "data/scenes/reachable.parquet", columns=["scene"])["scene"]))
params["sight"]["scenes"] = names[:limit]
def peak_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
t0 = time.perf_counter()
ctx = StageContext(root=root, params=params, workers=int(sys.argv[5]))
if mode == "stream":
    from stages.visibility import run
    run(ctx)
else:
    sys.path.insert(0, sys.argv[6])
    from visibility import gathered_stage
    gathered_stage(ctx)
print(json.dumps({"mode": mode, "scenes": len(params["sight"]["scenes"]), "peak_rss_mb": round(peak_mb(), 1),
                  "seconds": round(time.perf_counter() - t0, 1)}))
"""


def gathered_stage(ctx) -> None:
    """The gathered peer of the stage for ``--rss``: every scene's table gathered
    through ``ctx.map``, concatenated and written at once, the summary from the whole
    table as pandas."""
    import pandas as pd
    import pyarrow.parquet as pq

    from kg.files import write_json
    from kg.params import from_section
    from nav_eval.sight.config import SightConfig
    from nav_eval.sight.table import visibility_summary, visibility_table

    scenes_dir = ctx.dep("data/scenes")
    scenes = pd.read_parquet(scenes_dir / "scenes.parquet")
    objects = pd.read_parquet(scenes_dir / "objects.parquet")
    reachable = pd.read_parquet(scenes_dir / "reachable.parquet")
    sight = ctx.param("sight")
    params = from_section(SightConfig, sight, "sight").params()
    table, facts = visibility_table(objects, reachable, params, scenes=sight["scenes"], mapper=ctx.map)
    out = ctx.out("data/visibility/")
    pq.write_table(table, out / "visibility.parquet", compression="zstd")
    summary = visibility_summary(table.to_pandas(), objects, scenes, float(sight["summary_threshold"]),
                                 rendered=facts["scenes"], never_seen_rows=facts["never_seen"])
    write_json({"rows": table.num_rows, "overflow_pixels": facts["overflow_pixels"], **summary},
               out / "summary.json")


def rss_run(scenes_dir: Path, mode: str, limit: int, workers: int, root: Path, numba_cache: Path) -> dict:
    """One fresh process running the stage (``mode``: stream or gather) on the first
    ``limit`` scenes of ``scenes_dir``; its peak RSS, seconds, rows and outputs."""
    root.mkdir(parents=True)
    (root / "data").mkdir()
    (root / "data" / "scenes").symlink_to(scenes_dir.resolve())
    env = dict(os.environ, NUMBA_CACHE_DIR=str(numba_cache), PYTHONPATH=str(ROOT))
    load_before = os.getloadavg()[0]
    proc = subprocess.run([sys.executable, "-c", RSS_SCRIPT, str(root), mode, str(limit), str(ROOT / "params.yaml"),
                           str(workers), str(Path(__file__).resolve().parent)],
                          env=env, cwd=ROOT, capture_output=True, text=True)
    if proc.returncode:
        raise RuntimeError(proc.stderr[-3000:])
    row = json.loads(proc.stdout.strip().splitlines()[-1])
    summary = json.loads((root / "data" / "visibility" / "summary.json").read_text())
    row.update(rows=summary["rows"], load_avg=round((load_before + os.getloadavg()[0]) / 2, 2))
    return row


def rss_compare(sets: list[tuple[str, Path, int]], workers: int, tmp: Path) -> list[dict]:
    """Peak RSS of the stage streamed and gathered on each (label, scenes dir, scenes)."""
    import pyarrow.parquet as pq

    numba_cache = tmp / "numba-cache"
    first = sets[0]
    rss_run(first[1], "stream", 1, workers, tmp / "warm", numba_cache)  # compile the kernel once
    out = []
    for label, scenes_dir, limit in sets:
        runs = {mode: rss_run(scenes_dir, mode, limit, workers, tmp / f"{label}-{limit}-{mode}", numba_cache)
                for mode in ("gather", "stream")}
        vis = {m: tmp / f"{label}-{limit}-{m}" / "data" / "visibility" for m in runs}
        summaries = {m: json.loads((vis[m] / "summary.json").read_text()) for m in runs}
        same_table = pq.read_table(vis["stream"] / "visibility.parquet").equals(
            pq.read_table(vis["gather"] / "visibility.parquet"))
        same_summary = all(summaries["stream"][k] == v for k, v in summaries["gather"].items())
        row = {"set": label, "scenes": runs["stream"]["scenes"], "rows": runs["stream"]["rows"],
               "gather_peak_rss_mb": runs["gather"]["peak_rss_mb"],
               "stream_peak_rss_mb": runs["stream"]["peak_rss_mb"],
               "gather_s": runs["gather"]["seconds"], "stream_s": runs["stream"]["seconds"],
               "load_avg": [runs["gather"]["load_avg"], runs["stream"]["load_avg"]],
               "table_equal": same_table, "summary_equal": same_summary}
        print(json.dumps(row), flush=True)
        out.append(row)
    return out


def procthor_scenes(root: Path, houses: int, wheelhouse: Path) -> Path:
    """data/scenes/ of the first ``houses`` ProcTHOR houses (the real `acquire` stage)."""
    from pipeline.stage import StageContext
    from stages.acquire import run

    params = {"data": {"source": "procthor", "path": str(ROOT.parent / "shared" / "data" / "procthor_1k"),
                       "wheelhouse": str(wheelhouse), "cache_dir": str(root / "wheel-cache"), "max_houses": houses}}
    run(StageContext(root=root, params=params))
    return root / "data" / "scenes"


def from_start_cells(scenes, objects, reachable, table) -> dict:
    """Per room type: query-list objects visible (> nav.visible_area_threshold) in the
    scan of at least one episode start cell (nav_eval's episodes: params.yaml's seed
    and nav.starts_per_pair, all 30 scenes per room type)."""
    import yaml

    from kg.vocabulary import query_types
    from nav_eval.core.env import build_scene_envs
    from nav_eval.evaluation.episodes import make_episodes

    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    query = query_types()
    thr = float(params["nav"]["visible_area_threshold"])
    envs = build_scene_envs(scenes, objects, reachable, table, query, thr)
    episodes = make_episodes(envs, query, int(params["nav"]["starts_per_pair"]), int(params["seed"]))
    starts: dict[str, set[int]] = {}
    for e in episodes:
        starts.setdefault(e.scene, set()).add(int(e.start))
    out: dict = {"threshold": thr, "episodes": len(episodes)}
    for env in envs:
        cells = sorted(starts.get(env.scene, ()))
        row = out.setdefault(env.room_type, {"start_cells": 0, "query_objects": 0, "visible_from_a_start": 0})
        row["start_cells"] += len(cells)
        row["query_objects"] += len(env.objects.ids)
        if cells:
            row["visible_from_a_start"] += int((env.area[cells] > thr).any(axis=0).sum())
    return out


def scan_figure(objects, reachable, cam, scene: str, cell: int, path: Path, threshold: float = 0.01) -> None:
    """The 4 views of one cell: nearest box per pixel (exact cast), and the visible-pixel
    bbox of every query object above the threshold (fast caster)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from kg.vocabulary import query_types
    from nav_eval.sight.boxes import boxes_from_frame
    from nav_eval.sight.raycast import candidate_mask, cast_scene, nearest_box_buffer, scene_eyes

    g = objects[objects["scene"] == scene].sort_values("object_id", kind="stable").reset_index(drop=True)
    boxes = boxes_from_frame(g)
    xz = reachable[reachable["scene"] == scene][["x", "z"]].to_numpy()[cell:cell + 1]
    eye = scene_eyes(boxes, xz, cam)[0]
    sight = cast_scene(boxes, xz, cam, candidate_mask(boxes, query_types()))
    area = sight.area_fraction()[0]
    fig, axs = plt.subplots(1, cam.views, figsize=(4 * cam.views, 4.4))
    palette = np.random.default_rng(0).uniform(0.25, 1.0, (len(boxes) + 1, 3))
    palette[-1] = 0.0
    for v, ax in enumerate(np.atleast_1d(axs)):
        buf = nearest_box_buffer(boxes, eye, cam.yaws[v], cam)
        ax.imshow(palette[buf])
        for b in np.flatnonzero(area[v] > threshold):
            r0, r1, c0, c1 = sight.bbox[0, v, b]
            ax.add_patch(plt.Rectangle((c0 - 0.5, r0 - 0.5), c1 - c0 + 1, r1 - r0 + 1, fill=False, lw=1.2,
                                       ec="red"))
            ax.text(c0, r0 - 2, f"{boxes.object_type[b]} {area[v, b]:.3f}", fontsize=6, color="red")
        ax.set_title(f"yaw {cam.yaws[v]:.0f}")
        ax.axis("off")
    fig.suptitle(f"{scene} cell {cell}: nearest box per pixel; red = query objects with visible-bbox "
                 f"area > {threshold}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes-dir", type=Path, help="an acquired data/scenes/ folder (default: acquire now)")
    ap.add_argument("--wheelhouse", type=Path, default=ROOT.parent / "shared" / "data" / "wheels")
    ap.add_argument("--agreement-views", type=int, default=200)
    ap.add_argument("--sizes", default=None, help="render sizes for the agreement (default: params.yaml's)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--workers", type=int, default=None, help="the stage's worker threads (default 2)")
    ap.add_argument("--speed-scenes", type=int, default=12,
                    help="casting speed per render size on this many scenes (one thread)")
    ap.add_argument("--skip-stage", action="store_true")
    ap.add_argument("--out", type=Path, help="write the JSON result here too")
    ap.add_argument("--figure", type=Path, help="write a PNG of one cell's 4-view scan here")
    ap.add_argument("--figure-view", default="FloorPlan201:40", help="scene:cell of the figure")
    ap.add_argument("--rss", action="store_true", help="only the peak-RSS comparison, streamed vs gathered")
    ap.add_argument("--rss-houses", default="100,300", help="ProcTHOR house counts of --rss (default 100,300)")
    ap.add_argument("--rss-ithor", type=int, default=120, help="iTHOR scenes of --rss (default all 120)")
    args = ap.parse_args()
    if args.rss:
        with tempfile.TemporaryDirectory(prefix="visibility-rss-") as tmp:
            ithor = args.scenes_dir or acquire(Path(tmp) / "ithor", args.wheelhouse)
            houses = [int(h) for h in args.rss_houses.split(",") if h]
            procthor = procthor_scenes(Path(tmp) / "procthor", max(houses), args.wheelhouse) if houses else None
            sets = [("ithor", ithor, args.rss_ithor)] + [("procthor", procthor, h) for h in houses if procthor]
            rows = rss_compare(sets, args.workers or 2, Path(tmp))
        print(f"\nvisibility driver peak RSS (MB), one fresh process per run on {args.workers or 2} threads, "
              f"{os.cpu_count()} cores shared with other work (load average per run beside it):")
        print(f"{'scenes':>16} {'rows':>10} {'gathered':>9} {'streamed':>9} {'s gathered':>11} "
              f"{'s streamed':>11}  load")
        for r in rows:
            print(f"{r['set']:>8} {r['scenes']:>7} {r['rows']:>10} {r['gather_peak_rss_mb']:>9.0f} "
                  f"{r['stream_peak_rss_mb']:>9.0f} {r['gather_s']:>11.1f} {r['stream_s']:>11.1f}  {r['load_avg']}")
        if args.out:
            from kg.files import write_json

            write_json(rows, args.out, indent=2)
        if not all(r["table_equal"] and r["summary_equal"] for r in rows):
            sys.exit("streamed and gathered outputs differ")
        return

    import pandas as pd
    import yaml

    from kg.params import from_section
    from nav_eval.sight.agreement import agreement, sample_views
    from nav_eval.sight.config import SightConfig
    from nav_eval.sight.table import visibility_table

    sight = yaml.safe_load((ROOT / "params.yaml").read_text())["sight"]
    with tempfile.TemporaryDirectory() as tmp:
        scenes_dir = args.scenes_dir or acquire(Path(tmp), args.wheelhouse)
        result: dict = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                                    "load_avg_start": os.getloadavg()}}
        objects = pd.read_parquet(scenes_dir / "objects.parquet")
        reachable = pd.read_parquet(scenes_dir / "reachable.parquet")
        scenes = pd.read_parquet(scenes_dir / "scenes.parquet")
        if not args.skip_stage:
            stage_root = Path(tmp) / "stage"
            stage_root.mkdir()
            result["stage"] = cold_stage(scenes_dir, args.workers or 2, stage_root)
            table = pd.read_parquet(stage_root / "data" / "visibility" / "visibility.parquet")
            result["from_start_cells"] = from_start_cells(scenes, objects, reachable, table)
    config = from_section(SightConfig, sight, "sight")
    cam = config.camera()
    views = sample_views(reachable, args.agreement_views, seed=args.seed, views_per_cell=cam.views)
    sizes = [int(s) for s in args.sizes.split(",")] if args.sizes else [int(sight["render_size"])]
    names = sorted(reachable["scene"].unique())
    speed_scenes = names[:: max(1, len(names) // max(1, args.speed_scenes))][: args.speed_scenes]
    n_speed_views = int(reachable["scene"].isin(speed_scenes).sum()) * cam.views
    result["agreement"] = []
    for size in sizes:
        params = dataclasses.replace(config.params(), render_size=size)
        visibility_table(objects, reachable, params, scenes=speed_scenes[:1])  # compile / load the kernel
        t0 = time.perf_counter()
        visibility_table(objects, reachable, params, scenes=speed_scenes, workers=1)
        cast_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        agr = agreement(objects, reachable, params, views)
        result["agreement"].append({**agr.summary(), "seconds": round(time.perf_counter() - t0, 1),
                                    "speed_scenes": len(speed_scenes), "speed_views": n_speed_views,
                                    "views_per_s_one_thread": round(n_speed_views / cast_s, 1)})
    if args.figure:
        scene, cell = args.figure_view.split(":")
        scan_figure(objects, reachable, cam, scene, int(cell), args.figure)
    result["machine"]["load_avg_end"] = os.getloadavg()
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
