"""ANALOGY's factorised score against the explicit bilinear form v_hᵀ B_r v_t."""
from __future__ import annotations

import pytest
import torch

from models.kge.analogy import Analogy, dense_relation, n3_penalty
from models.kge.config import check_dim


@pytest.fixture()
def model() -> Analogy:
    torch.manual_seed(0)
    m = Analogy(num_entities=13, num_relations=4, dim=12, init="normal", init_scale=1.0)
    return m.double()


def test_fast_score_equals_dense_bilinear_form(model: Analogy) -> None:
    E, Rw = model.entity.weight.detach(), model.relation.weight.detach()
    for r in range(model.num_relations):
        B = dense_relation(Rw[r])
        dense = E @ B @ E.T  # (n, n): dense[h, t] = v_h^T B_r v_t
        heads = torch.arange(13).repeat_interleave(13)
        tails = torch.arange(13).repeat(13)
        fast = model.score(heads, torch.full_like(heads, r), tails).detach().reshape(13, 13)
        torch.testing.assert_close(fast, dense, rtol=1e-10, atol=1e-10)
        rel = torch.full((13,), r)
        torch.testing.assert_close(model.score_tails(torch.arange(13), rel).detach(), dense)
        torch.testing.assert_close(model.score_heads(rel, torch.arange(13)).detach(), dense.T)
        # left / right are the row vector v_h^T B_r and the column B_r v_t
        torch.testing.assert_close(model.left(E, Rw[r].expand_as(E)).detach(), E @ B)
        torch.testing.assert_close(model.right(Rw[r].expand_as(E), E).detach(), (B @ E.T).T)


def test_dense_relations_are_block_diagonal_normal_and_commute(model: Analogy) -> None:
    Rw = model.relation.weight.detach()
    mats = [dense_relation(Rw[r]) for r in range(model.num_relations)]
    d, half = model.dim, model.dim // 2
    allowed = torch.zeros(d, d, dtype=torch.bool)
    allowed[range(half), range(half)] = True
    for k in range(half, d, 2):
        allowed[k : k + 2, k : k + 2] = True
    for B in mats:
        assert torch.count_nonzero(B[~allowed]) == 0
        assert torch.count_nonzero(B[allowed]) > 0
        torch.testing.assert_close(B @ B.T, B.T @ B)  # normal
        assert not torch.allclose(B, B.T)  # the 2x2 blocks make it non-symmetric (ComplEx part)
    for A in mats:
        for B in mats:
            torch.testing.assert_close(A @ B, B @ A)  # commuting family


def test_a_generic_matrix_would_fail_the_checks() -> None:
    """The normality/commutation checks above can fail: a random dense matrix breaks both."""
    torch.manual_seed(1)
    A, B = torch.randn(8, 8, dtype=torch.float64), torch.randn(8, 8, dtype=torch.float64)
    assert not torch.allclose(A @ A.T, A.T @ A)
    assert not torch.allclose(A @ B, B @ A)


def test_score_is_asymmetric_through_the_complex_part(model: Analogy) -> None:
    h, t = torch.tensor([1]), torch.tensor([5])
    r = torch.tensor([2])
    assert not torch.allclose(model.score(h, r, t), model.score(t, r, h))
    # With only the real (DistMult) part it is symmetric.
    with torch.no_grad():
        model.relation.weight[2, model.dim // 2 :] = 0
    torch.testing.assert_close(model.score(h, r, t), model.score(t, r, h))


def test_n3_penalty_uses_abs_for_real_and_modulus_for_pairs() -> None:
    x = torch.tensor([[1.0, -2.0, 3.0, 4.0], [0.0, 0.0, -1.0, 0.0]], dtype=torch.float64)
    # d = 4: real [1, -2] -> 1 + 8; pair (3, 4) modulus 5 -> 125
    torch.testing.assert_close(n3_penalty(x), torch.tensor([134.0, 1.0], dtype=torch.float64))


@pytest.mark.parametrize("dim", [0, 6, 10, -4])
def test_dim_must_be_multiple_of_four(dim: int) -> None:
    with pytest.raises(ValueError, match="multiple of 4"):
        check_dim(dim)
    with pytest.raises(ValueError, match="multiple of 4"):
        Analogy(5, 2, dim)
