"""Named training settings for ANALOGY (merged under params / -P overrides).

* ``robocse`` — the protocol of the ANALOGY paper as RoboCSE ran it: logistic
  (softplus) loss with 50 uniform negatives per positive (head or tail),
  AdaGrad lr 0.1, L2, d = 100.
* ``thor_u`` — the tuned protocol that reaches MRR >= 0.70 / Hits@10 >= 0.90 on
  RoboCSE's THOR_U (benchmarks/kge_thor_u.py): 1-vs-all cross-entropy with
  reciprocal relations and N3 (Lacroix et al. 2018), d = 100, AdaGrad lr 0.1,
  small normal init, early stopping on validation MRR every 5 epochs.
"""
from __future__ import annotations

PRESETS: dict[str, dict[str, object]] = {
    "robocse": {
        "dim": 100,
        "loss": "softplus",
        "negatives": 50,
        "regularizer": "l2",
        "reg_weight": 1e-4,
        "reciprocal": False,
        "optimizer": "adagrad",
        "lr": 0.1,
        "batch_size": 256,
        "init": "xavier",
        "epochs": 300,
        "eval_every": 10,
        "patience": 5,
    },
    "thor_u": {
        "dim": 100,
        "loss": "cross_entropy",
        "regularizer": "n3",
        "reg_weight": 0.05,
        "reciprocal": True,
        "optimizer": "adagrad",
        "lr": 0.1,
        "batch_size": 128,
        "init": "normal",
        "init_scale": 1e-3,
        "epochs": 200,
        "eval_every": 5,
        "patience": 10,
    },
}


def preset(name: str) -> dict[str, object]:
    """A copy of the named settings; an unknown name is a KeyError naming the known ones."""
    if name not in PRESETS:
        raise KeyError(f"unknown ANALOGY preset {name!r} (have {', '.join(PRESETS)})")
    return dict(PRESETS[name])
