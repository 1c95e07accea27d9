"""The benchmark summary: strata, controls, ``prior_gain``, ``static_gain`` and
scene-level statistics.

From the per-episode table of every agent (embeddings and controls, the same
episodes for all, see :mod:`nav_eval.evaluation.episodes`), per protocol, *scene group* and
*episode set*:

- scene groups: the evaluated scenes (``nav.split``; ``protocols[p]["sets"]``) and
  each of their splits apart (``protocols[p]["splits"]["test" | "val"]["sets"]``):
  the headline is the ``test`` scenes only; ``val`` is where choices may be tuned.
- episode sets: ``all`` (the base episodes, the paper-layout tables' episodes, less
  the ``unreachable`` ones); ``trivial`` and ``medium`` (the base episodes of that
  stratum); ``hard`` (the base episodes of that stratum plus the hard supplement).
  ``unreachable`` episodes are counted and listed, never averaged.
- the estimand (:class:`nav_eval.benchmark.stats.SceneMeans`): every quantity (SR, SPL, a
  difference) is the mean over scenes of its per-scene mean, with Student's t interval
  on the per-scene means; the paired tests (sign-flip, Wilcoxon) test the same
  per-scene mean difference. The episode-weighted SPL and the per-episode interval
  stay beside them (appendix).
- the floor is ``fixed-random`` (the seeds of :func:`nav_eval.benchmark.controls.fixed_random_score`
  pooled: an episode's value is the mean over the seeds; their spread is shown):
  ``prior_gain`` = (SPL − SPL_floor) / (SPL_scene-oracle-prior − SPL_floor) and
  ``static_gain`` = (SPL − SPL_floor) / (SPL_type-oracle-prior − SPL_floor), each a
  ratio of scene means with its delta-method t interval, where its headroom is clearly
  positive (the headroom's interval above 0; else null). The headroom decomposition:
  ``generalisation_gap`` = SPL_type-oracle − SPL (what a static table could still
  win), ``context_gap`` = SPL_scene-oracle − SPL_type-oracle (what needs the scene).
- retraining seeds (``bench.seeds``): a trained model retrained with each seed is
  played once per seed on the same episodes (its main seed's agent under its own name,
  ``Roles.model_seeds``) and pooled as one agent, each episode's value the mean over
  its seeds, the seeds' spread shown (``model_seeds``); its intervals and those of
  its differences resample scenes and seeds together
  (:func:`nav_eval.benchmark.stats.two_level_interval`), the paired tests stay on the scenes.
- paired comparisons (each embedding against its inversion, the cooccurrence prior,
  the floor and the type-oracle prior; every pair of embeddings; the cooccurrence
  prior against the floor; the floor against the per-scan ``random``; the scene
  oracle against the type oracle): ΔSPL with its t interval, the sign-flip and
  Wilcoxon p-values on per-scene mean differences, each beside its Holm-adjusted
  value (the family: every comparison of one protocol × scene group × episode set),
  and the power line (:mod:`nav_eval.benchmark.stats`).
"""
from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from kg.params import default_of
from nav_eval.benchmark.controls import (
    COOCCURRENCE_PRIOR,
    FIXED_RANDOM,
    ORACLE,
    RANDOM,
    SCENE_ORACLE_PRIOR,
    TYPE_ORACLE_PRIOR,
)
from nav_eval.benchmark.stats import SceneMeans, episode_normal_ci, holm, paired_scene_test
from nav_eval.choices import PLAYABLE_STRATA
from nav_eval.config import NavConfig
from nav_eval.evaluation.episodes import BASE_SET, stable_seed

EPISODE_SETS = ("all", *PLAYABLE_STRATA)
#: the scene splits reported apart (each a scene group of its own); the headline's is the first
SCENE_GROUPS = ("test", "val")
HEADLINE_SPLIT = "test"
#: the family over which the p-values are Holm-adjusted
HOLM_FAMILY = "every paired comparison of one protocol, scene group and episode set"
STATISTICS_NOTE = (
    "Every quantity is a mean over scenes of per-scene means (each scene counts once), with Student's t "
    "interval on the per-scene means (ratios such as prior_gain: the delta-method t interval); the paired "
    "tests (sign-flip permutation, Wilcoxon signed-rank) test the same per-scene mean differences, and each "
    "p-value stands beside its Holm-adjusted value (family: " + HOLM_FAMILY + "). The power line is the "
    "smallest per-scene mean difference detectable at the stated power with this many scenes. Values marked "
    "'episodes' treat every episode as independent (appendix only)."
)


