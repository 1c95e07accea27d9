"""The report's sections on the multi-object and sequential tasks (``task_summary.json``
of :mod:`nav_eval.tasks.evaluation`): what the numbers say, the tables, and one figure
each (SPL by number of targets; SPL by leg index), with scene-clustered intervals.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nav_eval.evaluation.context_agent import CONTEXT
from nav_eval.report.tables import Table, fmt, p_text

GREEDY, JOINT = "greedy-sequential", "joint"
NO_MEMORY, MEMORY = "no-memory", "memory"
ORACLE = "oracle"
#: priors drawn in the figures beside the embeddings
FIGURE_CONTROLS = (CONTEXT, "cooccurrence-prior", "random", "scene-oracle-prior")


def _ci(v: Mapping[str, Any], key: str) -> str:
    ci = v.get(f"{key}_ci") or [None, None]
    return f"{fmt(v.get(key))} [{fmt(ci[0])}, {fmt(ci[1])}]"


def _signed(x: Any) -> str:
    return "–" if fmt(x) == "–" else f"{float(x):+.3f}"


def _delta(c: Mapping[str, Any], key: str = "SPL_diff") -> str:
    ci = c.get(f"{key}_ci") or [None, None]
    return f"{_signed(c.get(key))} [{_signed(ci[0])}, {_signed(ci[1])}]"


def _p(c: Mapping[str, Any]) -> str:
    """The sign-flip p-value as "< 0.001" or "= 0.0101"."""
    text = p_text(c["sign_flip_p"])
    return text.replace("<", "< ") if text.startswith("<") else f"= {text}"


def _order(agents: Mapping[str, Any], priors: Sequence[str], strategies: Sequence[str]) -> list[str]:
    """The agents in report order: each prior with each strategy, then the oracle."""
    keys = [f"{p}/{s}" for p in priors for s in strategies] + [ORACLE]
    return [k for k in keys if k in agents] + sorted(set(agents) - set(keys))


def _alpha(tasks: Mapping[str, Any]) -> float:
    return 1.0 - float(tasks.get("confidence", 0.95))


def _classify(comps: Sequence[Mapping[str, Any]], alpha: float, key: str = "SPL_diff") -> dict[str, list[str]]:
    out: dict[str, list[str]] = {"above": [], "below": [], "none": []}
    for c in comps:
        if c["sign_flip_p"] < alpha and c[key] > 0:
            out["above"].append(c["prior"])
        elif c["sign_flip_p"] < alpha and c[key] < 0:
            out["below"].append(c["prior"])
        else:
            out["none"].append(c["prior"])
    return out


def _names(names: Sequence[str]) -> str:
    return ", ".join(f"`{n}`" for n in names)


def _range(values: Sequence[float]) -> str:
    lo, hi = min(values), max(values)
    return f"{lo:+.3f}" if abs(hi - lo) < 5e-4 else f"{lo:+.3f} to {hi:+.3f}"


# -- multi-object ---------------------------------------------------------------------
def _joint_by_embedding(cls: Mapping[str, list[Any]]) -> str:
    """Joint against greedy-sequential search, embedding by embedding."""
    if cls["above"] and not cls["below"] and not cls["none"]:
        return "The joint sub-goal beats the naive one-target-at-a-time search for every embedding."
    if not cls["above"] and not cls["below"]:
        return "No difference between joint and greedy-sequential search is significant for any embedding."
    parts = []
    if cls["above"]:
        parts.append(f"joint is significantly better for {_names(cls['above'])}")
    if cls["below"]:
        parts.append(f"significantly worse for {_names(cls['below'])}")
    if cls["none"]:
        parts.append(f"no significant difference for {_names(cls['none'])}")
    return "By embedding: " + "; ".join(parts) + "."


def _joint_context_line(agents: Mapping[str, Any], best: str | None) -> list[str]:
    """The contextual prior's joint search beside the best embedding's (none without it)."""
    ctx = agents.get(f"{CONTEXT}/{JOINT}")
    if ctx is None:
        return []
    line = (f"The contextual prior (scoring each visible instance from everything seen in the episode) with "
            f"joint search: SPL {_ci(ctx, 'SPL')}, targets found {_ci(ctx, 'targets_found')}")
    if best is not None:
        line += f" (the best joint embedding agent {_ci(agents[f'{best}/{JOINT}'], 'SPL')})"
    return [line + "."]


def multi_verdict(tasks: Mapping[str, Any], protocol: str) -> list[str]:
    """What the multi-object numbers say under ``protocol`` (all sizes pooled, then by n)."""
    multi = tasks["multi"]["protocols"].get(protocol)
    if not multi:
        return [f"No multi-object episodes under `{protocol}`."]
    alpha = _alpha(tasks)
    embeddings = list(tasks.get("embeddings", []))
    g = multi["n"]["all"]
    comps = {c["prior"]: c for c in g["comparisons"]}
    emb = [comps[e] for e in embeddings if e in comps]
    if not emb:
        return [f"No multi-object comparison under `{protocol}`."]
    cls = _classify(emb, alpha)
    sizes = ", ".join(str(n) for n in tasks["multi"]["sizes"])
    out = [f"Under `{protocol}` ({g['episodes']} episodes of n = {sizes} targets in {g['scenes']} scenes, the same "
           f"for every agent), joint − greedy-sequential ΔSPL per embedding: "
           + "; ".join(f"`{c['prior']}` {_delta(c)} (p {_p(c)})" for c in emb) + "."]
    line = _joint_by_embedding(cls)
    controls = [c for p, c in comps.items() if p not in embeddings and p != CONTEXT]
    if controls:
        line += (" For the controls ΔSPL is " + _range([c["SPL_diff"] for c in controls])
                 + f" ({_names([c['prior'] for c in controls])}).")
    out.append(line)
    rnd = comps.get("random")
    mean = float(np.mean([c["SPL_diff"] for c in emb]))
    if rnd is not None:
        if rnd["sign_flip_p"] < alpha and rnd["SPL_diff"] > 0 and rnd["SPL_diff"] >= 0.5 * mean:
            out.append(f"A random sub-goal gains about as much from joint search ({_delta(rnd)}, p {_p(rnd)}; the "
                       f"embeddings' mean {mean:+.3f}): the gain is mostly the joint search itself (any remaining "
                       f"target ends a segment; several seen at once are walked to nearest first), not the "
                       f"embedding's joint score.")
        else:
            out.append(f"A random sub-goal gains {_delta(rnd)} (p {_p(rnd)}) from joint search against the "
                       f"embeddings' mean {mean:+.3f}.")
    agents = g["agents"]
    best = max((e for e in embeddings if f"{e}/{JOINT}" in agents), key=lambda e: agents[f"{e}/{JOINT}"]["SPL"],
               default=None)
    if best is not None:
        a = agents[f"{best}/{JOINT}"]
        ceiling = agents.get(f"scene-oracle-prior/{JOINT}", {})
        rnd_j = agents.get(f"random/{JOINT}", {})
        out.append(f"The best joint embedding agent, `{best}`, finds {fmt(a['targets_found'])} of the targets and "
                   f"all of them in {fmt(a['SR'])} of the episodes, SPL {_ci(a, 'SPL')} against the shortest tour; "
                   f"a random sub-goal with the same joint search reaches {fmt(rnd_j.get('SPL'))} and the "
                   f"privileged scene-oracle-prior {fmt(ceiling.get('SPL'))}.")
    out += _joint_context_line(agents, best)
    by_n = []
    for n in tasks["multi"]["sizes"]:
        gn = multi["n"].get(str(n), {})
        cs = [c for c in gn.get("comparisons", []) if c["prior"] in embeddings]
        if cs:
            by_n.append(f"n = {n}: ΔSPL {_range([c['SPL_diff'] for c in cs])} over the embeddings "
                        f"({sum(c['sign_flip_p'] < alpha for c in cs)} of {len(cs)} with p < {alpha:.2f})")
    if by_n:
        out.append("By number of targets: " + "; ".join(by_n) + ".")
    return out


def multi_delta_table(tasks: Mapping[str, Any], protocol: str) -> Table:
    multi = tasks["multi"]["protocols"][protocol]
    labels = [*(str(n) for n in tasks["multi"]["sizes"]), "all"]
    priors = list(tasks["priors"])
    header = ["prior", *(f"ΔSPL n={lab} [95% CI], p" if lab != "all" else "ΔSPL all n [95% CI], p"
                         for lab in labels), "Δ targets found (all n)", "power line (all n)"]
    rows = []
    for prior in priors:
        row = [prior]
        found, mde = "–", "–"
        for lab in labels:
            c = next((c for c in multi["n"][lab]["comparisons"] if c["prior"] == prior), None)
            row.append(f"{_delta(c)}, p {_p(c)}" if c else "–")
            if c and lab == "all":
                found = _delta(c, "targets_found_diff")
                mde = fmt(c.get("min_detectable_diff"))
        rows.append([*row, found, mde])
    return Table(header, rows, f"Multi-object, `{protocol}`: joint − greedy-sequential on the same episodes, per "
                               "sub-goal prior (scene-clustered 95% CI; sign-flip test on per-scene means; power line: "
                               "the smallest per-scene ΔSPL detectable at 80% power).")


def multi_agents_table(tasks: Mapping[str, Any], protocol: str, label: str = "all") -> Table:
    multi = tasks["multi"]["protocols"][protocol]
    g = multi["n"][label]
    agents = g["agents"]
    rows = [[a, _ci(agents[a], "SR"), _ci(agents[a], "SPL"), _ci(agents[a], "targets_found"),
             _ci(agents[a], "path_length")] for a in _order(agents, tasks["priors"], (GREEDY, JOINT))]
    unit = multi.get("unit", "nodes")
    return Table(["agent (prior/strategy)", "SR [95% CI]", "SPL (tour) [95% CI]", "targets found [95% CI]",
                  f"path length ({unit}) [95% CI]"], rows,
                 f"Multi-object, `{protocol}`, n = {', '.join(str(n) for n in tasks['multi']['sizes'])} pooled "
                 f"({g['episodes']} episodes, {g['scenes']} scenes); SPL against the shortest tour.")


def _figure_priors(tasks: Mapping[str, Any]) -> list[str]:
    return [*tasks.get("embeddings", []), *(c for c in FIGURE_CONTROLS if c in tasks["priors"])]


def _plot_spl_against(tasks: Mapping[str, Any], task: str, axis: str, groups_key: str,
                      strategies: tuple[str, str], tick: str, ylabel: str, title: str,
                      path: Path) -> list[dict[str, Any]]:
    """SPL against ``axis`` (``n`` or ``leg``: the summary's ``task`` groups under
    ``groups_key`` per protocol), the first strategy solid and the second dashed per
    prior, one panel per protocol, scene-clustered 95% intervals; the plotted points."""
    from nav_eval.report.plots import _plt, _save

    plt = _plt()
    protocols = list(tasks[task]["protocols"])
    values = list(tasks[task][{"n": "sizes", "leg": "legs"}[axis]])
    fig, axes = plt.subplots(1, len(protocols), figsize=(5.4 * len(protocols), 3.8), squeeze=False)
    cmap = plt.get_cmap("tab10")
    data = []
    priors = _figure_priors(tasks)
    solid, dashed = strategies
    for ax, protocol in zip(axes[0], protocols):
        groups = tasks[task]["protocols"][protocol][groups_key]
        for i, prior in enumerate(priors):
            for strategy, style, shift in ((solid, "-", 0.04), (dashed, "--", -0.04)):
                key = f"{prior}/{strategy}"
                xs, ys, lo, hi = [], [], [], []
                for x in values:
                    v = groups[str(x)]["agents"].get(key)
                    if v is None:
                        continue
                    ci = v.get("SPL_ci") or [None, None]
                    xs.append(x + shift + (i - len(priors) / 2) * 0.012)
                    ys.append(v["SPL"])
                    lo.append(0.0 if ci[0] is None else v["SPL"] - ci[0])
                    hi.append(0.0 if ci[1] is None else ci[1] - v["SPL"])
                    data.append({"protocol": protocol, axis: x, "prior": prior, "strategy": strategy,
                                 "SPL": v["SPL"], "lo": ci[0], "hi": ci[1], "episodes": groups[str(x)]["episodes"]})
                if xs:
                    ax.errorbar(xs, ys, yerr=[lo, hi], fmt=style, marker="o", ms=3, capsize=2, lw=1.1,
                                color=cmap(i % 10), label=f"{prior} ({strategy})")
        ax.set_xticks(values, [tick.format(x) for x in values])
        ax.set_ylim(0, 1.0)
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title}, {protocol} (bars: scene-clustered 95% CI)")
    axes[0][-1].legend(fontsize=6.5, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    _save(fig, path)
    plt.close(fig)
    return data


def plot_spl_by_n(tasks: Mapping[str, Any], path: Path) -> list[dict[str, Any]]:
    """SPL (tour) against the number of targets, joint (solid) and greedy-sequential
    (dashed) per prior, one panel per protocol, scene-clustered 95% intervals."""
    return _plot_spl_against(tasks, "multi", "n", "n", (JOINT, GREEDY), "n = {}",
                             "SPL against the shortest tour", "Multi-object search", path)


# -- sequential ---------------------------------------------------------------------------
def sequential_verdict(tasks: Mapping[str, Any], protocol: str) -> list[str]:
    """What the sequential numbers say under ``protocol``: the memory gain by leg."""
    seq = tasks["sequential"]["protocols"].get(protocol)
    if not seq:
        return [f"No sequences under `{protocol}`."]
    alpha = _alpha(tasks)
    embeddings = list(tasks.get("embeddings", []))
    legs = [str(v) for v in tasks["sequential"]["legs"]]
    first = seq["legs"][legs[0]]
    out = [f"Under `{protocol}` ({first['episodes']} sequences of {len(legs)} query types in {first['scenes']} "
           f"scenes), memory − no-memory ΔSPL per leg, for the embeddings:"]
    out[0] += " " + "; ".join(_leg_gains(seq, legs, embeddings, alpha)) + "."
    means = []
    for leg in legs[1:]:
        cs = [c["SPL_diff"] for c in seq["legs"][leg]["gains"] if c["prior"] in embeddings]
        if cs:
            means.append(float(np.mean(cs)))
    direct = []
    for leg in legs[1:]:
        ag = seq["legs"][leg]["agents"]
        shares = [ag[f"{e}/{MEMORY}"]["direct"] for e in embeddings if f"{e}/{MEMORY}" in ag]
        if shares:
            direct.append(f"{float(np.mean(shares)):.2f} at leg {leg}")
    walked = (" The memory agents walk straight to a remembered instance in a share of the legs of "
              + ", ".join(direct) + " (the embeddings' mean).") if direct else ""
    if len(means) >= 2:
        out.append(_gain_trend(means, legs) + walked)
    elif walked:
        out.append(walked.strip())
    gains = {c["prior"]: c for c in seq["legs"][legs[-1]]["gains"]}
    rnd = gains.get("random")
    last = [c["SPL_diff"] for c in seq["legs"][legs[-1]]["gains"] if c["prior"] in embeddings]
    if rnd is not None and last:
        mean = float(np.mean(last))
        similar = rnd["sign_flip_p"] < alpha and rnd["SPL_diff"] > 0 and rnd["SPL_diff"] >= 0.5 * mean
        out.append(f"A random sub-goal's memory gain at the last leg is {_delta(rnd)} (p {_p(rnd)}) against the "
                   f"embeddings' mean {mean:+.3f}" + (": the gain is memory's, whatever the prior." if similar
                                                      else "."))
    ctx = gains.get(CONTEXT)
    if ctx is not None:
        out.append(f"The contextual prior's memory gain at the last leg (with memory it scores from every object "
                   f"remembered; without, from the leg's own scans): {_delta(ctx)} (p {_p(ctx)}).")
    whole = seq["sequence"]
    wg = [c for c in whole["gains"] if c["prior"] in embeddings]
    if wg:
        out.append("Whole-sequence SR (every leg a success), memory − no-memory: "
                   + "; ".join(f"`{c['prior']}` {_delta(c, 'SR_diff')} (p {_p(c)})" for c in wg) + ".")
    return out


def _leg_gains(seq: Mapping[str, Any], legs: Sequence[str], embeddings: Sequence[str], alpha: float) -> list[str]:
    """Per leg, the embeddings' memory − no-memory ΔSPL and which of them are significant."""
    parts = []
    for leg in legs:
        cs = [c for c in seq["legs"][leg]["gains"] if c["prior"] in embeddings]
        if not cs:
            continue
        cls = _classify(cs, alpha)
        mean = float(np.mean([c["SPL_diff"] for c in cs]))
        if all(abs(c["SPL_diff"]) < 1e-12 for c in cs):
            parts.append(f"leg {leg}: no difference (nothing is remembered yet; both agents play the same search)")
            continue
        sig = (f"significant for {len(cls['above'])} of {len(cs)}" if cls["above"] else "significant for none")
        if cls["below"]:
            sig += f", significantly negative for {_names(cls['below'])}"
        parts.append(f"leg {leg}: {_range([c['SPL_diff'] for c in cs])} (mean {mean:+.3f}; {sig})")
    return parts


