"""Scene-clustered statistics on synthetic two-level data with a known truth."""
import numpy as np
import pytest

from nav_eval.benchmark.stats import (
    SceneBootstrap,
    SceneMeans,
    episode_normal_ci,
    holm,
    min_detectable_difference,
    prior_gain,
    sign_flip_p,
    wilcoxon_p,
)


def two_level(rng: np.random.Generator, scenes: int = 40, mu: float = 0.5, between_sd: float = 0.12,
              within_sd: float = 0.3) -> tuple[np.ndarray, list[str]]:
    """Episodes y = mu + u_scene + e, u ~ N(0, between_sd^2), e ~ N(0, within_sd^2),
    with 30..200 episodes per scene (unequal clusters, as the real scenes)."""
    sizes = rng.integers(30, 200, size=scenes)
    u = rng.normal(0.0, between_sd, size=scenes)
    values = np.concatenate([mu + u[s] + rng.normal(0.0, within_sd, size=n) for s, n in enumerate(sizes)])
    labels = [f"S{s:02d}" for s, n in enumerate(sizes) for _ in range(n)]
    return values, labels


def test_clustered_bootstrap_covers_the_truth_at_the_nominal_rate() -> None:
    reps, hit, hit_iid = 300, 0, 0
    for seed in range(reps):
        rng = np.random.default_rng(seed)
        y, scenes = two_level(rng)
        lo, hi = SceneBootstrap(scenes, 1000, rng, 0.95).mean_ci(y)
        elo, ehi = episode_normal_ci(y, 0.95)
        assert lo is not None and hi is not None and elo is not None and ehi is not None
        hit += lo <= 0.5 <= hi
        hit_iid += elo <= 0.5 <= ehi
    # 95% nominal; the percentile cluster bootstrap with 40 scenes runs a little under
    # (by about sqrt((S-1)/S) in width); the binomial sd of 300 repeats is 0.013
    assert 0.90 <= hit / reps <= 0.985
    # the per-episode interval ignores the between-scene variance and badly under-covers
    assert hit_iid / reps < 0.6


#: episodes per scene of the benchmark's headline set (hard stratum, objectnav) on the
#: 33 unseen scenes that have one, as the pipeline's real run plays them
REAL_HARD_SIZES = (110, 124, 77, 42, 125, 123, 107, 65, 91, 72, 128, 132, 153, 28, 69, 31, 90, 6, 111, 26, 99, 123,
                   82, 121, 152, 93, 74, 65, 124, 5, 14, 40, 72)


def two_level_sizes(rng: np.random.Generator, sizes: tuple[int, ...], mu: float, between_sd: float,
                    within_sd: float) -> tuple[np.ndarray, list[str], np.ndarray]:
    """y = mu + u_scene + e with the given episodes per scene; also the scene effects."""
    u = rng.normal(0.0, between_sd, size=len(sizes))
    values = np.concatenate([mu + u[s] + rng.normal(0.0, within_sd, size=n) for s, n in enumerate(sizes)])
    return values, [f"S{s:02d}" for s, n in enumerate(sizes) for _ in range(n)], u


@pytest.mark.slow
def test_scene_mean_interval_covers_the_estimand_with_the_real_scene_sizes() -> None:
    """The benchmark's estimand is the mean over scenes of per-scene means; its t
    interval covers the truth (mu, the mean of the scene-level distribution) at >= 0.94,
    where the percentile cluster bootstrap of the episode-weighted mean covers less."""
    reps, hit, hit_ratio = 1500, 0, 0
    for seed in range(reps):
        rng = np.random.default_rng(1000 + seed)
        y, scenes, _ = two_level_sizes(rng, REAL_HARD_SIZES, 0.5, 0.12, 0.3)
        sm = SceneMeans(scenes, 0.95)
        lo, hi = sm.mean_ci(y)
        assert lo is not None and hi is not None
        hit += lo <= 0.5 <= hi
        # a ratio of two paired scene means (prior_gain): truth 0.1 / 0.4 = 0.25
        f, _, _ = two_level_sizes(rng, REAL_HARD_SIZES, 0.0, 0.05, 0.2)
        a = f + 0.1 + rng.normal(0, 0.05, len(REAL_HARD_SIZES))[sm.codes] + rng.normal(0, 0.2, len(f))
        c = f + 0.4 + rng.normal(0, 0.05, len(REAL_HARD_SIZES))[sm.codes] + rng.normal(0, 0.2, len(f))
        rlo, rhi = sm.ratio_ci(a - f, c - f)
        assert rlo is not None and rhi is not None
        hit_ratio += rlo <= 0.25 <= rhi
    # binomial sd of 1500 repeats at 0.95: 0.0056
    assert 0.94 <= hit / reps <= 0.97
    assert 0.93 <= hit_ratio / reps <= 0.97
    bootstrap_hits = 0
    for seed in range(200):
        rng = np.random.default_rng(5000 + seed)
        y, scenes, u = two_level_sizes(rng, REAL_HARD_SIZES, 0.5, 0.12, 0.3)
        lo, hi = SceneBootstrap(scenes, 500, rng).mean_ci(y)
        assert lo is not None and hi is not None
        bootstrap_hits += lo <= 0.5 <= hi
    assert bootstrap_hits / 200 < hit / reps + 0.02


