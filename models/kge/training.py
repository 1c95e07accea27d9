"""Training loop for ANALOGY: mini-batches, early stopping on validation MRR, best-model checkpoint.

Two training protocols, chosen by ``TrainConfig.loss``:

* ``softplus`` — the ANALOGY paper / RoboCSE / OpenKE protocol: each positive
  gets ``negatives`` corruptions (head or tail replaced by a uniform entity),
  logistic loss;
* ``cross_entropy`` — 1-vs-all (LibKGE's "KvsAll"/"1vsAll", Lacroix et al. 2018):
  every triple scores all entities as tails (and as heads) with a softmax
  cross-entropy against the true one; best with N3 and reciprocal relations.

Seeded and deterministic on CPU: the initialisation uses ``torch.manual_seed(seed)``,
shuffling and negatives a private ``torch.Generator``, and deterministic
algorithms are switched on for the duration of :func:`train`.
"""
from __future__ import annotations

import copy
import logging
import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from models.kge.analogy import Analogy
from models.kge.config import TrainConfig
from models.kge.data import TripleSplits, sample_negatives, with_reciprocals
from models.kge.evaluation import ReciprocalScorer, TripleScorer, build_filter, evaluate
from models.kge.losses import cross_entropy_loss, regularization, softplus_loss

log = logging.getLogger(__name__)

#: Negative sampling scores all entities with one GEMM (then gathers the sampled ones)
#: when there are at most this many entities per negative: faster on small KGs, same numbers.
DENSE_NEGATIVES_FACTOR = 32


@dataclass
class TrainResult:
    model: Analogy
    scorer: TripleScorer
    config: TrainConfig
    best_epoch: int
    epochs_run: int
    best_valid: dict[str, Any]
    history: list[dict[str, float]] = field(default_factory=list)
    #: Wall time spent in training steps only (no evaluation).
    train_seconds: float = 0.0
    eval_seconds: float = 0.0
    #: Positive (KG) triples processed by training steps.
    triples_seen: int = 0
    #: Wall time of each epoch's training steps (no evaluation).
    epoch_seconds: list[float] = field(default_factory=list)

    @property
    def triples_per_second(self) -> float:
        return self.triples_seen / self.train_seconds if self.train_seconds > 0 else float("nan")


def make_scorer(model: Analogy, config: TrainConfig, num_relations: int) -> TripleScorer:
    return ReciprocalScorer(model, num_relations) if config.reciprocal else model


def _optimizer(model: torch.nn.Module, config: TrainConfig) -> torch.optim.Optimizer:
    if config.optimizer == "adagrad":
        return torch.optim.Adagrad(model.parameters(), lr=config.lr)
    return torch.optim.Adam(model.parameters(), lr=config.lr)


def _step_softplus(model: Analogy, batch: torch.Tensor, config: TrainConfig, gen: torch.Generator) -> torch.Tensor:
    """Logistic loss with negative sampling, in factorised form.

    A corrupted tail scores ``(v_hᵀ B_r) · v_e`` and a corrupted head ``v_e · (B_r v_t)``:
    the two query vectors are computed once per positive and the negatives' rows
    multiply them in one batched matmul (the same numbers as scoring the corrupted
    triples one by one, see tests).
    """
    ents, head = sample_negatives(len(batch), config.negatives, model.num_entities, gen, tails_only=config.reciprocal)
    h = model.entity(batch[:, 0])
    r = model.relation(batch[:, 1])
    t = model.entity(batch[:, 2])
    q_tail = model.left(h, r)  # scores any tail e as q_tail . e
    pos = (q_tail * t).sum(-1)
    # (B, d, 1|2): the tail query, and the head query unless heads are predicted as inverse tails
    queries = q_tail.unsqueeze(-1) if config.reciprocal else torch.stack([q_tail, model.right(r, t)], dim=-1)
    if model.num_entities <= DENSE_NEGATIVES_FACTOR * config.negatives:
        # Few entities: score every entity in one GEMM, then pick the sampled ones.
        per = queries.transpose(1, 2) @ model.entity.weight.T  # (B, 1|2, n)
        both = per.gather(2, ents.unsqueeze(1).expand(-1, per.shape[1], -1)).transpose(1, 2)  # (B, k, 1|2)
    else:
        both = torch.bmm(model.entity(ents), queries)  # (B, k, 1|2)
    negs = both[..., 0] if config.reciprocal else torch.where(head, both[..., 1], both[..., 0])
    return softplus_loss(pos, negs) + config.reg_weight * regularization(config.regularizer, [h, r, t])


