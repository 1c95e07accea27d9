"""One link-prediction experiment: train on ``train``, early-stop on ``valid``, score ``test``.

Shared by the ``train_analogy`` stage, ``pipeline kge-eval`` and the benchmarks.
"""
from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from models.kge.config import TrainConfig
from models.kge.data import TripleSplits
from models.kge.evaluation import evaluate
from models.kge.presets import preset
from models.kge.training import TrainResult, train


@dataclass
class Experiment:
    result: TrainResult
    valid: dict[str, Any]
    test: dict[str, Any]
    seconds: float

    def summary(self) -> dict[str, Any]:
        """Flat JSON-able figures: test metrics on top, timing and early-stopping info."""
        test = self.test or {}
        out: dict[str, Any] = {k: test.get(k) for k in ("mrr", "hits@1", "hits@3", "hits@10", "mean_rank", "count")}
        out["split"] = "test"
        out["filter_splits"] = list(self.result.config.filter_splits)
        out["ties"] = self.result.config.ties
        out["valid_mrr"] = self.valid.get("mrr") if self.valid else None
        out["best_epoch"] = self.result.best_epoch
        out["epochs_run"] = self.result.epochs_run
        out["seconds"] = round(self.seconds, 3)
        out["train_seconds"] = round(self.result.train_seconds, 3)
        out["eval_seconds"] = round(self.result.eval_seconds, 3)
        out["triples_per_second"] = round(self.result.triples_per_second, 1)
        out["seed"] = self.result.config.seed
        return out


def make_config(section: Mapping[str, Any] | None = None, *, preset_name: str | None = None,
                **overrides: Any) -> TrainConfig:
    """Preset (if any) < params section < explicit overrides."""
    base = preset(preset_name) if preset_name else {}
    merged = {**base, **dict(section or {}), **overrides}
    return TrainConfig.from_mapping(merged)


def run_experiment(data: TripleSplits, config: TrainConfig, *, progress: bool = False) -> Experiment:
    """Train with early stopping on ``valid`` (when the data has it), then score ``valid`` and ``test``."""
    t0 = time.perf_counter()
    has_valid = "valid" in data.splits and len(data.splits["valid"]) > 0
    result = train(data, config, valid_split="valid" if has_valid else None, progress=progress)
    ev = config.eval_config()
    valid = result.best_valid or (evaluate(result.scorer, data, "valid", ev) if has_valid else {})
    has_test = "test" in data.splits and len(data.splits["test"]) > 0
    test = evaluate(result.scorer, data, "test", ev) if has_test else {}
    return Experiment(result, valid, test, time.perf_counter() - t0)
