"""Scene-clustered statistics: episodes of one scene are not independent.

Episodes cluster in scenes (the same layout, the same objects, the same few
query types), so intervals and tests that treat every episode as independent are
too narrow. Here the scene is the unit:

- :class:`SceneBootstrap`: the cluster bootstrap. Each replicate draws the scenes
  with replacement (multinomial scene weights) and keeps every episode of a drawn
  scene; a replicate's mean is the episode-weighted mean of its draws. One set of
  draws serves every agent evaluated on the same episodes, so differences and
  ratios (``prior_gain``) are resampled jointly (paired).
- :func:`sign_flip_p`: a paired permutation test on per-scene mean differences
  (each scene's sign flipped at random; exact enumeration for at most
  ``EXACT_SIGN_FLIP_SCENES`` scenes), and :func:`wilcoxon_p` the Wilcoxon
  signed-rank test on the same per-scene means.
- :func:`min_detectable_difference`: the power line. With S scenes whose mean
  differences have standard deviation sd, the smallest true mean difference a
  two-sided test at level alpha detects with the given power:
  (t[S-1, 1-alpha/2] + t[S-1, power]) · sd / sqrt(S).
- :func:`episode_normal_ci`: the per-episode (independent-episodes) interval, kept
  for the appendix and for the design effect (how much wider the clustered one is).
- :class:`SceneMeans`: the benchmark's estimand and its intervals. A quantity is the
  mean over scenes of its per-scene mean (every scene counts once, whatever its
  number of episodes), the quantity the sign-flip and Wilcoxon tests above test;
  its interval is Student's t on the per-scene means (S - 1 degrees of freedom), and
  a ratio of two such means (``prior_gain``) gets the delta-method t interval of the
  per-scene linearisation. :class:`SceneBootstrap`'s percentile interval of the
  episode-weighted mean covers about 0.93 with 33 scenes; this one covers 0.95
  (tests/test_stats.py, on synthetic two-level data with the real scene sizes).
- Retraining seeds: a trained model is played once per training seed on the same
  episodes; its values are then a (seeds, episodes) array, its episode value the mean
  over the seeds. :class:`SceneMeans` takes such arrays wherever it takes per-episode
  values: the estimand stays the mean over scenes of the per-scene means (of the
  pooled values), and the interval respects both levels (:func:`two_level_interval`:
  scenes and seeds crossed, every seed playing every scene, as random effects; the
  variance components of the two-way table of per-scene, per-seed means, and the
  generalised pivotal interval, since three seeds give the seed term 2 degrees of
  freedom). A difference of two seeded models pairs
  seed k with seed k (independent trainings, so the difference carries both models'
  seed variances); one unseeded side broadcasts. With one seed it is the scene-level
  t interval exactly. The paired tests keep the scene-level pairing on the pooled
  values (they test the scene means given the trained tables).
- :func:`holm`: Holm's step-down adjustment of a family of p-values.
"""
from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

#: scenes up to which the sign-flip test enumerates all 2^S sign patterns.
EXACT_SIGN_FLIP_SCENES = 16


def prior_gain(spl_agent: float, spl_floor: float, spl_ceiling: float) -> float:
    """(SPL_agent - SPL_floor) / (SPL_ceiling - SPL_floor): 0 = no better than the
    floor, 1 = as good as the ceiling (nan when the ceiling equals the floor)."""
    den = spl_ceiling - spl_floor
    return (spl_agent - spl_floor) / den if den != 0 else float("nan")