def _step_cross_entropy(model: Analogy, batch: torch.Tensor, config: TrainConfig, num_relations: int) -> torch.Tensor:
    hi, ri, ti = batch[:, 0], batch[:, 1], batch[:, 2]
    h, r, t = model.entity(hi), model.relation(ri), model.entity(ti)
    all_e = model.entity.weight
    tail_scores = model.left(h, r) @ all_e.T
    factors = [h, r, t]
    if config.reciprocal:
        r_inv = model.relation(ri + num_relations)
        head_scores = model.left(t, r_inv) @ all_e.T
        factors.append(r_inv)
    else:
        head_scores = model.right(r, t) @ all_e.T
    loss = 0.5 * (
        cross_entropy_loss(tail_scores, ti, config.label_smoothing)
        + cross_entropy_loss(head_scores, hi, config.label_smoothing)
    )
    return loss + config.reg_weight * regularization(config.regularizer, factors)


@contextmanager
def deterministic_torch(threads: int) -> Iterator[None]:
    """Run the body with ``threads`` torch threads and deterministic algorithms, then
    restore the caller's settings (thread count, deterministic mode, memory filling)."""
    prev_threads = torch.get_num_threads()
    prev_det = torch.are_deterministic_algorithms_enabled()
    prev_fill = torch.utils.deterministic.fill_uninitialized_memory  # type: ignore[attr-defined]
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    # Deterministic mode would also NaN-fill every new tensor: pure overhead here.
    torch.utils.deterministic.fill_uninitialized_memory = False  # type: ignore[attr-defined]
    try:
        yield
    finally:
        torch.set_num_threads(prev_threads)
        torch.use_deterministic_algorithms(prev_det)
        torch.utils.deterministic.fill_uninitialized_memory = prev_fill  # type: ignore[attr-defined]


class EarlyStopping:
    """Tracks validation MRR: keeps the best model state and says when ``patience``
    evaluations in a row brought no improvement."""

    def __init__(self, patience: int) -> None:
        self.patience = patience
        self.best_mrr = -math.inf
        self.best_epoch = 0
        self.best_metrics: dict[str, Any] = {}
        self.best_state: dict[str, torch.Tensor] | None = None
        self.bad_evals = 0

    def update(self, epoch: int, metrics: dict[str, Any], model: torch.nn.Module) -> None:
        """Record one evaluation (``metrics["mrr"]``) of ``model`` after ``epoch``."""
        if metrics["mrr"] > self.best_mrr:
            self.best_mrr, self.best_epoch, self.best_metrics, self.bad_evals = metrics["mrr"], epoch, metrics, 0
            self.best_state = copy.deepcopy(model.state_dict())
        else:
            self.bad_evals += 1

    @property
    def should_stop(self) -> bool:
        return self.bad_evals >= self.patience


def _train_epoch(model: Analogy, optimizer: torch.optim.Optimizer, triples: torch.Tensor, config: TrainConfig,
                 gen: torch.Generator, num_relations: int) -> tuple[float, int]:
    """One pass over the shuffled training triples: (summed batch losses, batches)."""
    model.train()
    perm = torch.randperm(len(triples), generator=gen)
    total, nb = 0.0, 0
    for start in range(0, len(perm), config.batch_size):
        batch = triples[perm[start : start + config.batch_size]]
        if config.loss == "softplus":
            loss = _step_softplus(model, batch, config, gen)
        else:
            loss = _step_cross_entropy(model, batch, config, num_relations)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        total += float(loss.detach())
        nb += 1
    return total, nb


