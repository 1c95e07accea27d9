"""PyKEEN as a training backend: any model of its resolver on our link-prediction split.

* The KG: the split's id triples as they are (:class:`models.kge.data.TripleSplits`),
  so entity ids, filtering and ranks are the ones our evaluator uses.
* Training: PyKEEN's own loop (sLCWA with its basic negative sampler, or LCWA) for a
  fixed number of epochs, seeded (``pykeen.utils.set_random_seed`` and the model's
  ``random_seed``), with torch's deterministic algorithms on and a fixed thread count:
  two runs on the same data give the same bytes on one machine (tests).
* Evaluation: filtered ranks on the union of train, valid and test, ties *realistic*
  (the mean of the optimistic and pessimistic rank: our ``ties: mean``), head and
  tail pooled. Computed twice on the same trained model: by PyKEEN's
  ``RankBasedEvaluator`` and by :func:`models.kge.evaluation.evaluate` through
  :class:`PykeenScorer`; :func:`agreement` is their largest difference.
* Vectors: each entity's first representation, flattened; a complex one (ComplEx,
  RotatE) as its real parts, then its imaginary parts, so the cosine of two rows is
  the real part of the Hermitian cosine (:func:`entity_vectors` states the layout).
"""
from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from kg.errors import InputError
from kg.vocabulary import LP_SPLITS
from models.kge.config import EvalConfig
from models.kge.data import TripleSplits
from models.kge.evaluation import evaluate
from models.kge.training import deterministic_torch
from models.kge.zoo import OWN_KEYWORDS, PykeenSettings, model_keywords, require_pykeen, resolve_model

log = logging.getLogger(__name__)

#: The ranking both evaluators use (PyKEEN's "realistic" rank is our "mean").
EVAL = EvalConfig(filter_splits=LP_SPLITS, ties="mean", hits_at=(1, 3, 10))
_PYKEEN_METRICS = {"mrr": "inverse_harmonic_mean_rank", "hits@1": "hits_at_1", "hits@3": "hits_at_3",
                   "hits@10": "hits_at_10", "mean_rank": "arithmetic_mean_rank"}
_SIDES = {"both": None, "head": "head", "tail": "tail"}


@dataclass(frozen=True)
class PykeenScorer:
    """A trained PyKEEN model as our :class:`models.kge.evaluation.TripleScorer`."""

    model: Any

    def score_tails(self, heads: torch.Tensor, rels: torch.Tensor) -> torch.Tensor:
        return self.model.score_t(torch.stack([heads, rels], dim=1)).detach()

    def score_heads(self, rels: torch.Tensor, tails: torch.Tensor) -> torch.Tensor:
        return self.model.score_h(torch.stack([rels, tails], dim=1)).detach()


@dataclass
class PykeenRun:
    name: str
    model: Any
    kwargs: dict[str, Any]
    losses: list[float] = field(default_factory=list)
    train_seconds: float = 0.0


def triples_factory(data: TripleSplits) -> Any:
    from pykeen.triples import CoreTriplesFactory

    return CoreTriplesFactory.create(torch.from_numpy(data.get("train")), num_entities=data.num_entities,
                                     num_relations=data.num_relations)


def build_model(name: str, settings: PykeenSettings, factory: Any, seed: int) -> PykeenRun:
    """The untrained model ``name`` with its keyword arguments; a bad value is an InputError naming them."""
    from pykeen.utils import set_random_seed

    cls = resolve_model(name, "kge.models")
    kwargs = settings.kwargs_for(name, model_keywords(cls) - OWN_KEYWORDS)
    set_random_seed(seed)
    try:
        model = cls(triples_factory=factory, random_seed=seed, **kwargs)
    except (TypeError, ValueError, KeyError) as exc:
        raise InputError(f"kge.pykeen.model_kwargs.{name}: PyKEEN's {cls.__name__}({_show(kwargs)}) "
                         f"failed: {exc}") from None
    return PykeenRun(name, model, kwargs)


