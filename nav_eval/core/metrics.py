"""Navigation metrics, declared once and emitted per episode.

- SR = mean Sᵢ; SPL = mean Sᵢ·lᵢ/max(pᵢ, lᵢ) (Anderson et al. 2018; an episode
  with l = p = 0 that succeeds scores 1).
- SPL by shortest-path length bucket (l < 10, 10 <= l < 20, l >= 20 nodes in the
  ``seed`` accounting; the same edges x cell size in metres for ``metric``),
  averaged over *successful* episodes only, as the paper's Table 1 did.
- Episodes that cannot be played (no target reachable: ``unreachable``) are left
  out, as the paper's results leave out absent queries (code -1).
- 95% percentile-bootstrap intervals (seeded) and a paired comparison (mean SPL
  difference with a paired-bootstrap interval and a Wilcoxon signed-rank p-value).
"""
from __future__ import annotations

import ast
import math
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from kg.vocabulary import ROOM_TYPES

BUCKET_EDGES_NODES = (10.0, 20.0)
BUCKET_LABELS = ("l<10", "10<=l<20", "l>=20")
#: reasons that make an episode unplayable: left out of every mean.
EXCLUDED_REASONS = ("unreachable", "absent")
LANGUAGE_PATTERN = re.compile(r"glove|minilm|word2vec|w2v|fasttext|noob|bert|sentence|language", re.I)


def spl_terms(success: np.ndarray, p: np.ndarray, l: np.ndarray) -> np.ndarray:
    """Per-episode Sᵢ·lᵢ/max(pᵢ, lᵢ)."""
    s = np.asarray(success, dtype=bool)
    p = np.asarray(p, dtype=np.float64)
    l = np.asarray(l, dtype=np.float64)
    den = np.maximum(p, l)
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(den > 0, l / np.where(den > 0, den, 1.0), 1.0)
    return np.where(s, frac, 0.0)


def bucket_of(l: np.ndarray, unit: float = 1.0) -> np.ndarray:
    """Bucket index 0/1/2 of each shortest length (``unit``: the length of one
    node-step in the accounting's unit, 1 for seed, cell size for metric)."""
    lo, hi = BUCKET_EDGES_NODES
    l = np.asarray(l, dtype=np.float64)
    return np.where(l < lo * unit - 1e-9, 0, np.where(l < hi * unit - 1e-9, 1, 2))


@dataclass(frozen=True)
class EpisodeMetric:
    """A metric declared once: its per-episode value (averaged over the playable episodes)."""

    name: str
    value: Callable[[pd.DataFrame], np.ndarray]
    label: str = ""


def _success(df: pd.DataFrame) -> np.ndarray:
    return np.asarray(df["success"].to_numpy(bool), dtype=np.float64)


def _spl(df: pd.DataFrame) -> np.ndarray:
    return spl_terms(df["success"].to_numpy(bool), df["p"].to_numpy(), df["l"].to_numpy())


METRICS: tuple[EpisodeMetric, ...] = (
    EpisodeMetric("SR", _success, label="success rate"),
    EpisodeMetric("SPL", _spl, label="success weighted by path length"),
)


def playable(df: pd.DataFrame) -> pd.DataFrame:
    return df[~df["reason"].isin(EXCLUDED_REASONS)]


