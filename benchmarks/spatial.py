"""The `spatial` model: train_spatial's time, the intrinsic Spearman
figures of the trained and language models, and navigation against the others.

    .venv/bin/python benchmarks/spatial.py [--project .] [--repeats 3] [--samples 2000]

Needs a project where `pipeline run all` has run (data/scenes, data/kg, the trained
models' vectors, artifacts/nav_eval). Measured:

* time: the `train_spatial` stage body run in-process ``--repeats`` times into a
  temporary project whose inputs are links to the project's (statistics of every
  scene, the fit, the KG completion and the intrinsic check, GloVe's load included
  on the first call only: it is cached per process), the median and the first call;
* intrinsic: the figures of that run's metrics.json (Spearman of cosine against the
  held-out scenes' mean geodesic, on the pairs every model covers; negative = closer
  pairs are more similar);
* navigation: from ``artifacts/nav_eval/episodes.parquet``, per protocol SR and SPL of
  every agent, and paired ΔSPL / ΔSR of `spatial` against each other agent on the
  identical episodes with a scene-clustered bootstrap 95% interval (scenes resampled
  with replacement, seeded).

Prints one JSON object and markdown tables.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

INPUTS = ("data/scenes", "data/kg", "artifacts/models/deepwalk", "artifacts/models/analogy")
EPISODE = ["scene", "query", "start", "draw"]


def time_stage(project: Path, repeats: int) -> tuple[list[float], dict[str, Any]]:
    from pipeline.stage import StageContext
    from stages.train_spatial import run

    params = yaml.safe_load((project / "params.yaml").read_text())
    times = []
    metrics: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for rel in INPUTS:
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            (root / rel).symlink_to((project / rel).resolve())
        for _ in range(repeats):
            t0 = time.perf_counter()
            run(StageContext(root=root, params=params))
            times.append(time.perf_counter() - t0)
        metrics = json.loads((root / "artifacts/models/spatial/metrics.json").read_text())
    return times, metrics


def paired(episodes: pd.DataFrame, protocol: str, other: str, samples: int, seed: int) -> dict[str, Any]:
    e = episodes[episodes.protocol == protocol]
    a = e[e.embedding == "spatial"].set_index(EPISODE, drop=False)[["scene", "spl", "success"]]
    b = e[e.embedding == other].set_index(EPISODE)[["spl", "success"]]
    j = a.rename(columns={"scene": "s"}).join(b, rsuffix="_o", how="inner")
    d_spl = (j["spl"] - j["spl_o"]).to_numpy()
    d_sr = (j["success"].astype(float) - j["success_o"].astype(float)).to_numpy()
    scenes, code = np.unique(j["s"].to_numpy(), return_inverse=True)
    n = np.bincount(code, minlength=len(scenes)).astype(float)
    s_spl = np.bincount(code, weights=d_spl, minlength=len(scenes))
    rng = np.random.default_rng(seed)
    draw = rng.integers(0, len(scenes), size=(samples, len(scenes)))
    boot = s_spl[draw].sum(1) / n[draw].sum(1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return {"episodes": int(len(j)), "scenes": int(len(scenes)), "dSPL": round(float(d_spl.mean()), 4),
            "dSPL_ci": [round(float(lo), 4), round(float(hi), 4)], "dSR": round(float(d_sr.mean()), 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--project", type=Path, default=ROOT)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--samples", type=int, default=2000)
    args = ap.parse_args()
    project = args.project.resolve()

    times, metrics = time_stage(project, args.repeats)
    out: dict[str, Any] = {
        "train_spatial_seconds": {"first": round(times[0], 2), "median": round(statistics.median(times), 2),
                                  "repeats": len(times)},
        "intrinsic": {k: metrics[k] for k in ("heldout", "heldout_spearman", "heldout_per_query_spearman")},
        "fit": metrics["fit"],
    }
    episodes = pd.read_parquet(project / "artifacts/nav_eval/episodes.parquet")
    seed = int(yaml.safe_load((project / "params.yaml").read_text())["seed"])
    nav: dict[str, Any] = {}
    for protocol in sorted(episodes.protocol.unique()):
        e = episodes[episodes.protocol == protocol]
        agents = {a: {"SR": round(float(g.success.mean()), 4), "SPL": round(float(g.spl.mean()), 4)}
                  for a, g in e.groupby("embedding")}
        vs = {o: paired(episodes, protocol, o, args.samples, seed) for o in sorted(agents) if o != "spatial"}
        nav[protocol] = {"agents": agents, "spatial_minus": vs}
    out["nav"] = nav
    print(json.dumps(out, indent=2, sort_keys=True))

    print("\n| model | held-out Spearman(cos, geodesic) | per query |\n| --- | --- | --- |")
    for m, v in sorted(metrics["heldout_spearman"].items()):
        print(f"| {m} | {v} | {metrics['heldout_per_query_spearman'][m]} |")
    for protocol, v in nav.items():
        print(f"\n{protocol}: | agent | SR | SPL | spatial − agent ΔSPL [scene-clustered 95% CI] | ΔSR |")
        print("| --- | --- | --- | --- | --- |")
        for a, f in sorted(v["agents"].items(), key=lambda kv: -kv[1]["SPL"]):
            p = v["spatial_minus"].get(a)
            diff = "— | —"
            if p:
                diff = f"{p['dSPL']:+.4f} [{p['dSPL_ci'][0]:+.4f}, {p['dSPL_ci'][1]:+.4f}] | {p['dSR']:+.4f}"
            print(f"| {a} | {f['SR']:.4f} | {f['SPL']:.4f} | {diff} |")


if __name__ == "__main__":
    main()
