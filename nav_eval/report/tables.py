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
from nav_eval.metrics import BUCKET_LABELS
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
    names = {roles.get("random"): "control: floor (random sub-goal)",
             roles.get("scene_oracle_prior"): "control: privileged prior (ceiling of sub-goal choosers)",
             roles.get("cooccurrence_prior"): "control: training-scene cooccurrence counts, no embedding",
             roles.get("oracle"): "control: shortest path (protocol ceiling)"}
    return names.get(agent, "")


def benchmark_set(summary: Mapping[str, Any], protocol: str, stratum: str) -> Mapping[str, Any] | None:
    bench = summary.get("benchmark", {})
    return bench.get("protocols", {}).get(protocol, {}).get("sets", {}).get(stratum)


def headline_table(summary: Mapping[str, Any], protocol: str, stratum: str) -> Table:
    """prior_gain per agent (embeddings by prior_gain, then the controls) with
    scene-clustered intervals, SPL and SR beside it."""
    bench = summary["benchmark"]
    roles = bench["roles"]
    s = benchmark_set(summary, protocol, stratum) or {"agents": {}, "episodes": 0, "scenes": 0}
    agents = s["agents"]
    emb = sorted([a for a in roles["embeddings"] if a in agents],
                 key=lambda a: (-(agents[a]["prior_gain"] if agents[a]["prior_gain"] is not None else -9), a))
    order = [*emb, *[a for a in bench["agents"] if a not in emb and a in agents]]
    rows = []
    for a in order:
        v = agents[a]
        rows.append([a, role_of(a, roles), _ci_text(v["prior_gain"], v["prior_gain_ci"]),
                     _ci_text(v["SPL"], v["SPL_ci"]), _ci_text(v["SR"], v["SR_ci"])])
    unit = bench["protocols"][protocol]["unit"]
    cap = (f"prior_gain = (SPL − SPL_random) / (SPL_scene-oracle-prior − SPL_random) on the `{stratum}` stratum "
           f"under `{protocol}` ({s['episodes']} episodes in {s['scenes']} scenes, lengths in {unit}): 0 = no better "
           f"than a random sub-goal, 1 = as good as the privileged prior. 95% intervals are scene-clustered "
           f"(bootstrap over scenes, {bench['bootstrap_samples']} replicates).")
    return Table(["agent", "role", "prior_gain [95% CI]", "SPL [95% CI]", "SR [95% CI]"], rows, cap, id="headline")


def comparisons_table(summary: Mapping[str, Any], protocol: str, stratum: str, table_id: str = "") -> Table:
    s = benchmark_set(summary, protocol, stratum) or {"comparisons": []}
    bench = summary["benchmark"]
    rows = []
    for c in s["comparisons"]:
        rows.append([c["a"], c["b"], str(c["scenes"]), str(c["episodes"]), _ci_text(c["SPL_diff"], c["SPL_diff_ci"]),
                     f"{c['scenes_a_better']} / {c['scenes_b_better']}", p_text(c["sign_flip_p"]),
                     p_text(c["wilcoxon_scene_p"]), fmt(c["min_detectable_diff"])])
    cap = (f"`{stratum}` stratum, `{protocol}`: paired on identical episodes. ΔSPL = SPL(a) − SPL(b) with a "
           f"scene-clustered 95% interval; p-values of a sign-flip permutation test "
           f"({bench['permutation_samples']} flips) and a Wilcoxon signed-rank test, both on per-scene mean "
           f"differences; power line = the smallest per-scene mean ΔSPL detectable at "
           f"{int(round(100 * bench['power']))}% power (two-sided, α = {1 - bench['confidence']:.2f}) with this "
           f"many scenes.")
    return Table(["a", "b", "scenes", "episodes", "ΔSPL [95% CI]", "scenes a > b / a < b", "sign-flip p",
                  "Wilcoxon p (scenes)", "power line ΔSPL"], rows, cap, id=table_id)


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
    cap = (f"Protocol `{protocol}`, per stratum (`all` = every base episode except the unreachable ones). Intervals "
           f"scene-clustered; prior_gain is left out (–) where the privileged prior does not clearly beat random "
           f"(its clustered interval over random includes 0).")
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
    cap = (f"The controls on the `{stratum}` stratum (SPL, scene-clustered 95% intervals). `inverted-<model>`: the "
           f"same embedding, least similar first. `scene-oracle-prior` (privileged): among the visible objects, the "
           f"one whose nearest instance of the target type is geodesically closest. `cooccurrence-prior`: how often "
           f"a type sits near, holds or shares a room with the target type in the training scenes' relations "
           f"(Laplace-smoothed), no embedding.")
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


def episode_ci_table(summary: Mapping[str, Any], protocol: str, stratum: str) -> Table:
    """Appendix: the clustered interval beside the per-episode one, and their width ratio."""
    s = benchmark_set(summary, protocol, stratum) or {"agents": {}}
    rows = [[a, fmt(v["SPL"]), f"[{fmt(v['SPL_ci'][0])}, {fmt(v['SPL_ci'][1])}]",
             f"[{fmt(v['SPL_ci_episodes'][0])}, {fmt(v['SPL_ci_episodes'][1])}]", fmt(v["design_effect"], 2)]
            for a, v in s["agents"].items()]
    return Table(["agent", "SPL", "scene-clustered 95% CI", "per-episode 95% CI", "width ratio"], rows,
                 f"`{stratum}` stratum, `{protocol}`: the per-episode interval treats every episode as independent; "
                 f"the scene-clustered one (used everywhere else) is this many times wider.")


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