@dataclass
class SceneBootstrap:
    """Cluster-bootstrap replicates over the scenes of one set of episodes.

    ``scenes`` labels each episode; ``samples`` replicates are drawn at
    construction from ``rng`` (so every statistic computed from this object uses
    the same draws)."""

    scenes: Sequence[str]
    samples: int
    rng: np.random.Generator
    confidence: float = 0.95
    codes: np.ndarray = field(init=False)
    names: list[str] = field(init=False)
    counts: np.ndarray = field(init=False)
    weights: np.ndarray = field(init=False)  # (samples, S) multinomial scene counts

    def __post_init__(self) -> None:
        labels = np.asarray(list(self.scenes), dtype=object)
        uniq, codes = np.unique(labels.astype(str), return_inverse=True) if len(labels) else (np.array([]), labels)
        self.names = [str(n) for n in uniq]
        self.codes = np.asarray(codes, dtype=np.int64).reshape(-1)
        s = len(self.names)
        self.counts = np.bincount(self.codes, minlength=s).astype(np.float64)
        self.weights = (self.rng.multinomial(s, np.full(s, 1.0 / s), size=self.samples).astype(np.float64)
                        if s else np.zeros((self.samples, 0)))

    @property
    def n_scenes(self) -> int:
        return len(self.names)

    def sums(self, values: np.ndarray) -> np.ndarray:
        """(S,) per-scene sums of per-episode values."""
        return np.bincount(self.codes, weights=np.asarray(values, dtype=np.float64), minlength=self.n_scenes)

    def scene_means(self, values: np.ndarray) -> np.ndarray:
        """(S,) per-scene means."""
        return self.sums(values) / np.maximum(self.counts, 1.0)

    def replicate_means(self, values: np.ndarray) -> np.ndarray:
        """(samples,) episode-weighted means of the replicates."""
        return (self.weights @ self.sums(values)) / (self.weights @ self.counts)

    def _interval(self, reps: np.ndarray) -> list[float | None]:
        reps = reps[np.isfinite(reps)]
        if self.n_scenes < 2 or len(reps) == 0:
            return [None, None]
        alpha = (1.0 - self.confidence) / 2.0
        lo, hi = np.quantile(reps, [alpha, 1.0 - alpha])
        return [float(lo), float(hi)]

    def mean_ci(self, values: np.ndarray) -> list[float | None]:
        """Percentile interval of the mean (None, None with fewer than 2 scenes)."""
        return self._interval(self.replicate_means(values))

    def ratio_ci(self, numerator: np.ndarray, denominator: np.ndarray) -> list[float | None]:
        """Percentile interval of sum(numerator) / sum(denominator) (both per episode)."""
        num = self.weights @ self.sums(numerator)
        den = self.weights @ self.sums(denominator)
        with np.errstate(divide="ignore", invalid="ignore"):
            return self._interval(num / den)


