"""ANALOGY on RoboCSE's THOR_U knowledge base under RoboCSE's protocol.

Protocol: train on train2id, early-stop on filtered valid MRR, report the test
split; filtered ranking over all 210 entities with the filter = gt2id.txt (all
ground truth); head and tail ranks averaged; ties by mean rank; mean (and std)
of 5 seeds. Goal: MRR >= 0.70 and Hits@10 >= 0.90 (RoboCSE reports 0.64 / 0.86;
PyKEEN 1.11.1 ComplEx d=100, 50 negatives: 0.520 / 0.807).

    .venv/bin/python benchmarks/kge_thor_u.py                      # tuned preset thor_u
    .venv/bin/python benchmarks/kge_thor_u.py --preset robocse     # the paper's protocol
    .venv/bin/python benchmarks/kge_thor_u.py -P dim=100 -P reg_weight=0.01

Prints one JSON line per seed and a final JSON line with the means.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from kg.openke import read_openke  # noqa: E402
from models.kge.data import TripleSplits  # noqa: E402
from models.kge.experiment import make_config, run_experiment  # noqa: E402

DEFAULT_DATA = Path(os.environ.get("SPATIAL_SHARED_DATA", ROOT.parent / "shared" / "data")) / "robocse_thor_u"
KEYS = ("mrr", "hits@1", "hits@3", "hits@10")


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--preset", default="thor_u")
    ap.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("-P", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)

    overrides = {}
    for item in args.overrides:
        key, sep, raw = item.partition("=")
        if not sep:
            ap.error(f"-P {item!r}: expected KEY=VALUE")
        overrides[key.strip().removeprefix("analogy.")] = yaml.safe_load(raw)
    overrides.setdefault("filter_splits", ["gt"])  # RoboCSE: filter with all ground truth
    overrides.setdefault("ties", "mean")
    overrides.setdefault("threads", args.threads)

    data = TripleSplits.from_openke(read_openke(args.data))
    rows = []
    for seed in range(args.seeds):
        config = make_config(preset_name=args.preset, **{**overrides, "seed": seed})
        exp = run_experiment(data, config)
        row = exp.summary()
        rows.append(row)
        print(
            json.dumps({k: row[k] for k in (*KEYS, "valid_mrr", "best_epoch", "epochs_run", "seconds", "seed")}),
            flush=True,
        )
    summary = {
        "benchmark": "kge_thor_u",
        "data": str(args.data),
        "protocol": f"filtered by {'+'.join(config.filter_splits)}, head+tail averaged, test split, ties={config.ties}",
        "seeds": args.seeds,
        "settings": config.to_dict() | {"seed": list(range(args.seeds))},
        **{k: round(statistics.mean(r[k] for r in rows), 4) for k in KEYS},
        **{f"{k}_std": round(statistics.pstdev(r[k] for r in rows), 4) for k in KEYS},
        "median_seconds": round(statistics.median(r["seconds"] for r in rows), 2),
    }
    summary["goal_met"] = summary["mrr"] >= 0.70 and summary["hits@10"] >= 0.90
    print(json.dumps(summary), flush=True)
    return summary


if __name__ == "__main__":
    main()
