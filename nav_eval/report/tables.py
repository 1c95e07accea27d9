"""The report's tables: the benchmark's headline (prior_gain on the hard stratum),
its scene-clustered comparisons, strata and controls; the paper's Table 1 layout
with the paper's numbers beside ours; the per-episode paired tests (appendix); the
models' metrics. Each is a :class:`Table` (plain strings, `code` spans marked
with backticks) that the templates of :mod:`nav_eval.report.document` render.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from kg.vocabulary import ROOM_TYPES
from nav_eval.core.metrics import BUCKET_LABELS
from nav_eval.report.paper import PAPER_TABLE1, paper_counterpart


def fmt(x: Any, nd: int = 3) -> str:
    """A number with ``nd`` decimals; "–" for a missing or non-finite one."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{nd}f}"


def _ci(v: Mapping[str, Any], key: str) -> str:
    ci = v.get(f"{key}_ci") or [None, None]
    return f"{fmt(v.get(key))} [{fmt(ci[0])}, {fmt(ci[1])}]"


@dataclass
class Table:
    header: list[str]
    rows: list[list[str]]
    caption: str = ""
    #: the HTML element id (the headline table's is "headline")
    id: str = ""

    def markdown(self) -> str:
        out = [f"| {' | '.join(self.header)} |", f"|{'|'.join('---' for _ in self.header)}|"]
        out += [f"| {' | '.join(r)} |" for r in self.rows]
        text = "\n".join(out)
        return (f"{self.caption}\n\n{text}" if self.caption else text) + "\n"


def table1(summary: Mapping[str, Any], protocol: str) -> Table:
    """Room type × agent: our SR/SPL (95% CI) and SPL by l bucket (successful
    episodes only), the paper's counterpart row beside it (seed protocol only: the
    paper's own success rule and accounting)."""
    proto = summary["protocols"][protocol]
    agents = list(proto["agents"])
    unit = proto.get("unit", "nodes")
    with_paper = protocol == "seed"
    labels = BUCKET_LABELS if unit == "nodes" else ("l<2.5m", "2.5<=l<5m", "l>=5m")
    header = ["Room type", "Agent", "episodes", "SR [95% CI]", "SPL [95% CI]", *(f"SPL {b}†" for b in labels)]
    if with_paper:
        header += ["paper row", "paper SR / SPL", *(f"paper {b}" for b in BUCKET_LABELS)]
    rows = []
    for rt in (*ROOM_TYPES, "overall"):
        for agent in agents:
            v = proto["agents"][agent].get(rt)
            if v is None:
                continue
            b = v["SPL_by_l_successful_only"]
            prow = paper_counterpart(agent)
            paper = PAPER_TABLE1.get(rt, {}).get(prow) if prow else None
            row = [
                rt, agent, str(v["episodes"]), _ci(v, "SR"), _ci(v, "SPL"),
                *(f"{fmt(b[k]['SPL_successful'])} (n={b[k]['n_successful']})" for k in BUCKET_LABELS),
            ]
            if with_paper:
                row += [prow or "–", f"{fmt(paper[0])} / {fmt(paper[1])}" if paper else "–",
                        *((fmt(x) for x in paper[2:]) if paper else ("–",) * 3)]
            rows.append(row)
    cap = (f"Protocol `{protocol}` (lengths in {unit}). † SPL by l bucket is averaged over successful "
           f"episodes only, as the paper's Table 1.")
    if with_paper:
        cap += (" Paper: its own Unity runs on all 30 scenes per room type (a different simulator and sight: "
                "beside ours for comparison, not a target).")
    else:
        cap += " The paper has no numbers under this protocol."
    if proto.get("agents", {}).get("oracle"):
        cap += " `oracle` walks the shortest path: its SR is the ceiling of the protocol."
    return Table(header, rows, cap)