def _show(kwargs: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={v!r}" for k, v in sorted(kwargs.items()))


def train_model(run: PykeenRun, factory: Any, settings: PykeenSettings, seed: int) -> PykeenRun:
    """Train ``run.model`` in place with PyKEEN's loop; fills ``losses`` and ``train_seconds``."""
    from pykeen.training import LCWATrainingLoop, SLCWATrainingLoop
    from pykeen.utils import set_random_seed

    with deterministic_torch(settings.threads):
        set_random_seed(seed)
        params = run.model.parameters()
        optimizer = (torch.optim.Adam(params, lr=settings.lr) if settings.optimizer == "adam"
                     else torch.optim.Adagrad(params, lr=settings.lr))
        if settings.training_loop == "slcwa":
            loop: Any = SLCWATrainingLoop(model=run.model, triples_factory=factory, optimizer=optimizer,
                                          negative_sampler_kwargs={"num_negs_per_pos": settings.negatives})
        else:
            loop = LCWATrainingLoop(model=run.model, triples_factory=factory, optimizer=optimizer)
        t0 = time.perf_counter()
        losses = loop.train(triples_factory=factory, num_epochs=settings.epochs, batch_size=settings.batch_size,
                            use_tqdm=False, use_tqdm_batch=False, pin_memory=False)
        run.train_seconds = time.perf_counter() - t0
    run.losses = [float(x) for x in (losses or [])]
    if run.losses and not np.isfinite(run.losses[-1]):
        raise FloatingPointError(f"{run.name}: loss became {run.losses[-1]} (lower kge.pykeen.lr)")
    run.model.eval()
    return run


def ours(model: Any, data: TripleSplits, split: str) -> dict[str, Any]:
    """Our evaluator's filtered metrics of ``model`` on ``split``."""
    with torch.no_grad():
        return evaluate(PykeenScorer(model), data, split, EVAL)


def theirs(model: Any, data: TripleSplits, split: str) -> dict[str, Any]:
    """PyKEEN's RankBasedEvaluator on ``split``, filtered by every split, realistic ranks:
    the figures of :func:`ours` (pooled, head, tail)."""
    from pykeen.evaluation import RankBasedEvaluator

    others = [torch.from_numpy(data.get(s)) for s in EVAL.filter_splits if s != split and s in data.splits]
    result = RankBasedEvaluator(filtered=True).evaluate(
        model, torch.from_numpy(data.get(split)), additional_filter_triples=others, use_tqdm=False,
        batch_size=EVAL.batch_size)
    out: dict[str, Any] = {}
    for side, target in _SIDES.items():
        figures = {k: float(result.get_metric(f"{target or 'both'}.realistic.{m}")) for k, m in _PYKEEN_METRICS.items()}
        if target is None:
            out.update(figures)
        else:
            out[side] = figures
    return out


def agreement(a: Mapping[str, Any], b: Mapping[str, Any]) -> float:
    """The largest absolute difference between two evaluations' MRR and Hits@k (pooled, head, tail)."""
    keys = [k for k in _PYKEEN_METRICS if k != "mean_rank"]
    diffs = [abs(float(a[k]) - float(b[k])) for k in keys]
    for side in ("head", "tail"):
        diffs += [abs(float(a[side][k]) - float(b[side][k])) for k in keys]
    return max(diffs)


def entity_vectors(model: Any) -> tuple[np.ndarray, str]:
    """(num_entities, d) float32 rows of the model's first entity representation, and their layout."""
    with torch.no_grad():
        rep = model.entity_representations[0](indices=None).detach()
    flat = rep.reshape(rep.shape[0], -1)
    if flat.is_complex():
        d = flat.shape[1]
        rows = torch.cat([flat.real, flat.imag], dim=1)
        layout = f"[0:{d}] real parts, [{d}:{2 * d}] imaginary parts of the {d} complex coordinates"
    else:
        rows = flat
        layout = (f"the {tuple(rep.shape[1:])} representation flattened" if rep.ndim > 2
                  else f"the {flat.shape[1]} real coordinates")
    return rows.numpy().astype(np.float32), layout


def pykeen_version() -> str:
    require_pykeen()
    import pykeen

    return str(pykeen.get_version())