def bootstrap_ci(values: np.ndarray, samples: int, confidence: float, rng: np.random.Generator) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean. For 0/1 values the bootstrap
    mean is exactly Binomial(n, mean)/n, drawn directly."""
    v = np.asarray(values, dtype=np.float64)
    n = len(v)
    if n == 0:
        return (float("nan"), float("nan"))
    alpha = (1.0 - confidence) / 2.0
    if np.all((v == 0.0) | (v == 1.0)):
        means = rng.binomial(n, float(v.mean()), size=samples) / n
        lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
        return (float(lo), float(hi))
    v = v.astype(np.float32)  # the gather is memory-bound; means are summed in float64
    means = np.empty(samples)
    chunk = max(1, 2_000_000 // n)
    for a in range(0, samples, chunk):
        b = min(samples, a + chunk)
        idx = rng.integers(0, n, size=(b - a, n), dtype=np.int32)
        means[a:b] = v[idx].mean(axis=1, dtype=np.float64)
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return (float(lo), float(hi))


def aggregate(
    df: pd.DataFrame,
    unit: float = 1.0,
    samples: int = 1000,
    confidence: float = 0.95,
    seed: int = 33,
) -> dict[str, Any]:
    """Metrics of one group of episodes (already restricted to one agent/protocol)."""
    d = playable(df)
    rng = np.random.default_rng(seed)
    out: dict[str, Any] = {"episodes": int(len(d)), "excluded": int(len(df) - len(d))}
    for m in METRICS:
        vals = m.value(d)
        out[m.name] = float(vals.mean()) if len(vals) else float("nan")
        out[f"{m.name}_ci"] = list(bootstrap_ci(vals, samples, confidence, rng))
    succ = d["success"].to_numpy(bool)
    spl = _spl(d)
    b = bucket_of(d["l"].to_numpy(), unit)
    buckets = {}
    for k, lab in enumerate(BUCKET_LABELS):
        m = succ & (b == k)
        buckets[lab] = {"SPL_successful": float(spl[m].mean()) if m.any() else None, "n_successful": int(m.sum()),
                        "n": int((b == k).sum())}
    out["SPL_by_l_successful_only"] = buckets
    reasons = d["reason"].value_counts()
    out["reasons"] = {str(k): int(reasons[k]) for k in sorted(reasons.index)}
    return out


def paired_test(a: pd.DataFrame, b: pd.DataFrame, samples: int, confidence: float, seed: int) -> dict[str, Any]:
    """Paired comparison of agent a vs b on the same episodes (matched by scene,
    query, draw): mean SPL difference a - b, its paired-bootstrap interval, the
    Wilcoxon signed-rank p-value of the SPL terms, and the SR difference."""
    keys = ["scene", "query", "draw"]
    pa_, pb_ = playable(a), playable(b)
    m = pa_.merge(pb_, on=keys, suffixes=("_a", "_b"))
    if len(m) == 0:
        return {"episodes": 0}
    sa = spl_terms(m["success_a"].to_numpy(bool), m["p_a"].to_numpy(), m["l_a"].to_numpy())
    sb = spl_terms(m["success_b"].to_numpy(bool), m["p_b"].to_numpy(), m["l_b"].to_numpy())
    diff = sa - sb
    rng = np.random.default_rng(seed)
    lo, hi = bootstrap_ci(diff, samples, confidence, rng)
    if np.allclose(diff, 0):
        pval = 1.0
    else:
        pval = wilcoxon_p(diff)
    return {
        "episodes": int(len(m)),
        "SPL_diff": float(diff.mean()),
        "SPL_diff_ci": [lo, hi],
        "SR_diff": float(m["success_a"].mean() - m["success_b"].mean()),
        "wilcoxon_p": pval,
    }


def wilcoxon_p(diff: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p-value of paired differences, normal
    approximation with tie correction, zero differences split between the signs
    (scipy's ``zero_method="zsplit"``, no continuity correction)."""
    d = np.asarray(diff, dtype=np.float64)
    n = len(d)
    if n == 0:
        return 1.0
    ranks = pd.Series(np.abs(d)).rank(method="average").to_numpy()
    r_plus = ranks[d > 0].sum() + ranks[d == 0].sum() / 2.0
    mean = n * (n + 1) / 4.0
    _, counts = np.unique(ranks, return_counts=True)
    var = n * (n + 1) * (2 * n + 1) / 24.0 - (counts ** 3 - counts).sum() / 48.0
    if var <= 0:
        return 1.0
    z = (r_plus - mean) / np.sqrt(var)
    return float(math.erfc(abs(z) / math.sqrt(2.0)))


def is_language_baseline(name: str) -> bool:
    return bool(LANGUAGE_PATTERN.search(name))


def summarize(
    episodes: pd.DataFrame,
    units: dict[str, float],
    samples: int = 1000,
    confidence: float = 0.95,
    seed: int = 33,
    room_types: tuple[str, ...] = ROOM_TYPES,
) -> dict[str, Any]:
    """summary.json: per protocol, per embedding: overall and per room type metrics,
    and the paired test of each embedding against the best language baseline."""
    out: dict[str, Any] = {"bucket_labels": list(BUCKET_LABELS), "bucket_note":
                 "SPL by l bucket is averaged over successful episodes only (as the paper's Table 1)",
                 "confidence": confidence, "bootstrap_samples": samples, "protocols": {}}
    for protocol in sorted(episodes["protocol"].unique()):
        dp = episodes[episodes["protocol"] == protocol]
        unit = units.get(protocol, 1.0)
        agents = list(dict.fromkeys(dp["embedding"]))
        per: dict[str, Any] = {}
        for agent in agents:
            da = dp[dp["embedding"] == agent]
            entry = {"overall": aggregate(da, unit, samples, confidence, seed)}
            for rt in room_types:
                dr = da[da["room_type"] == rt]
                if len(dr):
                    entry[rt] = aggregate(dr, unit, samples, confidence, seed)
            per[agent] = entry
        lang = [a for a in agents if is_language_baseline(a)]
        best = max(lang, key=lambda a: (per[a]["overall"]["SPL"], a)) if lang else None
        tests = {}
        if best is not None:
            db = dp[dp["embedding"] == best]
            for agent in agents:
                if agent != best:
                    tests[agent] = paired_test(dp[dp["embedding"] == agent], db, samples, confidence, seed)
        out["protocols"][protocol] = {"unit": "nodes" if unit == 1.0 else "metres", "agents": per,
                                      "best_language_baseline": best, "paired_vs_best_language": tests}
    return out


