"""The benchmark summary: strata, controls, ``prior_gain`` and scene-clustered statistics.

From the per-episode table of every agent (embeddings and controls, the same
episodes for all, see :mod:`nav_eval.episodes`), per protocol and *episode set*:

- ``all``: the base episodes (the paper-layout tables' episodes) less the
  ``unreachable`` ones; ``trivial`` and ``medium``: the base episodes of that
  stratum; ``hard``: the base episodes of that stratum plus the hard supplement.
  ``unreachable`` episodes are counted and listed, never averaged.
- per agent: SR and SPL with scene-clustered bootstrap intervals
  (:class:`nav_eval.stats.SceneBootstrap`), the per-episode interval beside them
  (appendix), and ``prior_gain`` = (SPL − SPL_random) / (SPL_scene-oracle-prior −
  SPL_random) with its interval from the same scene draws, where the headroom
  (SPL_scene-oracle-prior − SPL_random) is clearly positive (its clustered interval
  above 0; else null: in ``trivial`` episodes no chooser matters).
- paired comparisons (each embedding against its inversion, the cooccurrence
  prior and random; every pair of embeddings; the cooccurrence prior against
  random): ΔSPL with its clustered interval, the sign-flip and Wilcoxon p-values on
  per-scene mean differences, and the power line (:mod:`nav_eval.stats`).
"""
from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from nav_eval.controls import COOCCURRENCE_PRIOR, ORACLE, RANDOM, SCENE_ORACLE_PRIOR
from nav_eval.episodes import BASE_SET, stable_seed
from nav_eval.stats import SceneBootstrap, episode_normal_ci, paired_scene_test, prior_gain
from nav_eval.strata import PLAYABLE_STRATA

EPISODE_SETS = ("all", *PLAYABLE_STRATA)
STATISTICS_NOTE = (
    "Intervals and tests are scene-clustered: the bootstrap resamples scenes (keeping all their episodes), the "
    "paired tests (sign-flip permutation, Wilcoxon signed-rank) compare per-scene mean differences, and the power "
    "line is the smallest per-scene mean difference detectable at the stated power with this many scenes. "
    "Values marked 'episodes' treat every episode as independent (appendix only)."
)


@dataclass(frozen=True)
class Roles:
    """Which agent plays which part: embeddings, their inversions, the controls."""

    embeddings: tuple[str, ...]
    inverted: Mapping[str, str] = field(default_factory=dict)  # embedding -> its inverted control
    random: str = RANDOM
    ceiling: str = SCENE_ORACLE_PRIOR
    cooccurrence: str | None = COOCCURRENCE_PRIOR
    oracle: str = ORACLE

    def agents(self) -> list[str]:
        """Every agent of the benchmark, in report order."""
        out = [*self.embeddings, *(self.inverted[e] for e in self.embeddings if e in self.inverted)]
        if self.cooccurrence:
            out.append(self.cooccurrence)
        return [*out, self.random, self.ceiling, self.oracle]

    def comparisons(self) -> list[tuple[str, str, str]]:
        """(a, b, kind) of every paired comparison reported."""
        out = []
        for e in self.embeddings:
            if e in self.inverted:
                out.append((e, self.inverted[e], "inverted"))
            if self.cooccurrence:
                out.append((e, self.cooccurrence, "cooccurrence"))
            out.append((e, self.random, "random"))
        out += [(a, b, "embeddings") for a, b in itertools.combinations(self.embeddings, 2)]
        if self.cooccurrence:
            out.append((self.cooccurrence, self.random, "random"))
        return out

    def as_dict(self) -> dict[str, Any]:
        return {"embeddings": list(self.embeddings), "inverted": dict(self.inverted), "random": self.random,
                "scene_oracle_prior": self.ceiling, "cooccurrence_prior": self.cooccurrence, "oracle": self.oracle}