def _gain_trend(means: Sequence[float], legs: Sequence[str]) -> str:
    """Whether the mean gain grows from the second leg to the last."""
    if means[-1] > means[0] + 0.01:
        return (f"The gain grows with the leg index (mean {means[0]:+.3f} at leg {legs[1]}, {means[-1]:+.3f} "
                f"at leg {legs[-1]}).")
    if means[-1] < means[0] - 0.01:
        return (f"The gain does not grow with the leg index: it is smaller at the last leg ({means[-1]:+.3f}) "
                f"than at leg {legs[1]} ({means[0]:+.3f}).")
    return f"The gain does not grow with the leg index beyond leg {legs[1]} (within ±0.01 SPL)."


def sequential_gain_table(tasks: Mapping[str, Any], protocol: str) -> Table:
    seq = tasks["sequential"]["protocols"][protocol]
    legs = [str(v) for v in tasks["sequential"]["legs"]]
    header = ["prior", *(f"leg {leg}: ΔSPL [95% CI], p" for leg in legs), "whole sequence: ΔSR [95% CI], p"]
    rows = []
    for prior in tasks["priors"]:
        row = [prior]
        for leg in legs:
            c = next((c for c in seq["legs"][leg]["gains"] if c["prior"] == prior), None)
            row.append(f"{_delta(c)}, p {_p(c)}" if c else "–")
        w = next((c for c in seq["sequence"]["gains"] if c["prior"] == prior), None)
        row.append(f"{_delta(w, 'SR_diff')}, p {_p(w)}" if w else "–")
        rows.append(row)
    return Table(header, rows, f"Sequential, `{protocol}`: memory gain (memory − no-memory) by leg index, paired by "
                               "sequence and leg, per sub-goal prior (scene-clustered 95% CI; sign-flip test on "
                               "per-scene means).")


