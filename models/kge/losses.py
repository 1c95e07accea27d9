"""Losses and regularisers for knowledge-graph embedding (PyKEEN/LibKGE style: small pure functions)."""
from __future__ import annotations

import torch
import torch.nn.functional as F

from kg.errors import InputError
from models.kge.analogy import n3_penalty
from models.kge.config import REGULARIZERS


def softplus_loss(pos: torch.Tensor, neg: torch.Tensor) -> torch.Tensor:
    """Logistic loss of ANALOGY/OpenKE: mean of softplus(-s) over positives and softplus(s) over negatives."""
    return torch.cat([F.softplus(-pos.reshape(-1)), F.softplus(neg.reshape(-1))]).mean()


def cross_entropy_loss(scores: torch.Tensor, targets: torch.Tensor, label_smoothing: float = 0.0) -> torch.Tensor:
    """1-vs-all: softmax cross-entropy of each row of ``scores`` (B, n) against the true entity."""
    return F.cross_entropy(scores, targets, label_smoothing=label_smoothing)


def _total(terms: list[torch.Tensor]) -> torch.Tensor:
    """The terms added up in order (elementwise)."""
    total = terms[0]
    for term in terms[1:]:
        total = total + term
    return total


def regularization(kind: str, factors: list[torch.Tensor]) -> torch.Tensor:
    """Penalty of the factor rows used by a batch (each (B, d)), averaged over the batch.

    ``l2``: Σ squared entries per triple (OpenKE's ANALOGY regulariser);
    ``n3``: Σ cubed moduli per triple (Lacroix et al. 2018, real coordinates by
    absolute value, complex pairs by modulus).
    """
    if kind == "none" or not factors:
        return factors[0].new_zeros(()) if factors else torch.zeros(())
    if kind == "l2":
        return _total([(f ** 2).sum(-1) for f in factors]).mean()
    if kind == "n3":
        return _total([n3_penalty(f) for f in factors]).mean()
    raise InputError(f"unknown regularizer {kind!r} (one of {', '.join(REGULARIZERS)})")
