"""The benchmark summary on a synthetic episode table with a known structure: the
floor pooled from its seeds, the gains against it, the headroom decomposition, Holm
beside every p, the test and val scene groups, the roles read back."""
import numpy as np
import pandas as pd
import pytest

from nav_eval.benchmark.stats import holm
from nav_eval.benchmark.summary import BenchmarkConfig, Roles, benchmark_summary, headline_metrics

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


def test_a_retrained_model_is_its_seeds_pooled_per_episode() -> None:
    """A model played once per training seed on the same episodes: the pooled agent's
    episode value is the mean over its seeds, the seeds' spread is shown, its interval
    covers scenes and seeds (no narrower than the scene-only interval of its pooled
    values when the seeds differ), and the tests stay on the scenes."""
    df, splits = episodes(2)
    good = df[df["embedding"] == "good"]
    shifted = [good.assign(embedding=f"good-seed{s}", spl=np.clip(good["spl"] + d, 0, 1))
               for s, d in ((34, -0.08), (35, 0.05))]
    df = pd.concat([df, *shifted], ignore_index=True)
    roles = Roles(("good", "poor"), {"good": "inverted-good", "poor": "inverted-poor"}, floor_seeds=SEEDS,
                  model_seeds={"good": ("good", "good-seed34", "good-seed35")})
    assert roles.agents() == ROLES.agents() and roles.comparisons() == ROLES.comparisons()
    assert set(roles.played()) == set(ROLES.played()) | {"good-seed34", "good-seed35"}
    bench = benchmark_summary(df, roles, {"objectnav": "metres"}, BenchmarkConfig(permutation_samples=500), {},
                              splits)
    s = bench["protocols"]["objectnav"]["sets"]["hard"]
    plain = benchmark_summary(df[~df["embedding"].str.contains("-seed")], ROLES, {"objectnav": "metres"},
                              BenchmarkConfig(permutation_samples=500), {}, splits)["protocols"]["objectnav"]
    rows = df[df["stratum"] == "hard"]
    per_episode = rows[rows["embedding"].isin(roles.model_seeds["good"])].groupby(["scene", "query", "draw"])["spl"]
    pooled = per_episode.mean().groupby(level="scene").mean().mean()
    assert s["agents"]["good"]["SPL"] == pytest.approx(pooled)
    spread = s["model_seeds"]["good"]
    assert set(spread["SPL"]) == {"good", "good-seed34", "good-seed35"} and s["agents"]["good"]["seeds"] == 3
    assert spread["SPL"]["good"] == pytest.approx(plain["sets"]["hard"]["agents"]["good"]["SPL"])
    assert spread["SPL_min"] < s["agents"]["good"]["SPL"] < spread["SPL_max"] and spread["SPL_sd"] > 0.03
    lo, hi = s["agents"]["good"]["SPL_ci"]
    plo, phi = plain["sets"]["hard"]["agents"]["good"]["SPL_ci"]
    assert hi - lo > phi - plo
    # every other agent as without the seeds; a comparison with the model carries its seeds
    assert s["agents"]["poor"] == plain["sets"]["hard"]["agents"]["poor"]
    c = next(c for c in s["comparisons"] if (c["a"], c["b"]) == ("good", "poor"))
    assert c["SPL_diff"] == pytest.approx(c["scene_mean_diff"]) and c["SPL_diff_ci"][0] < c["SPL_diff"]
    assert Roles.from_dict(bench["roles"]) == roles and "model_seeds" not in ROLES.as_dict()
    assert "interval_seeds" in bench and "interval_seeds" not in benchmark_summary(
        df[~df["embedding"].str.contains("-seed")], ROLES, {}, BenchmarkConfig(permutation_samples=50), {})