def sequential_agents_table(tasks: Mapping[str, Any], protocol: str) -> Table:
    seq = tasks["sequential"]["protocols"][protocol]
    legs = [str(v) for v in tasks["sequential"]["legs"]]
    agents = _order(seq["legs"][legs[0]]["agents"], tasks["priors"], (NO_MEMORY, MEMORY))
    rows = []
    for a in agents:
        row = [a]
        for leg in legs:
            v = seq["legs"][leg]["agents"].get(a)
            row.append(f"{fmt(v['SR'])} / {_ci(v, 'SPL')}" if v else "–")
        w = seq["sequence"]["agents"].get(a)
        row.append(_ci(w, "SR") if w else "–")
        rows.append(row)
    return Table(["agent (prior/strategy)", *(f"leg {leg}: SR / SPL [95% CI]" for leg in legs),
                  "whole sequence SR [95% CI]"], rows,
                 f"Sequential, `{protocol}`: per-leg SR and SPL (each leg's l from its own start) and the whole "
                 f"sequence's SR.")


def plot_spl_by_leg(tasks: Mapping[str, Any], path: Path) -> list[dict[str, Any]]:
    """SPL against the leg index, memory (solid) and no-memory (dashed) per prior,
    one panel per protocol, scene-clustered 95% intervals."""
    return _plot_spl_against(tasks, "sequential", "leg", "legs", (MEMORY, NO_MEMORY), "leg {}",
                             "SPL of the leg (l from the leg's start)", "Sequential search", path)