def test_scene_means_weigh_every_scene_once() -> None:
    sm = SceneMeans(["a"] * 3 + ["b"], 0.95)
    y = np.array([1.0, 1.0, 1.0, 0.0])
    assert sm.mean(y) == 0.5 and y.mean() == 0.75
    assert sm.ratio(y, 2 * y) == 0.5 and sm.ratio_ci(y, 2 * y) == pytest.approx([0.5, 0.5])
    assert SceneMeans(["only"] * 4).mean_ci(np.ones(4)) == [None, None]


def test_holm_adjustment() -> None:
    # Holm (1979): sorted p times m, m-1, ..., made monotone, capped at 1
    p = [0.01, 0.04, 0.03, 0.005, None]
    assert holm(p) == pytest.approx([0.03, 0.06, 0.06, 0.02, None])
    assert holm([0.5, 0.9]) == [1.0, 1.0] and holm([]) == []
    # it never lowers a p-value and keeps the order of the raw ones
    rng = np.random.default_rng(0)
    raw = rng.uniform(0, 0.2, 30).tolist()
    adj = holm(raw)
    assert all(a is not None and a >= r for a, r in zip(adj, raw))
    order = np.argsort(raw)
    assert all(adj[i] <= adj[j] for i, j in zip(order[:-1], order[1:]))  # type: ignore[operator]


def test_bootstrap_is_seeded_and_paired() -> None:
    y, scenes = two_level(np.random.default_rng(1))
    a = SceneBootstrap(scenes, 500, np.random.default_rng(7))
    b = SceneBootstrap(scenes, 500, np.random.default_rng(7))
    assert a.mean_ci(y) == b.mean_ci(y) and a.n_scenes == 40
    assert a.replicate_means(y).shape == (500,)
    # a ratio of sums resampled jointly: (y - 0) / (2y - 0) is exactly 1/2 in every replicate
    assert a.ratio_ci(y, 2 * y) == pytest.approx([0.5, 0.5])
    assert SceneBootstrap(["only"] * 5, 100, np.random.default_rng(0)).mean_ci(np.ones(5)) == [None, None]


def test_sign_flip_and_wilcoxon_on_scene_means() -> None:
    rng = np.random.default_rng(3)
    # exact enumeration for few scenes: 8 positive differences of 8 -> p = 2 / 256
    assert sign_flip_p(np.full(8, 0.1), 1000, rng) == pytest.approx(2 / 256)
    assert sign_flip_p(np.zeros(30), 1000, rng) == 1.0
    # under the null the Monte-Carlo test rejects at about its level
    rejections = sum(sign_flip_p(rng.normal(0, 1, 40), 999, rng) < 0.05 for _ in range(300))
    assert 0.02 <= rejections / 300 <= 0.09
    assert wilcoxon_p(rng.normal(0.5, 1, 40)) < 0.05 and wilcoxon_p(np.zeros(10)) == 1.0


def test_power_line_is_the_difference_found_80_percent_of_the_time() -> None:
    rng = np.random.default_rng(5)
    sd, scenes = 0.1, 33
    mde = min_detectable_difference(rng.normal(0.0, sd, scenes))  # from one sample's spread
    # the same formula with the true sd: the detection rate at that difference is ~80%
    from scipy.stats import t

    true_mde = (t.ppf(0.975, scenes - 1) + t.ppf(0.8, scenes - 1)) * sd / np.sqrt(scenes)
    assert mde == pytest.approx(true_mde, rel=0.35)
    found = sum(sign_flip_p(rng.normal(true_mde, sd, scenes), 999, rng) < 0.05 for _ in range(300))
    assert 0.72 <= found / 300 <= 0.88
    assert np.isnan(min_detectable_difference(np.array([0.1])))