@dataclass
class SceneMeans:
    """Per-scene means of per-episode values and the scene-level t intervals
    (module docstring). ``scenes`` labels each episode."""

    scenes: Sequence[str]
    confidence: float = 0.95
    codes: np.ndarray = field(init=False)
    names: list[str] = field(init=False)
    counts: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        labels = np.asarray([str(s) for s in self.scenes], dtype=object)
        uniq, codes = np.unique(labels.astype(str), return_inverse=True) if len(labels) else (np.array([]), labels)
        self.names = [str(n) for n in uniq]
        self.codes = np.asarray(codes, dtype=np.int64).reshape(-1)
        self.counts = np.bincount(self.codes, minlength=len(self.names)).astype(np.float64)

    @property
    def n_scenes(self) -> int:
        return len(self.names)

    def seed_scene_means(self, values: np.ndarray) -> np.ndarray:
        """(S, K) per-scene means of each seed's values: ``values`` is (episodes,) (one
        seed) or (K, episodes) (module docstring)."""
        v = np.asarray(values, dtype=np.float64)
        rows = v.reshape(1, -1) if v.ndim == 1 else v
        sums = np.stack([np.bincount(self.codes, weights=r, minlength=self.n_scenes) for r in rows], axis=1)
        return sums / np.maximum(self.counts, 1.0)[:, None]

    def scene_means(self, values: np.ndarray) -> np.ndarray:
        """(S,) per-scene means (of the values pooled over the seeds)."""
        return self.seed_scene_means(values).mean(axis=1)

    def mean(self, values: np.ndarray) -> float:
        """The mean over scenes of the per-scene means (nan without episodes)."""
        return float(self.scene_means(values).mean()) if self.n_scenes else float("nan")

    def mean_ci(self, values: np.ndarray) -> list[float | None]:
        """The t interval of :meth:`mean` over scenes and seeds (:func:`two_level_interval`;
        one seed: Student's t on the scene means); None, None below 2 scenes."""
        return two_level_interval(self.seed_scene_means(values), self.confidence)

    def ratio(self, numerator: np.ndarray, denominator: np.ndarray) -> float:
        """mean(numerator) / mean(denominator), both scene means (nan when the denominator is 0)."""
        den = self.mean(denominator)
        return self.mean(numerator) / den if den != 0 else float("nan")

    def ratio_ci(self, numerator: np.ndarray, denominator: np.ndarray) -> list[float | None]:
        """Delta-method t interval of :meth:`ratio`: the interval of the per-scene (and
        per-seed) linearisation z = (a - R b) / mean(b), centred on R."""
        a, b = self.seed_scene_means(numerator), self.seed_scene_means(denominator)
        if len(a) < 2 or b.mean() == 0:
            return [None, None]
        r = a.mean() / b.mean()
        half = two_level_half_width((a - r * b) / b.mean(), self.confidence)
        if half is None:
            return [None, None]
        return [float(r - half), float(r + half)]


@functools.lru_cache(maxsize=256)
def _t_quantile(confidence: float, df: int) -> float:
    from scipy.stats import t

    return float(t.ppf(0.5 + confidence / 2.0, df))


def two_level_interval(y: np.ndarray, confidence: float = 0.95) -> list[float | None]:
    """t interval of the grand mean of a (scenes, seeds) table of per-scene means, scenes
    and seeds crossed random effects (:func:`two_level_half_width`); None, None below 2
    scenes."""
    m = np.asarray(y, dtype=np.float64)
    m = m.reshape(-1, 1) if m.ndim == 1 else m
    half = two_level_half_width(m, confidence)
    if half is None:
        return [None, None]
    grand = float(m[:, 0].mean()) if m.shape[1] == 1 else float(m.mean())
    return [grand - half, grand + half]


#: draws of the generalised pivot of :func:`two_level_half_width` (fixed: the same
#: numbers give the same interval)
PIVOT_DRAWS = 20000
PIVOT_SEED = 20240


