"""Training throughput: our ANALOGY vs PyKEEN's ComplEx, same data, dimension and negatives.

Both train with the softplus loss on 50 uniform head-or-tail corruptions per
positive, AdaGrad lr 0.1, batch 256, on the same train2id triples (PyKEEN's
``TriplesFactory`` is built from our ids of the local files, nothing is
downloaded), one CPU thread each. Throughput = positive train triples / median
epoch wall time (first epoch dropped as warm-up). PyKEEN runs in its own venv
(``.bench-venvs/pykeen``) through a subprocess:

    python3.11 -m venv .bench-venvs/pykeen
    .bench-venvs/pykeen/bin/pip install -c constraints.txt pykeen==1.11.1
    .venv/bin/python benchmarks/kge_speed.py [--data DIR] [--dim 100] [--negatives 50]

"Same dimension": our ANALOGY row has d real numbers (d/2 real + d/4 complex
pairs); PyKEEN's ComplEx ``embedding_dim`` counts complex numbers. Both readings
are measured: ComplEx ``embedding_dim = d`` (the issue's 3,178 triples/s setting,
2d reals) and ``embedding_dim = d/2`` (d reals, our parameter count). The
speed-up is reported against the faster of the two. Prints JSON lines.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from kg.openke import read_openke  # noqa: E402
from models.kge.config import TrainConfig  # noqa: E402
from models.kge.data import TripleSplits  # noqa: E402
from models.kge.training import train  # noqa: E402

DEFAULT_DATA = Path(os.environ.get("SPATIAL_SHARED_DATA", ROOT.parent / "shared" / "data")) / "robocse_thor_u"
PYKEEN_PY = ROOT / ".bench-venvs" / "pykeen" / "bin" / "python"

PYKEEN_WORKER = r"""
import json, sys, time, statistics
import numpy as np, torch
torch.set_num_threads(1)
from pykeen.triples import TriplesFactory
from pykeen.models import ComplEx
from pykeen.losses import SoftplusLoss
from pykeen.training import SLCWATrainingLoop
from pykeen.training.callbacks import TrainingCallback
import pykeen

a = json.loads(sys.argv[1])
mapped = torch.as_tensor(np.load(a["triples"]), dtype=torch.long)
tf = TriplesFactory(mapped_triples=mapped,
                    entity_to_id={f"e{i}": i for i in range(a["num_entities"])},
                    relation_to_id={f"r{i}": i for i in range(a["num_relations"])})
torch.manual_seed(0)
model = ComplEx(triples_factory=tf, embedding_dim=a["embedding_dim"], loss=SoftplusLoss(), random_seed=0)
opt = torch.optim.Adagrad(model.parameters(), lr=a["lr"])

class Clock(TrainingCallback):
    def __init__(self):
        super().__init__(); self.marks = []
    def pre_step(self, **kw):
        pass
    def post_epoch(self, epoch, epoch_loss, **kw):
        self.marks.append(time.perf_counter())

clock = Clock()
loop = SLCWATrainingLoop(model=model, triples_factory=tf, optimizer=opt,
                         negative_sampler="basic",
                         negative_sampler_kwargs={"num_negs_per_pos": a["negatives"],
                                                  "corruption_scheme": ("head", "tail")})
t0 = time.perf_counter()
loop.train(triples_factory=tf, num_epochs=a["epochs"], batch_size=a["batch_size"], use_tqdm=False,
           use_tqdm_batch=False, callbacks=[clock])
marks = [t0] + clock.marks
epochs = [b - a_ for a_, b in zip(marks, marks[1:])]
print(json.dumps({"pykeen": pykeen.get_version(), "torch": torch.__version__, "epoch_seconds": epochs}))
"""


def _median_epoch(times: list[float]) -> float:
    return statistics.median(times[1:] if len(times) > 2 else times)


def run_ours(data: TripleSplits, args) -> dict:
    cfg = TrainConfig(
        dim=args.dim,
        epochs=args.epochs_ours,
        batch_size=args.batch_size,
        lr=args.lr,
        loss="softplus",
        negatives=args.negatives,
        regularizer="l2",
        reg_weight=1e-4,
        reciprocal=False,
        init="xavier",
        filter_splits=("train",),
        threads=1,
        seed=0,
    )
    res = train(data, cfg, valid_split=None, progress=False)
    n = len(data.splits["train"])
    med = _median_epoch(res.epoch_seconds)
    return {
        "impl": "ours ANALOGY",
        "dim_reals": args.dim,
        "negatives": args.negatives,
        "batch_size": args.batch_size,
        "epochs": args.epochs_ours,
        "median_epoch_ms": round(1e3 * med, 2),
        "triples_per_second": round(n / med, 1),
    }


def run_pykeen(data: TripleSplits, args, embedding_dim: int) -> dict:
    import numpy as np

    if not PYKEEN_PY.exists():
        return {"impl": "pykeen ComplEx", "error": f"{PYKEEN_PY} not found (see this script's docstring)"}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "train.npy"
        np.save(path, data.splits["train"][:, [0, 1, 2]])  # PyKEEN mapped triples are (h, r, t) too
        spec = {
            "triples": str(path),
            "num_entities": data.num_entities,
            "num_relations": data.num_relations,
            "embedding_dim": embedding_dim,
            "negatives": args.negatives,
            "batch_size": args.batch_size,
            "lr": args.lr,
            "epochs": args.epochs_pykeen,
        }
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        proc = subprocess.run(
            [str(PYKEEN_PY), "-c", PYKEEN_WORKER, json.dumps(spec)], capture_output=True, text=True, env=env
        )
    if proc.returncode != 0:
        return {"impl": "pykeen ComplEx", "error": proc.stderr.strip().splitlines()[-1:] or ["failed"]}
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    n = len(data.splits["train"])
    med = _median_epoch(got["epoch_seconds"])
    return {
        "impl": "pykeen ComplEx",
        "pykeen": got["pykeen"],
        "torch": got["torch"],
        "embedding_dim": embedding_dim,
        "dim_reals": 2 * embedding_dim,
        "negatives": args.negatives,
        "batch_size": args.batch_size,
        "epochs": args.epochs_pykeen,
        "median_epoch_ms": round(1e3 * med, 2),
        "triples_per_second": round(n / med, 1),
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--dim", type=int, default=100)
    ap.add_argument("--negatives", type=int, default=50)
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--lr", type=float, default=0.1)
    ap.add_argument("--epochs-ours", type=int, default=30)
    ap.add_argument("--epochs-pykeen", type=int, default=8)
    args = ap.parse_args(argv)

    data = TripleSplits.from_openke(read_openke(args.data))
    rows = [run_ours(data, args), run_pykeen(data, args, args.dim), run_pykeen(data, args, args.dim // 2)]
    for row in rows:
        print(json.dumps(row), flush=True)
    ours = rows[0]["triples_per_second"]
    theirs = [r["triples_per_second"] for r in rows[1:] if "triples_per_second" in r]
    summary = {
        "benchmark": "kge_speed",
        "data": str(args.data),
        "train_triples": int(len(data.splits["train"])),
        "ours_triples_per_second": ours,
    }
    if theirs:
        summary["pykeen_best_triples_per_second"] = max(theirs)
        summary["speedup_vs_best_pykeen"] = round(ours / max(theirs), 2)
        summary["goal_met"] = ours >= 3 * max(theirs)
    print(json.dumps(summary), flush=True)
    return summary


if __name__ == "__main__":
    main()
