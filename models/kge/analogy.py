"""ANALOGY (Liu, Wu & Yang, ICML 2017): bilinear scores with normal, commuting relations.

The score of a triple is ``v_hᵀ B_r v_t`` with ``B_r`` block-diagonal: ``d/2`` real
scalars (the DistMult part) followed by ``d/4`` 2×2 blocks ``[[a, −b], [b, a]]``
(the ComplEx part). Such matrices are normal and mutually commute, the paper's
constraint, and the score is computed in the fast factorised form (``O(d)`` per
triple) instead of a dense ``d×d`` product.

Layout of a ``d``-dim row, for entities and relations alike:

* ``[0, d/2)``: the real part (entity coordinates; relation diagonal scalars);
* ``[d/2, d)``: the complex part as ``d/4`` consecutive pairs — for an entity
  ``(x1, x2)`` (real, imaginary), for a relation the block's ``(a, b)``.

So the exported entity vector is the row itself (real part, then complex part) and
``B_r`` is block-diagonal in exactly those coordinates (:func:`dense_relation`).
"""
from __future__ import annotations

import torch
from torch import nn

from models.kge.config import check_dim


class Analogy(nn.Module):
    """Entity and relation embeddings with the ANALOGY score.

    ``num_relations`` is the number of relation *parameters*: with reciprocal
    training (:mod:`models.kge.training`) it is twice the KG's relations.
    """

    def __init__(self, num_entities: int, num_relations: int, dim: int, *, init: str = "xavier",
                 init_scale: float = 1e-3) -> None:
        super().__init__()
        check_dim(dim)
        if num_entities <= 0 or num_relations <= 0:
            raise ValueError(f"need entities and relations, got {num_entities} / {num_relations}")
        self.num_entities = num_entities
        self.num_relations = num_relations
        self.dim = dim
        self.entity = nn.Embedding(num_entities, dim)
        self.relation = nn.Embedding(num_relations, dim)
        self.reset_parameters(init, init_scale)

    def reset_parameters(self, init: str = "xavier", init_scale: float = 1e-3) -> None:
        """Uses the global torch RNG: seed it first (``torch.manual_seed``)."""
        with torch.no_grad():
            for emb in (self.entity, self.relation):
                if init == "xavier":
                    nn.init.xavier_uniform_(emb.weight)
                elif init == "normal":
                    emb.weight.normal_(0.0, 1.0).mul_(init_scale)
                else:
                    raise ValueError(f"unknown init {init!r} (xavier | normal)")

    # ------------------------------------------------------------------ factors
    def _split(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        half = self.dim // 2
        pairs = x[..., half:].unflatten(-1, (self.dim // 4, 2))
        return x[..., :half], pairs[..., 0], pairs[..., 1]

    def _join(self, re: torch.Tensor, c1: torch.Tensor, c2: torch.Tensor) -> torch.Tensor:
        return torch.cat([re, torch.stack([c1, c2], dim=-1).flatten(-2)], dim=-1)

    def left(self, h: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        """``v_hᵀ B_r`` for head vectors ``h`` (…, d) and relation vectors ``r`` (…, d)."""
        h_re, x1, x2 = self._split(h)
        r_re, a, b = self._split(r)
        # (x1, x2) [[a, -b], [b, a]] = (a x1 + b x2, a x2 - b x1)
        return self._join(h_re * r_re, a * x1 + b * x2, a * x2 - b * x1)

    def right(self, r: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """``B_r v_t`` for relation vectors ``r`` (…, d) and tail vectors ``t`` (…, d)."""
        r_re, a, b = self._split(r)
        t_re, y1, y2 = self._split(t)
        # [[a, -b], [b, a]] (y1, y2) = (a y1 - b y2, b y1 + a y2)
        return self._join(r_re * t_re, a * y1 - b * y2, b * y1 + a * y2)

    # ------------------------------------------------------------------ scores
    def score_vectors(self, h: torch.Tensor, r: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Scores of explicit vectors (broadcasting over leading dims)."""
        return (self.left(h, r) * t).sum(-1)

    def score(self, heads: torch.Tensor, rels: torch.Tensor, tails: torch.Tensor) -> torch.Tensor:
        """Scores of id triples (any matching/broadcastable shapes)."""
        return self.score_vectors(self.entity(heads), self.relation(rels), self.entity(tails))

    def score_tails(self, heads: torch.Tensor, rels: torch.Tensor) -> torch.Tensor:
        """(B,) heads and relations -> (B, num_entities) scores of every tail."""
        return self.left(self.entity(heads), self.relation(rels)) @ self.entity.weight.T

    def score_heads(self, rels: torch.Tensor, tails: torch.Tensor) -> torch.Tensor:
        """(B,) relations and tails -> (B, num_entities) scores of every head."""
        return self.right(self.relation(rels), self.entity(tails)) @ self.entity.weight.T

    # ------------------------------------------------------------------ export
    def entity_vectors(self) -> torch.Tensor:
        """(num_entities, d): each row real part then complex part (pairs)."""
        return self.entity.weight.detach().clone()


def dense_relation(r: torch.Tensor) -> torch.Tensor:
    """The explicit ``d×d`` matrix ``B_r`` of a relation row ``r`` (d,) in the row layout."""
    dim = r.shape[-1]
    check_dim(dim)
    half, quarter = dim // 2, dim // 4
    B = torch.zeros(dim, dim, dtype=r.dtype)
    idx = torch.arange(half)
    B[idx, idx] = r[:half]
    pairs = r[half:].reshape(quarter, 2)
    for k in range(quarter):
        a, b = pairs[k]
        i = half + 2 * k
        B[i, i], B[i, i + 1] = a, -b
        B[i + 1, i], B[i + 1, i + 1] = b, a
    return B


def n3_penalty(x: torch.Tensor) -> torch.Tensor:
    """Nuclear 3-norm terms of factor rows (Lacroix et al. 2018): ``Σ |x_real|³ + Σ |x_pair|³``.

    Real coordinates count with their absolute value, each complex pair with its
    modulus. Returns one value per row.
    """
    dim = x.shape[-1]
    half = dim // 2
    pairs = x[..., half:].unflatten(-1, (dim // 4, 2))
    modulus = torch.sqrt((pairs ** 2).sum(-1) + 1e-18)
    return x[..., :half].abs().pow(3).sum(-1) + modulus.pow(3).sum(-1)

