"""The benchmark summary on a synthetic episode table with a known structure: the
floor pooled from its seeds, the gains against it, the headroom decomposition, Holm
beside every p, the test and val scene groups, the roles read back."""
import numpy as np
import pandas as pd
import pytest

from nav_eval.benchmark import BenchmarkConfig, Roles, benchmark_summary, headline_metrics
from nav_eval.stats import holm

SEEDS = ("fixed-random-s0", "fixed-random-s1", "fixed-random-s2")
ROLES = Roles(("good", "poor"), {"good": "inverted-good", "poor": "inverted-poor"}, floor_seeds=SEEDS)
MEAN = {"good": 0.65, "poor": 0.56, "inverted-good": 0.45, "inverted-poor": 0.55, "cooccurrence-prior": 0.6,
        "random": 0.40, "type-oracle-prior": 0.70, "scene-oracle-prior": 0.90, "oracle": 1.0,
        "fixed-random-s0": 0.53, "fixed-random-s1": 0.55, "fixed-random-s2": 0.57}


def episodes(seed: int = 0) -> tuple[pd.DataFrame, dict[str, str]]:
    rng = np.random.default_rng(seed)
    rows = []
    splits = {f"S{s:02d}": ("test" if s < 12 else "val") for s in range(20)}
    for scene in splits:
        n = int(rng.integers(5, 60))
        effect = rng.normal(0, 0.05)
        for agent, mu in MEAN.items():
            spl = np.clip(mu + effect + rng.normal(0, 0.1, n), 0, 1) if agent != "oracle" else np.ones(n)
            for k in range(n):
                rows.append((scene, f"Q{k % 7}", k, agent, "objectnav", bool(spl[k] > 0), float(spl[k]),
                             "base" if k % 3 else "hard_extra", "hard"))
    cols = ["scene", "query", "draw", "embedding", "protocol", "success", "spl", "episode_set", "stratum"]
    return pd.DataFrame(rows, columns=cols), splits


def test_floor_gains_headroom_and_holm() -> None:
    df, splits = episodes()
    bench = benchmark_summary(df, ROLES, {"objectnav": "metres"}, BenchmarkConfig(permutation_samples=2000), {},
                              splits)
    assert bench["scene_groups"] == ["test", "val"] and bench["headline_split"] == "test"
    proto = bench["protocols"]["objectnav"]
    s = proto["sets"]["hard"]
    agents = s["agents"]
    assert set(agents) == set(MEAN) - set(SEEDS) | {"fixed-random"}
    # the floor: every episode's value the mean over the seeds; its spread shown
    assert agents["fixed-random"]["SPL"] == pytest.approx(np.mean(list(s["floor_seeds"]["SPL"].values())))
    assert s["floor_seeds"]["SPL_min"] < agents["fixed-random"]["SPL"] < s["floor_seeds"]["SPL_max"]
    assert agents["fixed-random"]["prior_gain"] == 0 and agents["scene-oracle-prior"]["prior_gain"] == 1
    assert agents["type-oracle-prior"]["static_gain"] == 1 and agents["random"]["prior_gain"] < 0
    good = agents["good"]
    assert good["prior_gain_ci"][0] < good["prior_gain"] < good["prior_gain_ci"][1]
    assert good["generalisation_gap"] == pytest.approx(agents["type-oracle-prior"]["SPL"] - good["SPL"])
    assert s["context_gap"] == pytest.approx(agents["scene-oracle-prior"]["SPL"] - agents["type-oracle-prior"]["SPL"])
    # every p beside its Holm value over the set's family
    raw = [c["sign_flip_p"] for c in s["comparisons"]]
    assert [c["sign_flip_p_holm"] for c in s["comparisons"]] == holm(raw)
    assert s["holm_family_size"] == len(raw) == len(ROLES.comparisons())
    kinds = {(c["a"], c["b"]): c["kind"] for c in s["comparisons"]}
    assert kinds[("good", "fixed-random")] == "floor" and kinds[("fixed-random", "random")] == "consistency"
    assert kinds[("type-oracle-prior", "good")] == "generalisation gap"
    # the estimand: SPL_diff is the mean of per-scene mean differences, as the tests
    c = next(c for c in s["comparisons"] if (c["a"], c["b"]) == ("good", "poor"))
    assert c["SPL_diff"] == pytest.approx(c["scene_mean_diff"])
    assert c["SPL_diff_ci"][0] < c["SPL_diff"] < c["SPL_diff_ci"][1]
    # the groups: the test and val scenes apart, the headline on test
    test = proto["splits"]["test"]
    assert test["scenes"] == sorted(n for n, g in splits.items() if g == "test")
    assert test["sets"]["hard"]["scenes"] == 12 and proto["splits"]["val"]["sets"]["hard"]["scenes"] == 8
    m = headline_metrics(bench)
    assert m["scene_group"] == "test" and m["episodes"] == test["sets"]["hard"]["episodes"]
    assert m["SPL_floor"] == test["sets"]["hard"]["agents"]["fixed-random"]["SPL"]
    assert set(m["above_floor_p_holm"]) == set(m["prior_gain"]) == {"good", "poor", "cooccurrence-prior"}
    assert "SPL" not in m and "static_gain" not in m  # the headline; summary.json has the rest
    assert Roles.from_dict(bench["roles"]) == ROLES


def test_without_floor_seeds_the_per_scan_random_is_the_floor() -> None:
    df, splits = episodes(1)
    roles = Roles(("good",), {"good": "inverted-good"}, static_ceiling=None)
    df = df[df["embedding"].isin(roles.played())]
    s = benchmark_summary(df, roles, {}, BenchmarkConfig(permutation_samples=500), {})["protocols"]["objectnav"]
    assert roles.floor == "random" and s["sets"]["hard"]["agents"]["random"]["prior_gain"] == 0
    assert "static_headroom" not in s["sets"]["hard"] and s["splits"] == {}
