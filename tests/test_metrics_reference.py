"""The paper's released per-episode results reproduce its living-room SPL."""
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from nav_eval.core.metrics import aggregate, bucket_of, read_reference_results, spl_terms, summarize

PAPER_LIVING_ROOM = {  # Table 1: SR / SPL, SPL by l bucket (successful episodes only)
    "graph": (0.692, (0.777, 0.698, 0.693)),
    "robocse": (0.686, (0.766, 0.692, 0.614)),
    "fasttext": (0.682, (0.774, 0.727, 0.619)),
    "word2vec": (0.666, (0.793, 0.708, 0.596)),
}


@pytest.fixture(scope="module")
def reference(shared_data: Path) -> pd.DataFrame:
    return read_reference_results(shared_data / "spatialembeddings" / "results_Livingroom.csv")


def test_reference_csv_accounting(reference: pd.DataFrame) -> None:
    assert set(reference["embedding"]) == set(PAPER_LIVING_ROOM)
    # absent queries (-1) are excluded; -2 / -3 count as failures with SPL 0
    for emb, (spl, buckets) in PAPER_LIVING_ROOM.items():
        m = aggregate(reference[reference["embedding"] == emb], samples=200)
        assert abs(m["SPL"] - spl) <= 0.002, (emb, m["SPL"])
        got = [m["SPL_by_l_successful_only"][k]["SPL_successful"] for k in ("l<10", "10<=l<20", "l>=20")]
        assert np.allclose(got, buckets, atol=0.002), (emb, got)
        assert m["SPL_ci"][0] < m["SPL"] < m["SPL_ci"][1]
        assert m["excluded"] == (reference[reference["embedding"] == emb]["reason"] == "absent").sum() > 0


def test_counting_absent_as_failure_breaks_the_match(reference: pd.DataFrame) -> None:
    d = reference[reference["embedding"] == "graph"]
    terms = spl_terms(d["success"].to_numpy(bool), d["p"].fillna(0).to_numpy(), d["l"].fillna(0).to_numpy())
    assert abs(terms.mean() - 0.692) > 0.1


def test_spl_terms_and_buckets() -> None:
    s = np.array([True, True, False, True])
    p = np.array([12.0, 3.0, 5.0, 0.0])
    l = np.array([6.0, 6.0, 5.0, 0.0])
    assert np.allclose(spl_terms(s, p, l), [0.5, 1.0, 0.0, 1.0])
    assert list(bucket_of(np.array([9, 10, 19.5, 20, 25]))) == [0, 1, 1, 2, 2]
    assert list(bucket_of(np.array([2.4, 2.5, 5.0]), unit=0.25)) == [0, 1, 2]


def test_summary_paired_against_best_language(reference: pd.DataFrame) -> None:
    s = summarize(reference, units={"seed": 1.0}, samples=200)
    proto = s["protocols"]["seed"]
    assert proto["best_language_baseline"] == "fasttext"  # 0.6825 > 0.6669
    t = proto["paired_vs_best_language"]["graph"]
    assert t["episodes"] == 759
    assert abs(t["SPL_diff"] - (0.69266 - 0.68255)) < 1e-3
    assert 0.0 <= t["wilcoxon_p"] <= 1.0
    assert "LivingRoom" in proto["agents"]["graph"]


def test_wilcoxon_matches_scipy() -> None:
    from scipy.stats import wilcoxon

    from nav_eval.core.metrics import wilcoxon_p

    rng = np.random.default_rng(0)
    a = np.round(rng.random(300), 2)
    b = np.where(rng.random(300) < 0.3, a, np.round(rng.random(300), 2))  # ties and zeros
    ref = wilcoxon(a, b, zero_method="zsplit", correction=False, method="approx").pvalue
    assert wilcoxon_p(a - b) == pytest.approx(ref, rel=1e-6)


def test_binary_bootstrap_interval_is_the_resampling_one() -> None:
    from nav_eval.core.metrics import bootstrap_ci

    v = (np.arange(400) % 5 == 0).astype(float)  # SR 0.2
    lo, hi = bootstrap_ci(v, 4000, 0.95, np.random.default_rng(1))
    half = 1.96 * np.sqrt(0.2 * 0.8 / 400)
    assert lo == pytest.approx(0.2 - half, abs=0.01) and hi == pytest.approx(0.2 + half, abs=0.01)