def paired_table(summary: Mapping[str, Any]) -> Table:
    rows = []
    for protocol, proto in summary["protocols"].items():
        best = proto.get("best_language_baseline")
        for agent, t in proto.get("paired_vs_best_language", {}).items():
            if not t.get("episodes"):
                continue
            ci = t["SPL_diff_ci"]
            rows.append([protocol, agent, best or "–", str(t["episodes"]), fmt(t["SPL_diff"]),
                         f"[{fmt(ci[0])}, {fmt(ci[1])}]", fmt(t["SR_diff"]), f"{t['wilcoxon_p']:.3g}"])
    return Table(["protocol", "agent", "vs best language baseline", "paired episodes", "ΔSPL", "95% CI",
                  "ΔSR", "Wilcoxon p"], rows,
                 "Appendix, per-episode statistics: paired comparison on identical episodes, the interval and the "
                 "Wilcoxon test treating every episode as independent (too narrow: episodes cluster in scenes; the "
                 "benchmark sections use scene-clustered statistics).")


def _ci_text(value: Any, ci: Any, nd: int = 3) -> str:
    ci = ci or [None, None]
    return f"{fmt(value, nd)} [{fmt(ci[0], nd)}, {fmt(ci[1], nd)}]"


def p_text(p: Any) -> str:
    """A p-value: 3 significant digits; "<0.001" below that."""
    if p is None or (isinstance(p, float) and not math.isfinite(p)):
        return "–"
    return "<0.001" if p < 0.001 else f"{p:.3g}"


def role_of(agent: str, roles: Mapping[str, Any]) -> str:
    if agent in roles.get("embeddings", []):
        return "embedding"
    if agent in roles.get("inverted", {}).values():
        return "control: inverted embedding"
    names = {roles.get("floor"): "control: the floor (a fixed random type-to-type table, seeds pooled)",
             roles.get("random"): "control: random sub-goal at every scan (reported, not the floor)",
             roles.get("type_oracle_prior"): "privileged control: static ceiling (the evaluation scenes' own mean "
                                             "type distances; never exported or served)",
             roles.get("scene_oracle_prior"): "privileged control: scene ceiling (where the target is in this scene)",
             roles.get("cooccurrence_prior"): "control: training-scene cooccurrence counts, no embedding",
             roles.get("oracle"): "control: shortest path (protocol ceiling)"}
    names.pop(None, None)
    return names.get(agent, "")


def benchmark_set(summary: Mapping[str, Any], protocol: str, stratum: str,
                  group: str | None = None) -> Mapping[str, Any] | None:
    """One episode set of one protocol and scene group (None: every evaluated scene)."""
    bench = summary.get("benchmark", {})
    proto = bench.get("protocols", {}).get(protocol, {})
    if group:
        proto = proto.get("splits", {}).get(group, {})
    got: Mapping[str, Any] | None = proto.get("sets", {}).get(stratum)
    return got


def group_text(group: str | None) -> str:
    return f"the `{group}` scenes" if group else "every evaluated scene"