def seed_agent_name(model: str, seed: int) -> str:
    """The agent of a retraining seed of ``model`` (its main seed plays as ``model``)."""
    return f"{model}-seed{seed}"


def model_seed_agents(seeds: Mapping[str, Sequence[int]]) -> dict[str, tuple[str, ...]]:
    """:attr:`Roles.model_seeds` of each model's retraining seeds (the main seed apart)."""
    return {m: (m, *(seed_agent_name(m, s) for s in more)) for m, more in seeds.items() if more}

#: how a retrained model's intervals differ (summary.json, with retraining seeds only)
SEEDS_NOTE = (
    "A model retrained with several seeds (roles.model_seeds) is its seeds pooled per episode; its intervals and "
    "those of every comparison with it are over scenes and seeds (crossed random effects, the generalised "
    "pivotal interval of nav_eval.benchmark.stats.two_level_interval); its tests stay on the per-scene differences."
)


@dataclass(frozen=True)
class Roles:
    """Which agent plays which part: embeddings, their inversions, the controls.

    ``floor`` is the pooled name of the agents ``floor_seeds`` (each episode's value
    the mean over them); without seeds the per-scan ``random`` is the floor."""

    embeddings: tuple[str, ...]
    inverted: Mapping[str, str] = field(default_factory=dict)  # embedding -> its inverted control
    random: str = RANDOM
    ceiling: str = SCENE_ORACLE_PRIOR
    cooccurrence: str | None = COOCCURRENCE_PRIOR
    oracle: str = ORACLE
    floor_seeds: tuple[str, ...] = ()
    static_ceiling: str | None = TYPE_ORACLE_PRIOR
    floor_name: str = FIXED_RANDOM
    #: a model retrained with several seeds: its name -> the agents of its seeds (the
    #: main seed's first, under the model's own name), pooled as the model
    model_seeds: Mapping[str, tuple[str, ...]] = field(default_factory=dict)

    @property
    def floor(self) -> str:
        return self.floor_name if self.floor_seeds else self.random

    def agents(self) -> list[str]:
        """Every agent of the benchmark, in report order (the floor pooled)."""
        out = [*self.embeddings, *(self.inverted[e] for e in self.embeddings if e in self.inverted)]
        if self.cooccurrence:
            out.append(self.cooccurrence)
        if self.floor_seeds:
            out.append(self.floor)
        out.append(self.random)
        if self.static_ceiling:
            out.append(self.static_ceiling)
        return [*out, self.ceiling, self.oracle]

    def played(self) -> list[str]:
        """The agents of the episode table this benchmark reads (the floor's seeds and the
        retrained models' other seeds apart)."""
        more = [a for seeds in self.model_seeds.values() for a in seeds[1:]]
        return [a for a in self.agents() if a != self.floor_name or not self.floor_seeds] + list(self.floor_seeds) \
            + more

    def comparisons(self) -> list[tuple[str, str, str]]:
        """(a, b, kind) of every paired comparison reported."""
        out = []
        for e in self.embeddings:
            if e in self.inverted:
                out.append((e, self.inverted[e], "inverted"))
            if self.cooccurrence:
                out.append((e, self.cooccurrence, "cooccurrence"))
            out.append((e, self.floor, "floor"))
            if self.static_ceiling:
                out.append((self.static_ceiling, e, "generalisation gap"))
        out += [(a, b, "embeddings") for a, b in itertools.combinations(self.embeddings, 2)]
        if self.cooccurrence:
            out.append((self.cooccurrence, self.floor, "floor"))
        if self.floor_seeds:
            out.append((self.floor, self.random, "consistency"))
        if self.static_ceiling:
            out.append((self.ceiling, self.static_ceiling, "context gap"))
        return out

    def as_dict(self) -> dict[str, Any]:
        return {"embeddings": list(self.embeddings), "inverted": dict(self.inverted), "random": self.random,
                "scene_oracle_prior": self.ceiling, "cooccurrence_prior": self.cooccurrence, "oracle": self.oracle,
                "floor": self.floor, "floor_seeds": list(self.floor_seeds), "type_oracle_prior": self.static_ceiling,
                **({"model_seeds": {m: list(a) for m, a in self.model_seeds.items()}} if self.model_seeds else {})}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Roles:
        """The roles of :meth:`as_dict`."""
        return cls(tuple(d["embeddings"]), dict(d["inverted"]), random=d["random"], ceiling=d["scene_oracle_prior"],
                   cooccurrence=d.get("cooccurrence_prior"), oracle=d["oracle"],
                   floor_seeds=tuple(d.get("floor_seeds") or ()), static_ceiling=d.get("type_oracle_prior"),
                   floor_name=d.get("floor") or FIXED_RANDOM,
                   model_seeds={m: tuple(a) for m, a in (d.get("model_seeds") or {}).items()})


