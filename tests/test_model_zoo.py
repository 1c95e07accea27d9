"""benchmarks/model_zoo.py's pure parts: the exact Spearman test, the node2vec choice on
the val scenes, and the paired comparison read from nav_eval's summary with its sign."""
from __future__ import annotations

import itertools
import sys
from pathlib import Path
from typing import Any

import pytest
from scipy.stats import spearmanr

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import model_zoo  # noqa: E402


def _bench(val: dict[str, float], comparisons: list[dict[str, Any]]) -> dict[str, Any]:
    def agents(gains: dict[str, float]) -> dict[str, Any]:
        return {name: {"prior_gain": g} for name, g in gains.items()}

    test = {"agents": agents({k: -v for k, v in val.items()}), "comparisons": comparisons, "holm_family_size": 7}
    return {"headline_split": "test", "protocols": {"objectnav": {"splits": {
        "val": {"sets": {"hard": {"agents": agents(val), "comparisons": []}}},
        "test": {"sets": {"hard": test}}}}}}


def test_spearman_is_scipys_rho_with_the_exact_permutation_p() -> None:
    x, y = [0.31, 0.28, 0.27, 0.21, 0.11], [0.05, 0.12, 0.12, 0.14, -0.01]
    rho, p = model_zoo.spearman(x, y)
    assert rho == pytest.approx(spearmanr(x, y).statistic)
    perms = [spearmanr(x, q).statistic for q in itertools.permutations(y)]
    assert p == pytest.approx(sum(abs(r) >= abs(rho) - 1e-12 for r in perms) / len(perms))
    assert model_zoo.spearman([1, 2, 3, 4], [1, 2, 3, 4]) == pytest.approx((1.0, 2 / 24))


def test_node2vec_is_chosen_on_val_and_compared_on_test_with_its_sign() -> None:
    grid = model_zoo.parse_grid("0.25:4, 4:0.25")
    assert grid == ((0.25, 4.0), (4.0, 0.25)) and model_zoo.parse_grid("") == ()
    names = [model_zoo.node2vec_name(p, q) for p, q in grid]
    assert names == ["node2vec-p0.25-q4", "node2vec-p4-q0.25"]
    # on test the val winner is the worse one: the choice must not look at test
    bench = _bench({names[0]: 0.02, names[1]: 0.09, "deepwalk": 0.04}, [
        {"a": "deepwalk", "b": names[1], "kind": "embeddings", "scene_mean_diff": 0.04, "SPL_diff_ci": [0.01, 0.07],
         "scenes_a_better": 12, "scenes_b_better": 6, "scenes": 18, "sign_flip_p": 0.03, "sign_flip_p_holm": 0.2}])
    chosen = model_zoo.choose_node2vec(bench, grid)
    assert chosen is not None and (chosen["p"], chosen["q"]) == (4.0, 0.25)
    assert chosen["deepwalk_val_prior_gain"] == 0.04
    c = model_zoo.comparison(bench, chosen["name"], "deepwalk")
    assert c is not None and c["SPL_diff"] == -0.04 and c["SPL_diff_ci"] == [-0.07, -0.01]
    assert c["scenes_a_better"] == 6 and c["sign_flip_p_holm"] == 0.2 and c["holm_family_size"] == 7
    assert model_zoo.choose_node2vec(bench, ()) is None