def save_checkpoint(path: Path, model: Analogy, config: TrainConfig, best_epoch: int) -> None:
    """The model's state with its config, for :func:`load_checkpoint`."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": model.state_dict(), "config": config.to_dict(), "best_epoch": best_epoch}, path)


def train(
    data: TripleSplits,
    config: TrainConfig = TrainConfig(),
    *,
    valid_split: str | None = "valid",
    checkpoint: Path | None = None,
    progress: bool = True,
) -> TrainResult:
    """Train on ``data.splits["train"]``, early-stop on filtered MRR of ``valid_split``.

    Evaluates every ``eval_every`` epochs and after the last one; stops after
    ``patience`` evaluations without improvement; returns the best model (its
    state is also saved to ``checkpoint`` when given). Without a validation split
    (``valid_split=None`` or absent/empty) it trains all epochs and keeps the last.
    """
    with deterministic_torch(config.threads):
        return _train(data, config, valid_split, checkpoint, progress)


def _train(data: TripleSplits, config: TrainConfig, valid_split: str | None, checkpoint: Path | None,
           progress: bool) -> TrainResult:
    from tqdm.auto import tqdm

    R = data.num_relations
    torch.manual_seed(config.seed)
    model = Analogy(data.num_entities, 2 * R if config.reciprocal else R, config.dim, init=config.init,
                    init_scale=config.init_scale)
    scorer = make_scorer(model, config, R)
    gen = torch.Generator().manual_seed(config.seed)
    optimizer = _optimizer(model, config)

    base = data.get("train")
    train_np = with_reciprocals(base, R) if (config.reciprocal and config.loss == "softplus") else base
    train_t = torch.from_numpy(train_np)
    if valid_split is not None and (valid_split not in data.splits or len(data.splits[valid_split]) == 0):
        valid_split = None
    eval_cfg = config.eval_config()
    filt = build_filter(data, eval_cfg.filter_splits) if valid_split is not None else None

    stopping = EarlyStopping(config.patience)
    history: list[dict[str, float]] = []
    epoch_times: list[float] = []
    train_s = eval_s = 0.0
    seen = 0
    last_mrr = float("nan")
    # No explicit disable=False: the CLI's policy (a terminal, not -q: TQDM_DISABLE) decides.
    bar = tqdm(range(1, config.epochs + 1), desc="analogy", unit="epoch", leave=False,
               **({} if progress else {"disable": True}))
    epoch = 0
    for epoch in bar:
        t0 = time.perf_counter()
        total, nb = _train_epoch(model, optimizer, train_t, config, gen, R)
        if not math.isfinite(total):
            raise FloatingPointError(f"analogy: loss became {total} at epoch {epoch} (lower lr or reg_weight)")
        epoch_times.append(time.perf_counter() - t0)
        train_s += epoch_times[-1]
        seen += len(train_t)
        record = {"epoch": epoch, "loss": total / max(nb, 1)}
        if valid_split is not None and (epoch % config.eval_every == 0 or epoch == config.epochs):
            t1 = time.perf_counter()
            model.eval()
            metrics = evaluate(scorer, data, valid_split, eval_cfg, filt)
            eval_s += time.perf_counter() - t1
            last_mrr = metrics["mrr"]
            record["valid_mrr"] = last_mrr
            stopping.update(epoch, metrics, model)
        history.append(record)
        bar.set_postfix(loss=f"{record['loss']:.4f}", valid_mrr=f"{last_mrr:.4f}")
        if valid_split is not None and stopping.should_stop:
            log.info("analogy: early stop at epoch %d (best valid MRR %.4f at epoch %d)",
                     epoch, stopping.best_mrr, stopping.best_epoch)
            break
    bar.close()
    if stopping.best_state is not None:
        model.load_state_dict(stopping.best_state)
        best_epoch = stopping.best_epoch
    else:
        best_epoch = epoch
    model.eval()
    if checkpoint is not None:
        save_checkpoint(checkpoint, model, config, best_epoch)
    return TrainResult(model, scorer, config, best_epoch, epoch, stopping.best_metrics, history, train_s, eval_s, seen,
                       epoch_times)


def load_checkpoint(path: Path, num_entities: int, num_relations: int) -> tuple[Analogy, TrainConfig]:
    """Rebuild the model saved by :func:`train` (``num_relations`` of the KG, not doubled)."""
    blob = torch.load(path, map_location="cpu", weights_only=True)
    config = TrainConfig.from_mapping(blob["config"])
    model = Analogy(num_entities, 2 * num_relations if config.reciprocal else num_relations, config.dim)
    model.load_state_dict(blob["state_dict"])
    model.eval()
    return model, config


def entity_matrix(result: TrainResult) -> np.ndarray:
    """(num_entities, d) float32 rows: real part then complex part."""
    return result.model.entity_vectors().numpy().astype(np.float32)
