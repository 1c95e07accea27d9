"""The trained models: one owner for their names and the folders their stages write.

Pure declarations (the registry imports it): the native models' folders are fixed;
the ``kge.models`` list (trained by stage train_kge, each into its own folder under
:data:`KGE_FOLDER`) comes from params. Export stores every one of them under its
name, and the report shows their figures.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from kg.params import setting

#: The models with a stage of their own (train_<name> writes artifacts/models/<name>/).
NATIVE = ("deepwalk", "analogy", "spatial")
#: Where train_kge writes the models of ``kge.models``: one folder each.
KGE_FOLDER = "artifacts/models/kge/"
#: Every folder a trained model can be in (the deps of the stages that read them all).
FOLDERS = (*(f"artifacts/models/{m}/" for m in NATIVE), KGE_FOLDER)
#: The params that decide the list.
PARAMS = ("kge.models",)
#: The param of the retraining seeds beside the global seed (each trained model's stage reads it).
SEEDS_PARAM = "bench.seeds"
#: Where a model's stage writes the vectors of a retraining seed, under its folder.
SEED_FOLDER = "seeds/"


@dataclass(frozen=True)
class BenchConfig:
    """``bench``: how the benchmark retrains the trained models."""

    seeds: tuple[int, ...] = setting(
        (), "Retraining seeds beside the global `seed`: every trained model (stages/trained.py:\n"
        "deepwalk, analogy, spatial, kge.models) is also trained with each of these, each seed's\n"
        "table a store version of the model (its seed in the params), `current` the global\n"
        "seed's; nav_eval plays every seed on the same episodes, pools them as one agent and\n"
        "resamples scenes and seeds in the intervals. [] (the default run: one seed, within\n"
        "the 120 s budget); the benchmark: -P 'bench.seeds=[34,35]' (3 seeds; README, headline).",
        item={"min": 0, "max": 2**32 - 1}, unique=True)


@dataclass(frozen=True)
class Trained:
    #: The folder holding its vectors.parquet, summary.json and metrics.json.
    folder: str
    #: The stage that writes it.
    stage: str


def trained_models(params: Mapping[str, Any]) -> dict[str, Trained]:
    """Model name -> where it is and who makes it: the native models, then ``kge.models``
    in their order."""
    kge = list((params.get("kge") or {}).get("models") or [])
    clash = sorted(set(kge) & set(NATIVE))
    if clash:
        raise ValueError(f"kge.models: {clash} clash with the native models' names {list(NATIVE)}")
    return {**{m: Trained(f"artifacts/models/{m}/", f"train_{m}") for m in NATIVE},
            **{m: Trained(f"{KGE_FOLDER}{m}/", "train_kge") for m in kge}}


def retraining_seeds(params: Mapping[str, Any]) -> tuple[int, ...]:
    """``bench.seeds`` in their order, less the global ``seed`` (listed again it counts once)."""
    main = params.get("seed")
    more = (int(s) for s in ((params.get("bench") or {}).get("seeds") or []))
    return tuple(dict.fromkeys(s for s in more if main is None or s != int(main)))


def training_seeds(params: Mapping[str, Any]) -> tuple[int, ...]:
    """The seeds every trained model is trained with: the global ``seed`` (its table is
    the model's ``current``) first, then :func:`retraining_seeds`."""
    return (int(params["seed"]), *retraining_seeds(params))


def seed_vectors(folder: str, seed: int, main: int) -> str:
    """The vectors.parquet of ``seed`` in a model's ``folder``: the main seed's at the top
    (as with one seed), a retraining seed's under :data:`SEED_FOLDER`."""
    return f"{folder}vectors.parquet" if seed == main else f"{folder}{SEED_FOLDER}{seed}/vectors.parquet"