def headline_table(summary: Mapping[str, Any], protocol: str, stratum: str, group: str | None = None,
                   table_id: str = "headline") -> Table:
    """Per agent (embeddings by SPL, then the controls): SPL, prior_gain, static_gain,
    the generalisation gap and SR, each with its scene-level interval."""
    bench = summary["benchmark"]
    roles = bench["roles"]
    s = benchmark_set(summary, protocol, stratum, group) or {"agents": {}, "episodes": 0, "scenes": 0}
    agents = s["agents"]
    emb = sorted([a for a in roles["embeddings"] if a in agents], key=lambda a: (-agents[a]["SPL"], a))
    order = [*emb, *[a for a in bench["agents"] if a not in emb and a in agents]]
    rows = []
    for a in order:
        v = agents[a]
        rows.append([a, role_of(a, roles), _ci_text(v["SPL"], v["SPL_ci"]),
                     _ci_text(v["prior_gain"], v["prior_gain_ci"]),
                     _ci_text(v.get("static_gain"), v.get("static_gain_ci")),
                     _ci_text(v.get("generalisation_gap"), v.get("generalisation_gap_ci")),
                     _ci_text(v["SR"], v["SR_ci"])])
    unit = bench["protocols"][protocol]["unit"]
    cap = (f"The `{stratum}` stratum under `{protocol}` on {group_text(group)} ({s['episodes']} episodes in "
           f"{s['scenes']} scenes, lengths in {unit}). Every value is a mean over scenes of per-scene means with a "
           f"95% Student-t interval on the scene means (gains: delta-method). prior_gain = (SPL − SPL_floor) / "
           f"(SPL_scene-oracle-prior − SPL_floor); static_gain = (SPL − SPL_floor) / (SPL_type-oracle-prior − "
           f"SPL_floor): 0 = no better than the fixed-random floor, 1 = as good as the static ceiling; generalisation "
           f"gap = SPL_type-oracle-prior − SPL (what a static type-to-type table could still win).")
    seeds = s.get("floor_seeds")
    if seeds:
        cap += (f" The floor pools {len(seeds['SPL'])} seeds of a fixed random table: their SPL "
                f"{fmt(seeds['SPL_min'])}–{fmt(seeds['SPL_max'])} (sd {fmt(seeds['SPL_sd'])}).")
    if s.get("context_gap") is not None:
        cap += (f" Headroom: the static ceiling is {_ci_text(s.get('static_headroom'), s.get('static_headroom_ci'))} "
                f"SPL above the floor; the context gap (scene-oracle − type-oracle, what needs the scene itself) is "
                f"{_ci_text(s['context_gap'], s.get('context_gap_ci'))}.")
    return Table(["agent", "role", "SPL [95% CI]", "prior_gain [95% CI]", "static_gain [95% CI]",
                  "generalisation gap [95% CI]", "SR [95% CI]"], rows, cap, id=table_id)


def comparisons_table(summary: Mapping[str, Any], protocol: str, stratum: str, table_id: str = "",
                      group: str | None = None) -> Table:
    s = benchmark_set(summary, protocol, stratum, group) or {"comparisons": []}
    bench = summary["benchmark"]
    rows = []
    for c in s["comparisons"]:
        rows.append([c["a"], c["b"], c["kind"], str(c["scenes"]), _ci_text(c["SPL_diff"], c["SPL_diff_ci"]),
                     f"{c['scenes_a_better']} / {c['scenes_b_better']}", p_text(c["sign_flip_p"]),
                     p_text(c.get("sign_flip_p_holm")), p_text(c["wilcoxon_scene_p"]),
                     p_text(c.get("wilcoxon_scene_p_holm")), fmt(c["min_detectable_diff"])])
    cap = (f"`{stratum}` stratum, `{protocol}`, {group_text(group)}: paired on identical episodes. ΔSPL = SPL(a) − "
           f"SPL(b), the mean over scenes of per-scene mean differences, with its 95% t interval; p-values of a "
           f"sign-flip permutation test ({bench['permutation_samples']} flips) and a Wilcoxon signed-rank test on "
           f"the same per-scene differences, each with its Holm-adjusted value (family: the "
           f"{len(s['comparisons'])} comparisons of this table); power line = the smallest per-scene mean ΔSPL "
           f"detectable at {int(round(100 * bench['power']))}% power (two-sided, α = "
           f"{1 - bench['confidence']:.2f}) with this many scenes.")
    return Table(["a", "b", "kind", "scenes", "ΔSPL [95% CI]", "scenes a > b / a < b", "sign-flip p", "Holm p",
                  "Wilcoxon p", "Wilcoxon Holm p", "power line ΔSPL"], rows, cap, id=table_id)


