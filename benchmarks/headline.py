"""The benchmark's headline on iTHOR or on ProcTHOR houses, from one command.

    .venv/bin/python benchmarks/headline.py --source procthor [--train-houses 150] [--seeds 34 35]
    .venv/bin/python benchmarks/headline.py --source ithor --seeds 34 35

In a scratch project (a copy of this checkout under ``--work``; the repository's own
artifacts are untouched) the real ``pipeline`` runs up to ``nav_eval`` and the
headline is printed as ``python -m nav_eval.report.headline`` prints it: the verdict
sentences, the table (SPL, prior_gain against the fixed-random floor, static_gain,
intervals) and the comparisons with their Holm-adjusted p-values, for every model and
control.

- ``procthor``: ``data.source=procthor`` on ``../shared/data/procthor_1k`` read in place
  (never copied). The models train on the first ``--train-houses`` houses of
  train.jsonl.gz; nav_eval plays the ``--val-houses`` first houses of val.jsonl.gz
  (``nav.split=unseen``). procthor_1k has no test file, so these val houses are the
  headline's scene group ("evaluated"): nothing was trained or tuned on them.
- ``ithor``: the default project, with the paper's released vectors
  (``export.reference_path``: ../shared/data/spatialembeddings) beside the models; the
  headline is on the 18 test scenes.
- ``--seeds``: retraining seeds beside the global seed (``bench.seeds``): every trained
  model is trained once per seed and played as one agent pooled over its seeds; the
  intervals then resample scenes and seeds (nav_eval.benchmark.stats).

Prints the stages' seconds and the wall time to stderr, the headline to stdout.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.transfer import SHARED_DATA, copy_checkout, pipeline_command, set_params, stage_seconds  # noqa: E402

#: the headline's protocol (the report's headline_protocol); the tasks are not part of it
PROTOCOL = "objectnav"
LEAN = {"nav.protocols": [PROTOCOL], "nav.multi.enabled": False, "nav.sequential.enabled": False}


def log(msg: str) -> None:
    print(f"[headline] {msg}", file=sys.stderr, flush=True)


def source_params(args: argparse.Namespace) -> dict[str, object]:
    if args.source == "ithor":
        # the paper's released vectors beside the models, as in the README's headline
        reference = SHARED_DATA / "spatialembeddings"
        return {"export.reference_path": str(reference.resolve())} if reference.is_dir() else {}
    houses = SHARED_DATA / "procthor_1k"
    if not houses.is_dir():
        raise SystemExit(f"{houses} not found (set SPATIAL_SHARED_DATA to the folder holding procthor_1k/)")
    names = [f"train-{i:04d}" for i in range(args.train_houses)] + [f"val-{i:04d}" for i in range(args.val_houses)]
    return {"data.source": "procthor", "data.path": str(houses.resolve()), "data.scenes": names,
            "nav.split": "unseen"}


def set_nested(project: Path, values: dict[str, object]) -> None:
    """:func:`benchmarks.transfer.set_params` for keys of any depth (``nav.multi.enabled``)."""
    import yaml

    path = project / "params.yaml"
    params = yaml.safe_load(path.read_text(encoding="utf-8"))
    for key, value in values.items():
        *parents, name = key.split(".")
        node = params
        for p in parents:
            node = node.setdefault(p, {})
        node[name] = value
    path.write_text(yaml.safe_dump(params, sort_keys=False), encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", choices=("ithor", "procthor"), default="procthor")
    ap.add_argument("--train-houses", type=int, default=150, help="procthor: train houses (of 500)")
    ap.add_argument("--val-houses", type=int, default=100, help="procthor: evaluated val houses (of 100)")
    ap.add_argument("--seeds", type=int, nargs="*", default=[], help="bench.seeds: retraining seeds beside `seed`")
    ap.add_argument("--work", type=Path, default=None, help="scratch project folder (default: a new temp folder)")
    ap.add_argument("--stratum", default="hard")
    args = ap.parse_args(argv)
    if not 1 <= args.train_houses <= 500 or not 2 <= args.val_houses <= 100:
        raise SystemExit("--train-houses must be in 1..500 and --val-houses in 2..100")
    work = args.work or Path(tempfile.mkdtemp(prefix=f"headline-{args.source}-"))
    project = copy_checkout(work / "project")
    set_params(project, {"data.wheelhouse": str(SHARED_DATA / "wheels")} if (SHARED_DATA / "wheels").is_dir() else {})
    seeds = {"bench.seeds": list(args.seeds)} if args.seeds else {}
    set_nested(project, {**LEAN, **source_params(args), **seeds})
    cmd = [str(pipeline_command()), "--project", str(project), "run", "nav_eval"]
    log(f"{' '.join(cmd)}  (params: {json.dumps({**LEAN, 'bench.seeds': args.seeds})})")
    t0 = time.perf_counter()
    env = {**os.environ, "XDG_CACHE_HOME": str(work / "cache")}
    proc = subprocess.run(cmd, text=True, capture_output=True, env=env)
    wall = time.perf_counter() - t0
    out = proc.stdout + proc.stderr
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {proc.returncode}:\n{out[-4000:]}")
    log(f"stages (s): {json.dumps(stage_seconds(out))}; wall {wall:.1f} s")
    summary = project / "artifacts" / "nav_eval" / "summary.json"
    bench = json.loads(summary.read_text(encoding="utf-8"))["benchmark"]
    group = bench.get("headline_split") or "evaluated"
    log(f"scene group {group!r}: {summary}")
    from nav_eval.report.headline import main as headline

    return headline([str(summary), "--protocol", PROTOCOL, "--stratum", args.stratum, "--scenes", group])


if __name__ == "__main__":
    sys.exit(main())