MULTI_INTRO = (
    "n target types given at the start (the paper's future work (a)); success when every one is found, each under "
    "the protocol's own rule. l is the exact shortest tour: the minimum over every visiting order and every goal "
    "cell of each target (its instances' cells under `seed`, its success cells under `objectnav`) of the legs' "
    "plan lengths. `greedy-sequential` runs Algorithm 1 on one target at a time in the given order; `joint` searches "
    "for every remaining target at once with the prior's joint score ({joint}) and, when several are seen, walks to "
    "the nearest first and to the others directly afterwards. Every sub-goal prior (embeddings and controls) plays "
    "both; `oracle` walks the shortest tour."
)
SEQUENTIAL_INTRO = (
    "{k} query types revealed one after another (the paper's future work (b)); each leg starts where the last ended "
    "and is scored as a single-object episode from its own start. `no-memory` searches every leg afresh; `memory` "
    "remembers every object it saw above the threshold (and where from), walks straight to the next type when it "
    "saw an instance already, and {candidates}. Leg 0 is the same search for both."
)


def intro_multi(tasks: Mapping[str, Any]) -> str:
    cfg = tasks["config"]["multi"]
    joint = cfg["joint_score"] + (f", τ = {cfg['temperature']}" if cfg["joint_score"] == "softmax" else
                                  " of the similarities over the remaining targets")
    return MULTI_INTRO.format(joint=joint)


def intro_sequential(tasks: Mapping[str, Any]) -> str:
    cfg = tasks["config"]["sequential"]
    cand = ("also takes remembered objects as sub-goal candidates" if cfg["remembered_candidates"]
            else "otherwise chooses sub-goals from the current view only")
    return SEQUENTIAL_INTRO.format(k=cfg["k"], candidates=cand)