@dataclass(frozen=True)
class BenchmarkConfig:
    """The benchmark statistics' settings (:meth:`NavConfig.benchmark`; the defaults are NavConfig's)."""

    samples: int = int(default_of(NavConfig, "bootstrap_samples"))
    confidence: float = float(default_of(NavConfig, "confidence"))
    permutation_samples: int = int(default_of(NavConfig, "permutation_samples"))
    power: float = float(default_of(NavConfig, "power"))
    seed: int = int(default_of(NavConfig, "seed"))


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


def _width_ratio(ci: Sequence[float | None], ci_ep: Sequence[float | None]) -> float | None:
    lo, hi, elo, ehi = (*ci, *ci_ep)
    if lo is None or hi is None or elo is None or ehi is None or not ehi > elo:
        return None
    return (hi - lo) / (ehi - elo)


def _clearly_positive(ci: Sequence[float | None]) -> bool:
    return ci[0] is not None and ci[0] > 0


def _set_summary(d: pd.DataFrame, roles: Roles, cfg: BenchmarkConfig, protocol: str, name: str,
                 group: str = "") -> dict[str, Any]:
    agents = roles.agents()
    if len(d) == 0:
        return {"episodes": 0, "scenes": 0, "agents": {}, "comparisons": []}
    keys, per = _paired_matrix(d, roles.played())
    sm = SceneMeans(keys["scene"].tolist(), cfg.confidence)
    spl = {a: per[a]["spl"].to_numpy(np.float64) for a in per}
    sr = {a: per[a]["success"].to_numpy(np.float64) for a in per}
    # a retrained model: (seeds, episodes) for the intervals over scenes and seeds, its
    # per-episode mean over the seeds as its value (nav_eval.benchmark.stats)
    seeded_spl = {m: np.stack([spl[a] for a in seeds]) for m, seeds in roles.model_seeds.items() if len(seeds) > 1}
    seeded_sr = {m: np.stack([sr[a] for a in seeds]) for m, seeds in roles.model_seeds.items() if len(seeds) > 1}
    seed_agent_spl = {a: sm.mean(spl[a]) for seeds in roles.model_seeds.values() if len(seeds) > 1 for a in seeds}
    for m in seeded_spl:
        spl[m], sr[m] = seeded_spl[m].mean(axis=0), seeded_sr[m].mean(axis=0)
    if roles.floor_seeds:
        spl[roles.floor] = np.mean([spl[a] for a in roles.floor_seeds], axis=0)
        sr[roles.floor] = np.mean([sr[a] for a in roles.floor_seeds], axis=0)
    f, c = spl[roles.floor], spl[roles.ceiling]
    t = spl[roles.static_ceiling] if roles.static_ceiling else None
    headroom_ci = sm.mean_ci(c - f)
    # a gain divides by the ceiling's gain over the floor: only where that gain is
    # clearly positive (its interval above 0), else it is noise over noise
    has_headroom = _clearly_positive(headroom_ci)
    static_ci = sm.mean_ci(t - f) if t is not None else [None, None]
    has_static = t is not None and _clearly_positive(static_ci)
    def spl_of(a: str) -> np.ndarray:
        """An agent's per-episode SPL for the intervals: (seeds, episodes) when retrained."""
        return seeded_spl.get(a, spl[a])

    out_agents: dict[str, Any] = {}
    for a in agents:
        y = spl_of(a)
        ci = sm.mean_ci(y)
        ci_ep = episode_normal_ci(spl[a], cfg.confidence)
        v: dict[str, Any] = {
            "SR": sm.mean(sr[a]), "SR_ci": sm.mean_ci(seeded_sr.get(a, sr[a])),
            "SPL": sm.mean(spl[a]), "SPL_ci": ci, "SPL_episode_weighted": float(spl[a].mean()),
            "SPL_ci_episodes": ci_ep, "design_effect": _width_ratio(ci, ci_ep),
            "prior_gain": sm.ratio(spl[a] - f, c - f) if has_headroom else None,
            "prior_gain_ci": sm.ratio_ci(y - f, c - f) if has_headroom else [None, None],
            "static_gain": sm.ratio(spl[a] - f, t - f) if has_static and t is not None else None,
            "static_gain_ci": sm.ratio_ci(y - f, t - f) if has_static and t is not None else [None, None],
        }
        if t is not None:
            v["generalisation_gap"] = sm.mean(t - spl[a])
            v["generalisation_gap_ci"] = sm.mean_ci(t - y)
        if a in seeded_spl:
            v["seeds"] = len(seeded_spl[a])
        out_agents[a] = v
    comparisons: list[dict[str, Any]] = []
    for a, b, kind in roles.comparisons():
        test = paired_scene_test(sm, spl_of(a), spl_of(b), cfg.permutation_samples,
                                 _rng(cfg.seed, "sign-flip", protocol, group, name, a, b), cfg.power)
        comparisons.append({"a": a, "b": b, "kind": kind, **test})
    for key in ("sign_flip_p", "wilcoxon_scene_p"):
        raw: list[float | None] = [c[key] for c in comparisons]
        for comp, adjusted in zip(comparisons, holm(raw)):
            comp[f"{key}_holm"] = adjusted
    out: dict[str, Any] = {"episodes": int(len(keys)), "scenes": sm.n_scenes,
                           "headroom": sm.mean(c - f), "headroom_ci": headroom_ci,
                           "hard_extra": int((per[roles.played()[0]]["episode_set"] != BASE_SET).sum()),
                           "agents": out_agents, "comparisons": comparisons, "holm_family_size": len(comparisons)}
    if t is not None:
        out.update(static_headroom=sm.mean(t - f), static_headroom_ci=static_ci,
                   context_gap=sm.mean(c - t), context_gap_ci=sm.mean_ci(c - t))
    if seeded_spl:
        spread = {}
        for m in seeded_spl:
            per_seed = {a: seed_agent_spl[a] for a in roles.model_seeds[m]}
            arr = np.asarray(list(per_seed.values()))
            spread[m] = {"SPL": per_seed, "SPL_sd": float(arr.std(ddof=1)), "SPL_min": float(arr.min()),
                         "SPL_max": float(arr.max())}
        out["model_seeds"] = spread
    if roles.floor_seeds:
        seed_spl = {a: sm.mean(spl[a]) for a in roles.floor_seeds}
        values = np.asarray(list(seed_spl.values()))
        out["floor_seeds"] = {
            "SPL": seed_spl, "SPL_sd": float(values.std(ddof=1)) if len(values) > 1 else None,
            "SPL_min": float(values.min()), "SPL_max": float(values.max()),
            "prior_gain": {a: sm.ratio(spl[a] - f, c - f) if has_headroom else None for a in roles.floor_seeds},
        }
    return out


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
                      config: BenchmarkConfig, strata_definition: Mapping[str, Any],
                      scene_splits: Mapping[str, str] | None = None) -> dict[str, Any]:
    """summary.json's ``benchmark`` section (see the module docstring); ``scene_splits``
    (scene -> split) makes the per-split scene groups (:data:`SCENE_GROUPS`)."""
    splits = dict(scene_splits or {})
    groups = [g for g in SCENE_GROUPS if g in set(splits.values())]
    out: dict[str, Any] = {
        "roles": roles.as_dict(), "agents": roles.agents(), "strata": list(PLAYABLE_STRATA),
        "episode_sets": list(EPISODE_SETS), "strata_definition": dict(strata_definition),
        "statistics_note": STATISTICS_NOTE, "estimand": "mean over scenes of per-scene means",
        "interval": "Student's t on the per-scene means (ratios: delta method)", "holm_family": HOLM_FAMILY,
        "scene_groups": groups, "headline_split": HEADLINE_SPLIT if HEADLINE_SPLIT in groups else None,
        "confidence": config.confidence, "permutation_samples": config.permutation_samples, "power": config.power,
        "protocols": {},
    }
    if roles.model_seeds:
        out["interval_seeds"] = SEEDS_NOTE
    for protocol in sorted(episodes["protocol"].unique()):
        dp = episodes[episodes["protocol"] == protocol]
        by_group = {}
        for g in groups:
            dg = dp[dp["scene"].map(splits).eq(g)]
            by_group[g] = {"scenes": sorted(set(dg["scene"].astype(str).unique())),
                           "sets": {name: _set_summary(_episode_set(dg, name), roles, config, protocol, name, g)
                                    for name in EPISODE_SETS}}
        out["protocols"][protocol] = {
            "unit": units.get(protocol, "nodes"),
            "strata_counts": strata_counts(dp, roles.random),
            "unreachable": unreachable_list(dp, roles.random),
            "sets": {name: _set_summary(_episode_set(dp, name), roles, config, protocol, name)
                     for name in EPISODE_SETS},
            "splits": by_group,
        }
    return out