def strata_counts_table(summary: Mapping[str, Any]) -> Table:
    bench = summary["benchmark"]
    d = bench["strata_definition"]
    rows = []
    for protocol, proto in bench["protocols"].items():
        c = proto["strata_counts"]
        b = c["base"]
        rows.append([protocol, str(c["base_total"]), str(b["trivial"]), str(b["medium"]), str(b["hard"]),
                     str(b["unreachable"]), str(c["hard_extra"]), str(c["hard_total"])])
    cap = (f"Episodes per agent. `trivial`: the start scan shows the target above the visibility threshold "
           f"({d['visible_area_threshold']}) or the start is within the success distance; `hard`: not trivial and "
           f"l ≥ {fmt(d['hard_min_nodes'], 1)} A* nodes (`seed`) / {fmt(d['hard_min_metres'], 2)} m (`objectnav`); "
           f"`medium`: the rest; `unreachable`: no cell of the start's component lets the protocol succeed (left out "
           f"of every strata mean). Base episodes: {d['starts_per_pair']} start cells per (scene, query type); the "
           f"hard supplement adds up to {d['hard_starts_per_pair']} hard start cells per pair and protocol.")
    return Table(["protocol", "base episodes", "trivial", "medium", "hard", "unreachable", "hard supplement",
                  "hard total"], rows, cap)


def strata_table(summary: Mapping[str, Any], protocol: str) -> Table:
    """Agent × episode set: SPL [clustered CI] and prior_gain."""
    bench = summary["benchmark"]
    sets = bench["episode_sets"]
    proto = bench["protocols"][protocol]["sets"]
    rows = []
    for a in bench["agents"]:
        row = [a]
        for name in sets:
            v = proto[name]["agents"].get(a)
            row.append(_ci_text(v["SPL"], v["SPL_ci"]) if v else "–")
            row.append(fmt(v["prior_gain"]) if v else "–")
        rows.append(row)
    header = ["agent"]
    for name in sets:
        header += [f"{name} SPL [95% CI] (n={proto[name]['episodes']})", f"{name} prior_gain"]
    cap = (f"Protocol `{protocol}`, every evaluated scene, per stratum (`all` = every base episode except the "
           f"unreachable ones). Scene-level t intervals; prior_gain is left out (–) where the privileged prior does "
           f"not clearly beat the floor (its interval over the floor includes 0).")
    return Table(header, rows, cap)


def controls_table(summary: Mapping[str, Any], stratum: str = "hard") -> Table:
    bench = summary["benchmark"]
    roles = bench["roles"]
    controls = [a for a in bench["agents"] if a not in roles["embeddings"]]
    rows = []
    for a in controls:
        row = [a, role_of(a, roles)]
        for protocol in bench["protocols"]:
            v = bench["protocols"][protocol]["sets"][stratum]["agents"].get(a)
            row.append(_ci_text(v["SPL"], v["SPL_ci"]) if v else "–")
        rows.append(row)
    cap = (f"The controls on the `{stratum}` stratum, every evaluated scene (SPL, scene-level 95% t intervals). "
           f"`inverted-<model>`: the same embedding, least similar first. `fixed-random` (the floor): a random score "
           f"per (query type, candidate type), the same through every episode, seeds pooled. `random`: a random "
           f"candidate at every scan. `type-oracle-prior` (privileged, never exported or served): minus the mean over "
           f"the evaluated scenes of the per-scene minimum geodesic between the two types. `scene-oracle-prior` "
           f"(privileged): among the visible objects, the one whose nearest instance of the target type is "
           f"geodesically closest. `cooccurrence-prior`: how often a type sits near, holds or shares a room with the "
           f"target type in the training scenes' relations (Laplace-smoothed), no embedding.")
    return Table(["control", "what it is", *(f"`{p}` SPL [95% CI]" for p in bench["protocols"])], rows, cap)


def unreachable_table(summary: Mapping[str, Any], limit: int = 40) -> Table:
    rows = []
    for protocol, proto in summary["benchmark"]["protocols"].items():
        by_scene: dict[str, list[str]] = {}
        for u in proto["unreachable"]:
            by_scene.setdefault(u["scene"], []).append(f"{u['query']} ({u['episodes']})")
        for scene in sorted(by_scene)[:limit]:
            rows.append([protocol, scene, ", ".join(by_scene[scene])])
    return Table(["protocol", "scene", "query types (episodes)"], rows,
                 "Unreachable episodes: counted, never averaged (no cell of the start's component lets the protocol "
                 "succeed).")