@functools.lru_cache(maxsize=64)
def _pivot_draws(scenes: int, seeds: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """df / chi2(df) for the rows', columns' and residual mean squares, and |Z|."""
    rng = np.random.default_rng([PIVOT_SEED, scenes, seeds])
    dfs = (scenes - 1, seeds - 1, (scenes - 1) * (seeds - 1))
    out = tuple(df / rng.chisquare(df, PIVOT_DRAWS) for df in dfs) + (np.abs(rng.standard_normal(PIVOT_DRAWS)),)
    for a in out:
        a.setflags(write=False)
    return out  # type: ignore[return-value]


def two_level_half_width(m: np.ndarray, confidence: float = 0.95) -> float | None:
    """The half width of :func:`two_level_interval` of an (S, K) table. Var(grand mean)
    = (var_e + K var_scene + S var_seed) / (S K) - var_e terms as the two-way mean
    squares give them: E MS_r = K var_scene + var_e, E MS_c = S var_seed + var_e,
    E MS_e = var_e (the interaction and the episodes' noise), so Var = (MS_r + MS_c -
    MS_e) / (S K). With K = 3 seeds the seed term has 2 degrees of freedom, where
    Satterthwaite's t under-covers (about 0.93 when the seeds' share is large), so the
    interval is the generalised pivotal one (Weerahandi 1993): each mean square drawn
    as MS * df / chi2(df), the seed part max(MS_c* - MS_e*, 0), and the half width the
    ``confidence`` quantile of |Z| sqrt(Var*) (tests/test_stats.py: >= 0.94 in every
    regime checked). One seed (K = 1): Student's t on the scene means, S - 1 degrees
    of freedom, exactly."""
    s, k = m.shape
    if s < 2:
        return None
    if k == 1:
        return _t_quantile(confidence, s - 1) * float(m[:, 0].std(ddof=1)) / math.sqrt(s)
    grand, rows, cols = m.mean(), m.mean(axis=1), m.mean(axis=0)
    ms_r = k * float(((rows - grand) ** 2).sum()) / (s - 1)
    ms_c = s * float(((cols - grand) ** 2).sum()) / (k - 1)
    ms_e = float(((m - rows[:, None] - cols[None, :] + grand) ** 2).sum()) / ((s - 1) * (k - 1))
    r, c, e, z = _pivot_draws(s, k)
    var = (ms_r * r + np.maximum(ms_c * c - ms_e * e, 0.0)) / (s * k)
    return float(np.quantile(z * np.sqrt(var), confidence))


def holm(pvalues: Sequence[float | None]) -> list[float | None]:
    """Holm's step-down adjusted p-values of one family (None stays None and is not
    counted): the k-th smallest of m p-values is multiplied by m - k + 1, made
    monotone and capped at 1. Rejecting where the adjusted p < alpha controls the
    family-wise error rate at alpha."""
    idx = [i for i, p in enumerate(pvalues) if p is not None and math.isfinite(p)]
    out: list[float | None] = [None] * len(pvalues)
    m = len(idx)
    running = 0.0
    for k, i in enumerate(sorted(idx, key=lambda j: (float(pvalues[j]), j))):  # type: ignore[arg-type]
        running = max(running, min(1.0, (m - k) * float(pvalues[i])))  # type: ignore[arg-type]
        out[i] = running
    return out


@functools.lru_cache(maxsize=EXACT_SIGN_FLIP_SCENES + 1)
def all_signs(n: int) -> np.ndarray:
    """(2^n, n): every pattern of n signs (+1 / -1), read-only (computed once per n)."""
    bits = (np.arange(2 ** n, dtype=np.int64)[:, None] >> np.arange(n, dtype=np.int64)[None, :]) & 1
    signs = 1.0 - 2.0 * bits.astype(np.float64)
    signs.setflags(write=False)
    return signs


def sign_flip_p(diffs: np.ndarray, samples: int, rng: np.random.Generator) -> float:
    """Two-sided p-value of the paired sign-flip test of mean(diffs) = 0 (diffs: one
    value per scene). Exact for at most EXACT_SIGN_FLIP_SCENES values; else Monte
    Carlo with ``samples`` flips, counted with the observed one ((1 + k) / (1 + B))."""
    d = np.asarray(diffs, dtype=np.float64)
    n = len(d)
    if n == 0 or np.allclose(d, 0.0):
        return 1.0
    observed = abs(d.mean())
    tol = 1e-12 * max(1.0, float(np.abs(d).max()))
    if n <= EXACT_SIGN_FLIP_SCENES:
        return float(np.mean(np.abs(all_signs(n) @ d) / n >= observed - tol))
    hits = 0
    for a in range(0, samples, 4096):
        b = min(samples, a + 4096)
        signs = rng.integers(0, 2, size=(b - a, n)).astype(np.float64) * 2.0 - 1.0
        hits += int(np.count_nonzero(np.abs(signs @ d) / n >= observed - tol))
    return (1.0 + hits) / (1.0 + samples)


def wilcoxon_p(diffs: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p-value of per-scene differences: the exact
    distribution for up to 50 scenes without ties or zeros, else the normal
    approximation (zero differences split between the signs). scipy's default would
    run a permutation test on tied small samples, about a second a comparison; the
    sign-flip test beside it is the exact one."""
    from scipy.stats import wilcoxon

    d = np.asarray(diffs, dtype=np.float64)
    if len(d) == 0 or np.allclose(d, 0.0):
        return 1.0
    magnitudes = np.abs(d)
    exact = len(d) <= 50 and not (magnitudes == 0).any() and len(np.unique(magnitudes)) == len(d)
    p = float(wilcoxon(d, zero_method="zsplit", method="exact" if exact else "asymptotic").pvalue)
    return p if math.isfinite(p) else 1.0


def min_detectable_difference(diffs: np.ndarray, alpha: float = 0.05, power: float = 0.8) -> float:
    """The power line: the smallest mean difference (per-scene means) that a two-sided
    level-``alpha`` test on these many scenes detects with probability ``power``,
    from the observed spread of the per-scene differences (nan below 2 scenes)."""
    from scipy.stats import t

    d = np.asarray(diffs, dtype=np.float64)
    n = len(d)
    if n < 2:
        return float("nan")
    sd = float(d.std(ddof=1))
    return float((t.ppf(1.0 - alpha / 2.0, n - 1) + t.ppf(power, n - 1)) * sd / math.sqrt(n))


def episode_normal_ci(values: np.ndarray, confidence: float = 0.95) -> list[float | None]:
    """Normal-approximation interval of the mean treating every episode as independent."""
    from scipy.stats import norm

    v = np.asarray(values, dtype=np.float64)
    if len(v) < 2:
        return [None, None]
    half = float(norm.ppf(0.5 + confidence / 2.0)) * float(v.std(ddof=1)) / math.sqrt(len(v))
    m = float(v.mean())
    return [m - half, m + half]


def paired_scene_test(bootstrap: SceneBootstrap | SceneMeans, a: np.ndarray, b: np.ndarray,
                      permutation_samples: int, rng: np.random.Generator, power: float = 0.8) -> dict[str, object]:
    """Agent a against agent b on the same episodes (per-episode values in the order
    of ``bootstrap.scenes``; with :class:`SceneMeans` either may be (seeds, episodes),
    seed k of a paired with seed k of b): the mean difference with its scene-clustered interval
    (``SPL_diff``: the episode-weighted mean with a :class:`SceneBootstrap`, the mean
    of the per-scene means with :class:`SceneMeans`, the quantity the tests test),
    the sign-flip and Wilcoxon p-values on per-scene mean differences, the power
    line, and the per-episode interval for the appendix."""
    seeded = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    if seeded.ndim == 2 and not isinstance(bootstrap, SceneMeans):
        raise ValueError("paired_scene_test: seeded values need SceneMeans")
    diff = seeded.mean(axis=0) if seeded.ndim == 2 else seeded
    per_scene = bootstrap.scene_means(diff)
    alpha = 1.0 - bootstrap.confidence
    return {
        "episodes": int(len(diff)),
        "scenes": bootstrap.n_scenes,
        "SPL_diff": (bootstrap.mean(diff) if isinstance(bootstrap, SceneMeans) else float(diff.mean()))
        if len(diff) else float("nan"),
        "SPL_diff_ci": bootstrap.mean_ci(seeded) if isinstance(bootstrap, SceneMeans) else bootstrap.mean_ci(diff),
        "scene_mean_diff": float(per_scene.mean()) if len(per_scene) else float("nan"),
        "scenes_a_better": int((per_scene > 1e-12).sum()),
        "scenes_b_better": int((per_scene < -1e-12).sum()),
        "sign_flip_p": sign_flip_p(per_scene, permutation_samples, rng),
        "wilcoxon_scene_p": wilcoxon_p(per_scene),
        "min_detectable_diff": min_detectable_difference(per_scene, alpha, power),
        "SPL_diff_ci_episodes": episode_normal_ci(diff, bootstrap.confidence),
    }
