"""The schema of params.yaml: every key's type and range, checked by the engine
before any stage runs (``[tool.pipeline] params-schema``), so that a bad value
fails at once with its key named instead of deep inside a stage.

A new key in params.yaml needs its line here (an unknown key is an error). Every
integer has both bounds (a test checks): past them a value is either meaningless or
more than a machine holds (a walk count sizes the walk array before any check of
memory could run), so it fails here, not as a traceback inside a library.
"""
from dataclasses import dataclass
from typing import Any

from models.kge.zoo import BACKENDS, OPTIMIZERS, TRAINING_LOOPS, check_kge
from pipeline.schema import Any_, Bool, Choice, Float, Int, List, OneOf, Section, Str

_SCENE_SPLIT = Choice("train", "val", "test")
_LP_SPLIT = Choice("train", "valid", "test")
_FRACTION = Float(min=0.0, max=1.0)
_PATH = Str(nullable=True)


@dataclass(frozen=True)
class _KgeSection(Section):
    """The ``kge`` section: its fields, then the backend's models and their keyword
    arguments (models.kge.zoo.check_kge; imports PyKEEN only for backend pykeen)."""

    def _check(self, value: Any, key: str) -> list[str]:
        return super()._check(value, key) or check_kge(value)


SCHEMA = Section({
    "seed": Int(min=0, max=2**32 - 1),
    "data": Section({
        "source": Choice("ithor", "metadata_dir", "procthor"),
        "path": _PATH,
        "wheelhouse": _PATH,
        "max_houses": Int(min=1, max=100_000, nullable=True),
        "scenes": List(Str(), min_len=1, unique=True, nullable=True),
        "grid_size": Float(min=0.0, min_open=True, max=5.0),
        "cache_dir": _PATH,
        "reachable": Choice("given", "derive", "derive_all"),
    }),
    "extract": Section({
        "near_gap": Float(min=0.0, max=10.0),
        "keep_floor": Bool(),
        "skip_invalid": Bool(),
    }),
    "kg": Section({
        "source": Choice("relations", "openke"),
        "openke_path": _PATH,
        "scene_splits": List(_SCENE_SPLIT, min_len=1, unique=True),
        "relations": List(Choice("on", "in", "near", "in_room"), min_len=1, unique=True),
        "min_support": Int(min=1, max=1_000_000),
        "valid_fraction": Float(min=0.0, max=0.5),
        "test_fraction": Float(min=0.0, max=0.5),
        "openke_relations": List(Str(), min_len=1, unique=True, nullable=True),
    }),
    "deepwalk": Section({
        "num_walks": Int(min=1, max=1_000),
        "walk_length": Int(min=2, max=1_000),
        "window": Int(min=1, max=100),
        "dim": Int(min=1, max=4096),
        "weighted": Bool(),
        "p": Float(min=0.0, min_open=True),
        "q": Float(min=0.0, min_open=True),
        "triple_splits": List(_LP_SPLIT, min_len=1, unique=True),
        "small_volume": Float(min=0.0),
        "intrinsic_exclude": List(Str()),
        "intrinsic_k": Int(min=1, max=1_000),
        "intrinsic_random_trials": Int(min=1, max=100_000),
        "epochs": Int(min=1, max=10_000),
        "negative": Int(min=0, max=100),
        "min_count": Int(min=0, max=1_000_000),
    }),
    "analogy": Section({
        "dim": Int(min=4, max=4096),
        "epochs": Int(min=1, max=100_000),
        "batch_size": Int(min=1, max=1 << 20),
        "lr": Float(min=0.0, min_open=True),
        "optimizer": Choice("adagrad", "adam"),
        "loss": Choice("softplus", "cross_entropy"),
        "negatives": Int(min=1, max=10_000),
        "regularizer": Choice("l2", "n3", "none"),
        "reg_weight": Float(min=0.0),
        "reciprocal": Bool(),
        "label_smoothing": Float(min=0.0, max=1.0),
        "init": Choice("xavier", "normal"),
        "init_scale": Float(min=0.0, min_open=True),
        "eval_every": Int(min=1, max=100_000),
        "patience": Int(min=1, max=100_000),
        "threads": Int(min=1, max=256),
        "filter_splits": List(_LP_SPLIT, unique=True),
        "ties": Choice("mean", "optimistic", "pessimistic"),
    }),
    "kge": _KgeSection({
        "backend": Choice(*BACKENDS),
        "models": List(Str(), unique=True),
        "pykeen": Section({
            "epochs": Int(min=1, max=100_000),
            "batch_size": Int(min=1, max=1 << 20),
            "lr": Float(min=0.0, min_open=True),
            "optimizer": Choice(*OPTIMIZERS),
            "training_loop": Choice(*TRAINING_LOOPS),
            "negatives": Int(min=1, max=10_000),
            "embedding_dim": Int(min=1, max=4096),
            "threads": Int(min=1, max=256),
            "model_kwargs": Any_(nullable=False),
        }),
    }),
    "spatial": Section({
        "dim": Int(min=1, max=4096),
        "method": Choice("cosine", "glove"),
        "distance": Choice("geodesic", "gap"),
        "offset": Float(min=0.0, min_open=True),
        "x_max": Float(min=0.0, min_open=True),
        "alpha": Float(min=0.0, min_open=True),
        "far_distance": Float(min=0.0, min_open=True),
        "unseen_weight": Float(min=0.0),
        "exclude_types": List(Str(), unique=True),
        "max_iter": Int(min=1, max=1_000_000),
    }),
    "context": Section({
        "embeddings": List(Choice("spatial", "deepwalk", "analogy", "train-geodesic", "train-instance"), min_len=1,
                           unique=True),
        "groups": List(Choice("base", "embedding", "object", "seen", "geometry"), min_len=1, unique=True),
        "related_k": Int(min=1, max=20),
        "bag_size": Int(min=1, max=200),
        "target": Choice("relative", "distance"),
        "oracle_share": _FRACTION,
        "starts_per_pair": Int(min=1, max=1_000),
        "hard_starts_per_pair": Int(min=0, max=1_000),
        "max_decisions": Int(min=1, max=10_000),
        "commit_margin": Float(min=0.0, max=1000.0),
        "max_iter": Int(min=1, max=100_000),
        "learning_rate": Float(min=0.0, min_open=True, max=1.0),
        "max_leaf_nodes": Int(min=2, max=1 << 16),
        "min_samples_leaf": Int(min=1, max=1 << 20),
        "l2_regularization": Float(min=0.0),
        "threads": Int(min=1, max=256),
    }),
    "export": Section({
        "language_baselines": List(Choice("glove50", "minilm"), unique=True),
        "reference_path": _PATH,
    }),
    "sight": Section({
        "image_size": Int(min=1, max=4096),
        "fov_deg": Float(min=1.0, max=179.0),
        "horizon_deg": Float(min=-89.0, max=89.0),
        "eye_above_floor_top": Float(min=0.0, min_open=True, max=5.0),
        "views": Int(min=1, max=360),
        "boxes": Choice("aabb", "obb"),
        "render_size": Int(min=1, max=4096),
        "summary_threshold": _FRACTION,
        "scenes": List(Str(), min_len=1, unique=True, nullable=True),
        "workers": Int(min=1, max=256),
    }),
    "nav": Section({
        "visible_area_threshold": _FRACTION,
        "step_multiple": Int(min=1, max=100),
        "move_mode": Choice("fraction", "cells"),
        "accounting": Choice("seed", "metric"),
        "protocols": List(Choice("seed", "objectnav"), min_len=1, unique=True),
        "success_distance": Float(min=0.0, min_open=True),
        "objectnav_auto_stop": Bool(),
        "seed_success_sq_distance": Float(min=0.0),
        "max_path_factor": Float(min=1.0),
        "episode_mode": Choice("independent", "chained"),
        "starts_per_pair": Int(min=1, max=1_000),
        "split": Choice("unseen", "all"),
        "baselines": List(Choice("random", "oracle"), unique=True),
        "models": OneOf(Choice("all"), List(Str(), min_len=1, unique=True)),
        "bootstrap_samples": Int(min=1, max=1_000_000),
        "confidence": Float(min=0.0, min_open=True, max=0.999),
        "hard_min_nodes": Float(min=0.0, min_open=True),
        "hard_min_metres": Float(min=0.0, min_open=True),
        "hard_starts_per_pair": Int(min=0, max=1_000),
        "cooccurrence_room_weight": Float(min=0.0),
        "permutation_samples": Int(min=1, max=1_000_000),
        "power": Float(min=0.0, min_open=True, max=0.999),
        "floor_seeds": Int(min=1, max=100),
        "workers": Int(min=1, max=256),
        "multi": Section({
            "enabled": Bool(),
            "n": List(Int(min=1, max=3), min_len=1, unique=True),
            "episodes_per_scene": Int(min=1, max=100_000),
            "joint_score": Choice("max", "softmax"),
            "temperature": Float(min=0.0, min_open=True),
        }),
        "sequential": Section({
            "enabled": Bool(),
            "k": Int(min=1, max=100),
            "episodes_per_scene": Int(min=1, max=100_000),
            "remembered_candidates": Bool(),
        }),
    }),
    "report": Section({
        "example_agent": Str(nullable=True),
        "main_protocol": Choice("seed", "objectnav"),
        "headline_protocol": Choice("seed", "objectnav"),
        "headline_stratum": Choice("all", "trivial", "medium", "hard"),
        "kg_queries": List(Str(), unique=True),
    }),
})