def episode_ci_table(summary: Mapping[str, Any], protocol: str, stratum: str, group: str | None = None) -> Table:
    """Appendix: the scene-level interval beside the per-episode one, and their width ratio."""
    s = benchmark_set(summary, protocol, stratum, group) or {"agents": {}}
    rows = [[a, fmt(v["SPL"]), f"[{fmt(v['SPL_ci'][0])}, {fmt(v['SPL_ci'][1])}]", fmt(v.get("SPL_episode_weighted")),
             f"[{fmt(v['SPL_ci_episodes'][0])}, {fmt(v['SPL_ci_episodes'][1])}]", fmt(v["design_effect"], 2)]
            for a, v in s["agents"].items()]
    return Table(["agent", "SPL (scene means)", "scene-level 95% CI", "SPL (episode-weighted)", "per-episode 95% CI",
                  "width ratio"], rows,
                 f"`{stratum}` stratum, `{protocol}`, {group_text(group)}: the per-episode interval of the "
                 f"episode-weighted SPL treats every episode as independent; the scene-level one (used everywhere "
                 f"else) is this many times wider.")


def coverage_summary_table(coverage: Any) -> Table:
    """Per embedding and role (query / candidate): how many of the types played it
    has, and the names it lacks ("none" when it has them all)."""
    rows = []
    for (e, r), g in coverage.groupby(["embedding", "role"], sort=True):
        miss = sorted(g[~g["present"]]["name"])
        rows.append([e, r, f"{int(g['present'].sum())} / {len(g)}",
                     (", ".join(miss[:12]) + (" …" if len(miss) > 12 else "")) if miss else "none"])
    return Table(["embedding", "role", "types it has / types played", "missing names"], rows,
                 "Coverage of the types the episodes use (queries) and the scenes show (candidates): a name an "
                 "embedding lacks ranks last as a sub-goal.")


def _get(d: Mapping[str, Any], *keys: str) -> Any:
    low = {str(k).lower(): v for k, v in d.items()}
    for k in keys:
        if k.lower() in low:
            return low[k.lower()]
    return None


def model_metrics_tables(models: Mapping[str, Mapping[str, Any]]) -> list[Table]:
    """Compact: link prediction (MRR, Hits@1/3/10 per split) of the models that report
    it, the intrinsic receptacle check (hit rate against chance) of those that run it."""
    lp, intrinsic = [], []
    for model in sorted(models):
        m = models[model]
        for split in ("train", "valid", "test"):
            v = m.get(split)
            if isinstance(v, Mapping) and _get(v, "mrr") is not None:
                lp.append([model, split, str(_get(v, "count") or "–"), fmt(_get(v, "mrr")),
                           *(fmt(_get(v, f"hits@{k}")) for k in (1, 3, 10))])
        check = m.get("intrinsic_receptacle_top_k")
        if isinstance(check, Mapping):
            rnd = check.get("random_vectors") or {}
            intrinsic.append([model, str(check.get("queries", "–")), str(check.get("k", "–")),
                              fmt(check.get("hit_rate")), fmt(check.get("chance")),
                              f"{fmt(rnd.get('mean'))} ± {fmt(rnd.get('std'))}" if rnd else "–"])
    out = []
    if lp:
        out.append(Table(["model", "split", "triples", "MRR", "Hits@1", "Hits@3", "Hits@10"], lp,
                         "Filtered link prediction on the knowledge graph's held-out triples."))
    if intrinsic:
        out.append(Table(["model", "queries", "k", "hit rate", "chance", "random vectors (mean ± sd)"], intrinsic,
                         "Intrinsic check: a small object's true receptacle among its k most similar receptacle "
                         "types (unseen scenes), against chance and against random vectors."))
    return out