# -- the paper's released per-episode results ---------------------------------
REFERENCE_CODES = {-1: "absent", -2: "nothing_visible", -3: "path_limit"}
REFERENCE_NAMES = {"GraphEmbedding": "graph", "RobocseEmbedding": "robocse",
                   "FastTextEmbedding": "fasttext", "NoobEmbedding": "word2vec", "Word2VecEmbedding": "word2vec"}


def read_reference_results(path: str | Path, room_type: str = "LivingRoom") -> pd.DataFrame:
    """The reference code's results CSV (``_val`` = "[l, p]" on success, -1 query
    absent from the scene, -2 nothing left to see, -3 p >= 10 l) as episode rows."""
    raw = pd.read_csv(path)
    rows = []
    for emb, scene, query, seed, val in raw[["Embedding", "Scene", "Query", "Seed", "_val"]].itertuples(index=False):
        val = str(val).strip()
        if val.startswith("["):
            l, p = ast.literal_eval(val)
            rows.append((REFERENCE_NAMES.get(emb, emb), scene, room_type, query, int(seed), True, float(p), float(l),
                         "success"))
        else:
            rows.append((REFERENCE_NAMES.get(emb, emb), scene, room_type, query, int(seed), False, np.nan, np.nan,
                         REFERENCE_CODES[int(float(val))]))
    df = pd.DataFrame(rows, columns=["embedding", "scene", "room_type", "query", "draw", "success", "p", "l", "reason"])
    df["protocol"] = "seed"
    return df


# -- tables ---------------------------------------------------------------------
EPISODE_SCHEMA = pa.schema([
    ("scene", pa.string()), ("room_type", pa.string()), ("query", pa.string()), ("start", pa.int32()),
    ("draw", pa.int32()), ("embedding", pa.string()), ("protocol", pa.string()), ("success", pa.bool_()),
    ("p", pa.float64()), ("l", pa.float64()), ("steps", pa.int32()), ("reason", pa.string()),
    ("final_cell", pa.int32()), ("spl", pa.float64()),
    # ``base`` (the paper-layout tables) or ``hard_extra`` (the hard supplement); nav_eval.benchmark.strata's stratum
    ("episode_set", pa.string()), ("stratum", pa.string()),
])
#: the columns an episode record carries (the rest are derived: spl, stratum).
RECORD_COLUMNS = tuple(f.name for f in EPISODE_SCHEMA if f.name not in ("spl", "stratum"))

COVERAGE_SCHEMA = pa.schema([
    ("embedding", pa.string()), ("name", pa.string()), ("role", pa.string()), ("present", pa.bool_()),
    ("scenes", pa.int32()),
])


def episodes_table(rows: Iterable[Any], strata: Sequence[str] | None = None) -> pa.Table:
    """The per-episode table of records (``EpisodeRecord`` tuples, or objects with
    those attributes); ``spl`` is the SPL metric emitted per episode, ``strata`` the
    stratum of each record ("" when not given)."""
    records = list(rows)
    names = list(RECORD_COLUMNS)
    if records and isinstance(records[0], tuple) and list(getattr(records[0], "_fields", ())) == names:
        cols = dict(zip(names, (list(c) for c in zip(*records))))
    else:
        cols = {n: [getattr(r, n) for r in records] for n in names}
    cols["spl"] = spl_terms(np.asarray(cols["success"], dtype=bool), np.asarray(cols["p"], dtype=np.float64),
                            np.asarray(cols["l"], dtype=np.float64)).tolist()
    cols["stratum"] = list(strata) if strata is not None else [""] * len(records)
    if len(cols["stratum"]) != len(records):
        raise ValueError(f"{len(cols['stratum'])} strata for {len(records)} episode records")
    return pa.table({f.name: cols[f.name] for f in EPISODE_SCHEMA}, schema=EPISODE_SCHEMA)