def scene_group(benchmark: Mapping[str, Any], protocol: str, group: str | None = None) -> Mapping[str, Any]:
    """The sets of one protocol and scene group (``None`` or an absent group: every
    evaluated scene)."""
    proto = benchmark["protocols"][protocol]
    if group and group in proto.get("splits", {}):
        sets: Mapping[str, Any] = proto["splits"][group]["sets"]
        return sets
    all_sets: Mapping[str, Any] = proto["sets"]
    return all_sets


def headline_metrics(benchmark: Mapping[str, Any], protocol: str = "objectnav", episode_set: str = "hard",
                     ) -> dict[str, Any]:
    """The few numbers of metrics.json (what `dvc metrics show` lists; summary.json has
    every figure), on the headline scene group (the ``test`` scenes when there are
    any): prior_gain of each embedding and of the cooccurrence prior with the
    Holm-adjusted p-value of its test above the floor, the floor's and the scene
    ceiling's SPL, and how many episodes and scenes there are."""
    protocols = benchmark.get("protocols", {})
    if not protocols:
        return {}
    if protocol not in protocols:
        protocol = sorted(protocols)[0]
    group = benchmark.get("headline_split")
    s = scene_group(benchmark, protocol, group)[episode_set]
    roles = benchmark["roles"]
    agents = s["agents"]
    scored = [e for e in roles["embeddings"] if e in agents]
    if roles.get("cooccurrence_prior") in agents:
        scored.append(roles["cooccurrence_prior"])
    return {
        "protocol": protocol, "episode_set": episode_set, "scene_group": group or "evaluated",
        "episodes": s["episodes"], "scenes": s["scenes"],
        "prior_gain": {e: agents[e]["prior_gain"] for e in scored},
        "above_floor_p_holm": {c["a"]: c["sign_flip_p_holm"] for c in s["comparisons"] if c["kind"] == "floor"},
        "SPL_floor": agents.get(roles.get("floor", roles["random"]), {}).get("SPL"),
        "SPL_scene_oracle_prior": agents.get(roles["scene_oracle_prior"], {}).get("SPL"),
    }