def test_prior_gain() -> None:
    assert prior_gain(0.6, 0.4, 0.8) == pytest.approx(0.5)
    assert prior_gain(0.4, 0.4, 0.8) == 0.0 and prior_gain(0.8, 0.4, 0.8) == 1.0
    assert np.isnan(prior_gain(0.5, 0.4, 0.4))


def scenes_by_seeds(rng: np.random.Generator, sizes: tuple[int, ...], seeds: int, mu: float, scene_sd: float,
                    seed_sd: float, interaction_sd: float, within_sd: float) -> tuple[np.ndarray, list[str]]:
    """(seeds, episodes): y = mu + u_scene + b_seed + w_scene,seed + e, every seed on the
    same episodes (a model retrained with each seed, played on the benchmark's episodes)."""
    codes = np.repeat(np.arange(len(sizes)), sizes)
    u = rng.normal(0.0, scene_sd, len(sizes))
    b = rng.normal(0.0, seed_sd, seeds)
    w = rng.normal(0.0, interaction_sd, (seeds, len(sizes)))
    y = mu + u[codes][None, :] + b[:, None] + w[:, codes] + rng.normal(0.0, within_sd, (seeds, len(codes)))
    return y, [f"S{s:02d}" for s in codes]


@pytest.mark.slow
@pytest.mark.parametrize("seed_sd, interaction_sd", [(0.02, 0.02), (0.03, 0.02), (0.0, 0.03)])
def test_two_level_interval_covers_over_scenes_and_seeds(seed_sd: float, interaction_sd: float) -> None:
    """Three retraining seeds on the real scene sizes: the interval over scenes and
    seeds covers the population mean (over scenes and training seeds) at >= 0.94, where
    the scene-level interval of the seed-pooled values, blind to the seed level, under-
    covers once the seed variance matters. A difference of two seeded models (seed k
    paired with seed k: independent trainings) carries both variances."""
    reps, hit, hit_scene_only, hit_diff = 1500, 0, 0, 0
    for rep in range(reps):
        rng = np.random.default_rng(20_000 + rep)
        y, scenes = scenes_by_seeds(rng, REAL_HARD_SIZES, 3, 0.5, 0.12, seed_sd, interaction_sd, 0.3)
        sm = SceneMeans(scenes, 0.95)
        lo, hi = sm.mean_ci(y)
        assert lo is not None and hi is not None
        hit += lo <= 0.5 <= hi
        slo, shi = sm.mean_ci(y.mean(axis=0))
        assert slo is not None and shi is not None
        hit_scene_only += slo <= 0.5 <= shi
        # a second model on the same scenes (shared scene effects), its own seed effects
        z, _ = scenes_by_seeds(rng, REAL_HARD_SIZES, 3, 0.1, 0.0, seed_sd, interaction_sd, 0.1)
        dlo, dhi = sm.mean_ci(y - (y + z))
        assert dlo is not None and dhi is not None
        hit_diff += dlo <= -0.1 <= dhi
    # binomial sd of 1500 repeats at 0.95: 0.0056
    assert 0.94 <= hit / reps <= 0.985
    assert 0.94 <= hit_diff / reps <= 0.995  # no seed effect at all: the pivot is conservative
    if seed_sd >= 0.03:
        assert hit_scene_only / reps < 0.92


def test_seeded_means_pool_the_seeds_and_one_seed_is_the_scene_interval() -> None:
    rng = np.random.default_rng(3)
    y, scenes = scenes_by_seeds(rng, (20, 30, 40, 25), 3, 0.5, 0.1, 0.05, 0.02, 0.2)
    sm = SceneMeans(scenes, 0.95)
    assert sm.mean(y) == pytest.approx(sm.mean(y.mean(axis=0)))
    assert sm.mean_ci(y[:1]) == sm.mean_ci(y[0])
    assert sm.ratio_ci(y[:1], y[1]) == sm.ratio_ci(y[0], y[1])
    lo, hi = sm.mean_ci(y)
    plo, phi = sm.mean_ci(y.mean(axis=0))
    assert lo is not None and hi is not None and plo is not None and phi is not None
    assert lo + hi == pytest.approx(plo + phi)