@dataclass(frozen=True)
class BenchmarkConfig:
    samples: int = 1000
    confidence: float = 0.95
    permutation_samples: int = 10000
    power: float = 0.8
    seed: int = 33


def _rng(seed: int, *parts: str) -> np.random.Generator:
    return np.random.default_rng([int(seed), *stable_seed(*parts)])


def _episode_set(dp: pd.DataFrame, name: str) -> pd.DataFrame:
    if name == "all":
        return dp[(dp["episode_set"] == BASE_SET) & (dp["stratum"] != "unreachable")]
    if name == "hard":
        return dp[dp["stratum"] == "hard"]
    return dp[(dp["episode_set"] == BASE_SET) & (dp["stratum"] == name)]


def _paired_matrix(d: pd.DataFrame, agents: Sequence[str]) -> tuple[pd.DataFrame, dict[str, pd.DataFrame]]:
    """Each agent's rows in one episode order (scene, query, draw); checks the pairing."""
    keys = ["scene", "query", "draw"]
    per = {a: g.sort_values(keys, kind="stable").reset_index(drop=True) for a, g in d.groupby("embedding", sort=False)}
    missing = [a for a in agents if a not in per]
    if missing:
        raise ValueError(f"benchmark: no episodes of agent(s) {missing}")
    first = per[agents[0]][keys]
    for a in agents[1:]:
        if not per[a][keys].equals(first):
            raise ValueError(f"benchmark: agents {agents[0]!r} and {a!r} did not play the same episodes")
    return first, per


def _set_summary(d: pd.DataFrame, roles: Roles, cfg: BenchmarkConfig, protocol: str, name: str) -> dict[str, Any]:
    agents = roles.agents()
    if len(d) == 0:
        return {"episodes": 0, "scenes": 0, "agents": {}, "comparisons": []}
    keys, per = _paired_matrix(d, agents)
    boot = SceneBootstrap(keys["scene"].tolist(), cfg.samples, _rng(cfg.seed, "benchmark", protocol, name),
                          cfg.confidence)
    spl = {a: per[a]["spl"].to_numpy(np.float64) for a in agents}
    sr = {a: per[a]["success"].to_numpy(np.float64) for a in agents}
    r, c = spl[roles.random], spl[roles.ceiling]
    headroom_ci = boot.mean_ci(c - r)
    # prior_gain divides by the ceiling's gain over random: only where that gain is
    # clearly positive (its clustered interval above 0), else it is noise over noise
    has_headroom = headroom_ci[0] is not None and headroom_ci[0] > 0
    out_agents: dict[str, Any] = {}
    for a in agents:
        ci = boot.mean_ci(spl[a])
        ci_ep = episode_normal_ci(spl[a], cfg.confidence)
        lo, hi, elo, ehi = (*ci, *ci_ep)
        wide = (hi - lo) / (ehi - elo) if lo is not None and hi is not None and elo is not None and ehi is not None \
            and ehi > elo else None
        out_agents[a] = {
            "SR": float(sr[a].mean()), "SR_ci": boot.mean_ci(sr[a]),
            "SPL": float(spl[a].mean()), "SPL_ci": ci, "SPL_ci_episodes": ci_ep,
            "design_effect": wide,
            "prior_gain": prior_gain(float(spl[a].mean()), float(r.mean()), float(c.mean())) if has_headroom else None,
            "prior_gain_ci": boot.ratio_ci(spl[a] - r, c - r) if has_headroom else [None, None],
        }
    comparisons = []
    for a, b, kind in roles.comparisons():
        test = paired_scene_test(boot, spl[a], spl[b], cfg.permutation_samples,
                                 _rng(cfg.seed, "sign-flip", protocol, name, a, b), cfg.power)
        comparisons.append({"a": a, "b": b, "kind": kind, **test})
    return {"episodes": int(len(keys)), "scenes": boot.n_scenes,
            "headroom": float((c - r).mean()), "headroom_ci": headroom_ci,
            "hard_extra": int((per[agents[0]]["episode_set"] != BASE_SET).sum()),
            "agents": out_agents, "comparisons": comparisons}


