"""How good are derived reachable cells (``data.reachable=derive``)?

    .venv/bin/python benchmarks/reachable.py [--no-nav] [--wheelhouse ../shared/data/wheels]

1. Cells: ``kg.sources.derived_cells`` on the object metadata of the 120 iTHOR scenes
   (procthor wheel) and of the 60 AI2-THOR 5.0 dumps (../shared/data/ai2thor5_dumps),
   against the ALFRED layouts of the same FloorPlans (alfworld wheel): precision,
   recall and IoU of the cell sets per room type (cells pooled over the scenes; the
   mean of the per-scene IoU beside it).
2. Navigation (unless ``--no-nav``): the default pipeline (iTHOR source, nav.split
   unseen) in a throwaway copy of this checkout, once with the layouts' cells and
   once with ``data.reachable=derive_all``; SR and SPL per agent and protocol. The
   stages up to visibility run through the engine; nav_eval runs through its stage
   function (the engine's strict ``ctx.dep`` refuses its store read until the store
   is a declared output). Several minutes on 2 cores.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SHARED = Path(os.environ.get("SPATIAL_SHARED_DATA", ROOT.parent / "shared" / "data"))


def _keys(cells: np.ndarray) -> set[tuple[int, int]]:
    return {(round(x * 4), round(z * 4)) for x, z in np.asarray(cells).reshape(-1, 2)}


def cell_scores(pairs: Sequence[tuple[str, np.ndarray, np.ndarray]]) -> dict[str, dict[str, float]]:
    """room -> precision, recall, IoU (pooled), mean per-scene IoU, scenes; from
    (room, derived, layout) triples."""
    pooled: dict[str, list[int]] = defaultdict(lambda: [0, 0, 0])
    per_scene: dict[str, list[float]] = defaultdict(list)
    for room, derived, layout in pairs:
        a, b = _keys(derived), _keys(layout)
        tp = len(a & b)
        for k, v in enumerate((tp, len(a), len(b))):
            pooled[room][k] += v
            pooled["all"][k] += v
        iou = tp / max(len(a | b), 1)
        per_scene[room].append(iou)
        per_scene["all"].append(iou)
    out = {}
    for room, (tp, n_pred, n_ref) in pooled.items():
        out[room] = {"precision": tp / max(n_pred, 1), "recall": tp / max(n_ref, 1),
                     "iou": tp / max(n_pred + n_ref - tp, 1), "mean_scene_iou": float(np.mean(per_scene[room])),
                     "scenes": len(per_scene[room])}
    from kg.vocabulary import ROOM_TYPES

    return {k: out[k] for k in [*(r for r in ROOM_TYPES if r in out), "all"]}


def print_scores(title: str, scores: dict[str, dict[str, float]]) -> None:
    print(f"\n{title}")
    print(f"  {'room type':<11}{'scenes':>7}{'precision':>11}{'recall':>8}{'IoU':>7}{'mean scene IoU':>16}")
    for room, s in scores.items():
        print(f"  {room:<11}{s['scenes']:>7}{s['precision']:>11.3f}{s['recall']:>8.3f}{s['iou']:>7.3f}"
              f"{s['mean_scene_iou']:>16.3f}")


def ithor_pairs(wheelhouse: Path) -> list[tuple[str, np.ndarray, np.ndarray]]:
    from kg.scenes.sanity import box_outliers
    from kg.sources.derived_cells import derive_cells
    from kg.sources.ithor import load_ithor
    from kg.sources.wheels import ALFWORLD, PROCTHOR

    scenes = load_ithor(wheelhouse / PROCTHOR.filename, wheelhouse / ALFWORLD.filename)
    ignore: dict[str, set[str]] = defaultdict(set)
    for b in box_outliers(scenes):
        ignore[b.scene].add(b.object_id)
    return [(s.room_type, derive_cells(s.objects, scene=s.name, ignore=ignore[s.name]), s.reachable) for s in scenes]


def dump_pairs(wheelhouse: Path) -> list[tuple[str, np.ndarray, np.ndarray]]:
    from kg.sources.metadata_dir import complete_cells, load_metadata_dir
    from kg.sources.wheels import ALFWORLD

    dumps = load_metadata_dir(SHARED / "ai2thor5_dumps")
    derived, _, _ = complete_cells(dumps, "derive_all", lambda: wheelhouse / ALFWORLD.filename)
    given, _, _ = complete_cells(dumps, "given", lambda: wheelhouse / ALFWORLD.filename)
    return [(d.room_type, d.reachable, g.reachable) for d, g in zip(derived, given)]


def _pipeline(project: Path, *args: str) -> None:
    env = dict(os.environ, XDG_CACHE_HOME=str(project.parent / "cache"), PIPELINE_OPEN_CHECK="off")
    exe = Path(sys.executable).with_name("pipeline")
    proc = subprocess.run([str(exe), "--project", str(project), "-q", *args], env=env, text=True, capture_output=True)
    if proc.returncode != 0:
        raise SystemExit(f"pipeline {' '.join(args)} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")


def _nav_eval(project: Path) -> dict[str, object]:
    import yaml

    from pipeline.stage import StageContext
    from stages.nav_eval import run

    params = yaml.safe_load((project / "params.yaml").read_text())
    run(StageContext(root=project, params={"nav": params["nav"], "seed": params["seed"]}))
    summary: dict[str, object] = json.loads((project / "artifacts/nav_eval/summary.json").read_text())
    return summary


def navigation(wheelhouse: Path, work: Path) -> dict[str, dict[str, object]]:
    from tests.support.project import copy_checkout, set_params

    project = copy_checkout(work / "p")
    set_params(project, data={"wheelhouse": str(wheelhouse)})
    out = {}
    for label, mode in (("given", "given"), ("derived", "derive_all")):
        set_params(project, data={"reachable": mode})
        t0 = time.perf_counter()
        _pipeline(project, "run", "export", "visibility")
        out[label] = _nav_eval(project)
        cells = json.loads((project / "data/scenes/summary.json").read_text())["reachable_cells"]
        print(f"  {label}: {cells} cells, pipeline + nav_eval {time.perf_counter() - t0:.0f} s", flush=True)
    return out


def _agents(summary: dict[str, object]) -> dict[tuple[str, str], tuple[float, float]]:
    """(agent, protocol) -> (SR, SPL) from summary.json (keys as nav_eval writes them)."""
    rows: dict[tuple[str, str], tuple[float, float]] = {}
    protocols = summary.get("protocols")
    for protocol, p in (protocols.items() if isinstance(protocols, dict) else ()):
        for agent, a in p.get("agents", {}).items():
            overall = a.get("overall", {})
            rows[(agent, protocol)] = (float(overall["SR"]), float(overall["SPL"]))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--wheelhouse", type=Path, default=SHARED / "wheels")
    ap.add_argument("--no-nav", action="store_true", help="only the cell comparison (seconds)")
    ap.add_argument("--work", type=Path, default=None, help="folder for the throwaway project (default: a temp dir)")
    args = ap.parse_args()
    print_scores("Derived vs ALFRED layout cells, 120 iTHOR scenes (procthor wheel's object metadata)",
                 cell_scores(ithor_pairs(args.wheelhouse)))
    if (SHARED / "ai2thor5_dumps").is_dir():
        print_scores("Derived vs ALFRED layout cells, 60 AI2-THOR 5.0 dumps (../shared/data/ai2thor5_dumps)",
                     cell_scores(dump_pairs(args.wheelhouse)))
    if args.no_nav:
        return
    import tempfile

    print("\nNavigation on given vs derived cells (iTHOR source, nav.split unseen):", flush=True)
    with tempfile.TemporaryDirectory(prefix="reachable-") as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        runs = navigation(args.wheelhouse, work)
    given, derived = _agents(runs["given"]), _agents(runs["derived"])
    if not given:
        print(json.dumps(runs["given"], indent=1)[:4000])
        return
    print(f"  {'agent':<22}{'protocol':<11}{'SR given':>9}{'SR derived':>11}{'SPL given':>10}{'SPL derived':>12}")
    for key in sorted(given):
        g, d = given[key], derived.get(key, (float("nan"), float("nan")))
        print(f"  {key[0]:<22}{key[1]:<11}{g[0]:>9.3f}{d[0]:>11.3f}{g[1]:>10.3f}{d[1]:>12.3f}")


if __name__ == "__main__":
    main()