def strata_counts(dp: pd.DataFrame, agent: str) -> dict[str, Any]:
    """Episodes per stratum of one agent's rows (every agent plays the same ones)."""
    a = dp[dp["embedding"] == agent]
    base = a[a["episode_set"] == BASE_SET]
    counts = base["stratum"].value_counts()
    return {"base": {s: int(counts.get(s, 0)) for s in (*PLAYABLE_STRATA, "unreachable")},
            "base_total": int(len(base)), "hard_extra": int((a["episode_set"] != BASE_SET).sum()),
            "hard_total": int((a["stratum"] == "hard").sum())}


def unreachable_list(dp: pd.DataFrame, agent: str) -> list[dict[str, Any]]:
    """The (scene, query) pairs with unreachable episodes, and how many."""
    a = dp[(dp["embedding"] == agent) & (dp["stratum"] == "unreachable")]
    g = a.groupby(["scene", "query"], sort=True).size()
    return [{"scene": str(s), "query": str(q), "episodes": int(n)} for (s, q), n in g.items()]


def benchmark_summary(episodes: pd.DataFrame, roles: Roles, units: Mapping[str, str],
                      config: BenchmarkConfig, strata_definition: Mapping[str, Any]) -> dict[str, Any]:
    """summary.json's ``benchmark`` section (see the module docstring)."""
    out: dict[str, Any] = {
        "roles": roles.as_dict(), "agents": roles.agents(), "strata": list(PLAYABLE_STRATA),
        "episode_sets": list(EPISODE_SETS), "strata_definition": dict(strata_definition),
        "statistics_note": STATISTICS_NOTE, "bootstrap_samples": config.samples, "confidence": config.confidence,
        "permutation_samples": config.permutation_samples, "power": config.power, "protocols": {},
    }
    for protocol in sorted(episodes["protocol"].unique()):
        dp = episodes[episodes["protocol"] == protocol]
        out["protocols"][protocol] = {
            "unit": units.get(protocol, "nodes"),
            "strata_counts": strata_counts(dp, roles.random),
            "unreachable": unreachable_list(dp, roles.random),
            "sets": {name: _set_summary(_episode_set(dp, name), roles, config, protocol, name)
                     for name in EPISODE_SETS},
        }
    return out


def headline_metrics(benchmark: Mapping[str, Any], protocol: str = "objectnav", episode_set: str = "hard",
                     ) -> dict[str, Any]:
    """The dozen numbers of metrics.json: prior_gain of each embedding and of the
    cooccurrence prior, the floor's and the ceiling's SPL, the inverted-control
    p-values, and how many episodes, scenes and unreachable episodes there are."""
    protocols = benchmark.get("protocols", {})
    if not protocols:
        return {}
    if protocol not in protocols:
        protocol = sorted(protocols)[0]
    proto = protocols[protocol]
    s = proto["sets"][episode_set]
    roles = benchmark["roles"]
    agents = s["agents"]
    gain = {e: agents[e]["prior_gain"] for e in roles["embeddings"] if e in agents}
    if roles.get("cooccurrence_prior") in agents:
        gain[roles["cooccurrence_prior"]] = agents[roles["cooccurrence_prior"]]["prior_gain"]
    inverted_p = {c["a"]: c["sign_flip_p"] for c in s["comparisons"] if c["kind"] == "inverted"}
    return {
        "protocol": protocol, "episode_set": episode_set,
        "episodes": s["episodes"], "scenes": s["scenes"],
        "unreachable_episodes": proto["strata_counts"]["base"]["unreachable"],
        "prior_gain": gain,
        "SPL_random": agents.get(roles["random"], {}).get("SPL"),
        "SPL_scene_oracle_prior": agents.get(roles["scene_oracle_prior"], {}).get("SPL"),
        "inverted_sign_flip_p": inverted_p,
    }
