"""The report's PNG plots (matplotlib Agg; no software tag, so the bytes are
deterministic) and the data behind them (rows written as CSV for DVC's plots):

- prior_gain per agent, protocol and stratum with scene-level intervals;
- the headroom: floor -> each prior -> static ceiling -> scene ceiling (SPL), per protocol;
- SR / SPL per room type and agent, one figure per protocol;
- SPL against the shortest-path length with scene-clustered bands, one per protocol;
- an example trajectory (a hard episode with several sub-goals);
- what the models learned: KG neighbourhoods of a few query types beside each
  model's most similar types.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from kg.vocabulary import ROOM_TYPES
from nav_eval.benchmark.stats import SceneBootstrap
from nav_eval.evaluation.episodes import BASE_SET, stable_seed
from nav_eval.report.tables import fmt

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: relation -> colour in the KG pictures
RELATION_COLOURS = {"on": "tab:blue", "in": "tab:purple", "near": "tab:orange", "in_room": "tab:green"}


def _plt() -> ModuleType:
    """matplotlib's pyplot on the Agg backend (imported on first use: the report's import stays cheap)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"svg.hashsalt": "0", "font.size": 8})
    return plt


def _save(fig: Figure, path: Path) -> None:
    fig.savefig(path, dpi=110, metadata={"Software": None}, bbox_inches="tight")


def _num(x: Any) -> float:
    return float("nan") if x is None else float(x)


def plot_sr_spl(summary: Mapping[str, Any], protocol: str, path: Path) -> list[dict[str, Any]]:
    """Bars of SR and SPL per room type and agent (the paper-layout summary)."""
    plt = _plt()
    proto = summary["protocols"][protocol]
    agents = list(proto["agents"])
    groups = [rt for rt in (*ROOM_TYPES, "overall") if any(rt in proto["agents"][a] for a in agents)]
    fig, axes = plt.subplots(1, 2, figsize=(12, 3.8), layout="constrained")
    width = 0.8 / max(1, len(agents))
    data = []
    for ax, metric in zip(axes, ("SR", "SPL")):
        for i, agent in enumerate(agents):
            vals, lo, hi = [], [], []
            for rt in groups:
                v = proto["agents"][agent].get(rt, {})
                m = v.get(metric)
                ci = v.get(f"{metric}_ci") or [m, m]
                vals.append(np.nan if m is None else m)
                lo.append(0 if m is None or ci[0] is None else m - ci[0])
                hi.append(0 if m is None or ci[1] is None else ci[1] - m)
                data.append({"protocol": protocol, "room_type": rt, "agent": agent, "metric": metric,
                             "value": m, "lo": ci[0], "hi": ci[1]})
            x = np.arange(len(groups)) + (i - (len(agents) - 1) / 2) * width
            ax.bar(x, vals, width, yerr=[lo, hi], capsize=2, label=agent)
        ax.set_xticks(np.arange(len(groups)), groups)
        ax.set_ylim(0, 1.05)
        ax.set_title(metric)
    fig.suptitle(f"{protocol} protocol, base episodes (per-episode 95% bootstrap CI)")
    axes[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    _save(fig, path)
    plt.close(fig)
    return data


def _sets_of(bench: Mapping[str, Any], protocol: str, group: str | None) -> Mapping[str, Any]:
    proto = bench["protocols"][protocol]
    sets: Mapping[str, Any] = proto["splits"][group]["sets"] if group and group in proto.get("splits", {}) \
        else proto["sets"]
    return sets


def plot_prior_gain(summary: Mapping[str, Any], path: Path, sets: Sequence[str] = ("all", "medium", "hard"),
                    group: str | None = None) -> list[dict[str, Any]]:
    """prior_gain per agent (embeddings, inversions, cooccurrence prior, the per-scan
    random and the type oracle), one panel per protocol, one bar group per stratum,
    95% t intervals, on the scene group ``group`` (None: every evaluated scene)."""
    plt = _plt()
    bench = summary["benchmark"]
    roles = bench["roles"]
    agents = [a for a in bench["agents"]
              if a not in (roles.get("floor"), roles["scene_oracle_prior"], roles["oracle"])]
    protocols = list(bench["protocols"])
    fig, axes = plt.subplots(1, len(protocols), figsize=(5.6 * len(protocols), 3.8), squeeze=False,
                             layout="constrained")
    width = 0.8 / max(1, len(agents))
    cmap = plt.get_cmap("tab10")
    plain = [a for a in agents if a not in roles["inverted"].values()]
    data = []
    for ax, protocol in zip(axes[0], protocols):
        psets = _sets_of(bench, protocol, group)
        for i, agent in enumerate(agents):
            base = next((e for e, inv in roles["inverted"].items() if inv == agent), agent)
            # one colour per prior, its inversion hatched in the same colour
            colour = cmap(plain.index(base) % 10) if base in plain else cmap(i % 10)
            vals, lo, hi = [], [], []
            for name in sets:
                v = psets[name]["agents"].get(agent, {})
                g, ci = v.get("prior_gain"), v.get("prior_gain_ci") or [None, None]
                vals.append(_num(g))
                lo.append(0.0 if g is None or ci[0] is None else g - ci[0])
                hi.append(0.0 if g is None or ci[1] is None else ci[1] - g)
                data.append({"protocol": protocol, "scenes": group or "evaluated", "stratum": name, "agent": agent,
                             "prior_gain": g,
                             "lo": ci[0], "hi": ci[1], "episodes": psets[name]["episodes"]})
            x = np.arange(len(sets)) + (i - (len(agents) - 1) / 2) * width
            inverted = agent in roles["inverted"].values()
            ax.bar(x, vals, width, yerr=[lo, hi], capsize=2, label=agent, color=colour,
                   hatch="//" if inverted else None, alpha=0.55 if inverted else 1.0)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.axhline(1.0, color="k", lw=0.8, ls="--")
        ax.set_xticks(np.arange(len(sets)), [f"{s}\n(n={psets[s]['episodes']})" for s in sets])
        ax.set_ylim(-0.6, 1.1)
        ax.set_title(f"{protocol}, {group or 'evaluated'} scenes\n(0 = fixed-random floor, 1 = scene-oracle-prior)")
    axes[0][-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    _save(fig, path)
    plt.close(fig)
    return data


def plot_headroom(summary: Mapping[str, Any], path: Path, stratum: str = "hard", group: str | None = None,
                  ) -> list[dict[str, Any]]:
    """The benchmark's scale, one panel per protocol: SPL of the floor, of every
    non-privileged prior (embeddings and the cooccurrence prior, by SPL), of the static
    ceiling (type-oracle prior) and of the scene ceiling, with 95% t intervals; the
    span floor -> static ceiling (what a type-to-type table can win) and static ->
    scene ceiling (the context gap) shaded."""
    plt = _plt()
    bench = summary["benchmark"]
    roles = bench["roles"]
    protocols = list(bench["protocols"])
    fig, axes = plt.subplots(1, len(protocols), figsize=(5.6 * len(protocols), 3.8), squeeze=False,
                             layout="constrained")
    data = []
    for ax, protocol in zip(axes[0], protocols):
        s = _sets_of(bench, protocol, group)[stratum]
        agents = s.get("agents", {})
        floor, static, scene = roles.get("floor"), roles.get("type_oracle_prior"), roles["scene_oracle_prior"]
        priors = sorted([a for a in [*roles["embeddings"], roles.get("cooccurrence_prior")] if a in agents],
                        key=lambda a: (agents[a]["SPL"], a))
        order = [a for a in (floor, *priors, static, scene) if a in agents]
        vals = [agents[a]["SPL"] for a in order]
        lo = [agents[a]["SPL"] - _num(agents[a]["SPL_ci"][0]) for a in order]
        hi = [_num(agents[a]["SPL_ci"][1]) - agents[a]["SPL"] for a in order]
        colours = ["0.55" if a == floor else "tab:red" if a in (static, scene) else "tab:blue" for a in order]
        y = np.arange(len(order))
        ax.barh(y, vals, xerr=[lo, hi], color=colours, capsize=2)
        ax.set_yticks(y, order)
        if floor in agents and static in agents:
            f, t = agents[floor]["SPL"], agents[static]["SPL"]
            ax.axvspan(f, t, color="tab:green", alpha=0.12, label="floor → static ceiling")
            if scene in agents:
                ax.axvspan(t, agents[scene]["SPL"], color="tab:orange", alpha=0.12, label="context gap")
            ax.axvline(f, color="0.3", lw=0.8, ls=":")
        lows = [v - e for v, e in zip(vals, lo) if math.isfinite(v - e)]
        if lows:  # the differences matter, not the distance from 0
            ax.set_xlim(max(0.0, min(lows) - 0.05), 1.0)
        ax.set_xlabel("SPL (mean over scenes)")
        ax.set_title(f"{protocol}, {stratum}, {group or 'evaluated'} scenes (n={s.get('episodes', 0)})")
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
        for a in order:
            v = agents[a]
            data.append({"protocol": protocol, "scenes": group or "evaluated", "stratum": stratum, "agent": a,
                         "SPL": v["SPL"], "lo": v["SPL_ci"][0], "hi": v["SPL_ci"][1],
                         "static_gain": v.get("static_gain"), "prior_gain": v.get("prior_gain")})
    _save(fig, path)
    plt.close(fig)
    return data


def plot_spl_by_length(episodes: pd.DataFrame, protocol: str, path: Path, unit: float = 1.0,
                       agents: Sequence[str] | None = None, samples: int = 300, confidence: float = 0.95,
                       seed: int = 33, min_episodes: int = 20) -> list[dict[str, Any]]:
    """Mean SPL term (failures count 0) by shortest-path length bin, base episodes less
    the unreachable ones, with a scene-clustered 95% band per agent."""
    plt = _plt()
    d = episodes[(episodes["protocol"] == protocol) & (episodes["reason"] != "unreachable")]
    if "episode_set" in d:
        d = d[(d["episode_set"] == BASE_SET) & (d["stratum"] != "unreachable")]
    names = [a for a in (agents or list(dict.fromkeys(d["embedding"]))) if a in set(d["embedding"])]
    fig, ax = plt.subplots(figsize=(7, 3.6))
    edges = np.arange(0, 45, 5) * unit
    data = []
    for agent in names:
        a = d[d["embedding"] == agent]
        s = a["spl"].to_numpy()  # the SPL metric as emitted per episode by nav_eval
        l = a["l"].to_numpy()
        scenes = a["scene"].astype(str).to_numpy()
        xs, ys, los, his = [], [], [], []
        for k, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
            m = (l >= lo) & (l < hi)
            if m.sum() < min_episodes:
                continue
            rng = np.random.default_rng([int(seed), *stable_seed(protocol, "spl_by_length", str(k))])
            boot = SceneBootstrap(scenes[m].tolist(), samples, rng, confidence)
            ci = boot.mean_ci(s[m])
            xs.append((lo + hi) / 2)
            ys.append(float(s[m].mean()))
            los.append(_num(ci[0]))
            his.append(_num(ci[1]))
            data.append({"protocol": protocol, "agent": agent, "l_mid": (lo + hi) / 2, "SPL": ys[-1],
                         "lo": ci[0], "hi": ci[1], "episodes": int(m.sum()), "scenes": boot.n_scenes})
        line = ax.plot(xs, ys, marker="o", ms=3, label=agent)[0]
        ax.fill_between(xs, los, his, color=line.get_color(), alpha=0.15, lw=0)
    ax.set_xlabel("shortest path length l (" + ("A* nodes" if unit == 1.0 else "m") + ")")
    ax.set_ylabel("SPL (all playable episodes)")
    ax.set_ylim(0, 1.05)
    ax.set_title(f"SPL against shortest-path length ({protocol}; bands: scene-clustered 95% CI)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    _save(fig, path)
    plt.close(fig)
    return data


def plot_trajectory(example: Mapping[str, Any], path: Path) -> None:
    """The walked path over the reachable cells, sub-goals numbered in order, the
    target instances (and objectnav's success cells) marked; legend outside the map."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 6))
    cells = np.asarray(example["cells_xz"])
    ax.scatter(cells[:, 0], cells[:, 1], s=22, marker="s", color="#e4e4e4", label="reachable cells")
    goal = example.get("success_cells") or []
    if goal:
        g = cells[goal]
        ax.scatter(g[:, 0], g[:, 1], s=22, marker="s", color="#bfe6bf", label="success cells")
    objs = example["objects"]
    oxz = np.asarray([o["xz"] for o in objs]) if objs else np.zeros((0, 2))
    ax.scatter(oxz[:, 0], oxz[:, 1], s=8, color="#9999bb", label="other objects")
    pth = cells[example["path"]]
    ax.plot(pth[:, 0], pth[:, 1], "-", color="tab:blue", lw=1.6, label="path walked")
    ax.plot(*pth[0], "*", ms=13, color="tab:green", ls="none", label="start")
    seen: dict[str, Mapping[str, Any]] = {}
    for sg in example["subgoals"]:
        seen.setdefault(sg["object_id"], sg)
    for k, sg in enumerate(seen.values(), start=1):
        ax.plot(*sg["xz"], "o", ms=9, mfc="none", mew=1.5, color="tab:orange")
        ax.annotate(f"{k} {sg['object_type']}", sg["xz"], xytext=(6, 6), textcoords="offset points",
                    color="tab:orange", fontsize=7, weight="bold")
    ax.plot([], [], "o", ms=9, mfc="none", mew=1.5, color="tab:orange", ls="none", label="sub-goals, in order")
    targets = example.get("targets_xz") or ([example["target_xz"]] if example.get("target_xz") else [])
    if targets:
        t = np.asarray(targets)
        ax.plot(t[:, 0], t[:, 1], "*", ms=14, color="tab:red", ls="none", label=f"target: {example['query']}")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    unit = "m" if example.get("unit") == "metres" else "nodes"
    ax.set_title(f"{example['agent']} in {example['scene']} ({example.get('protocol', 'seed')}, "
                 f"{example.get('stratum', '')} episode): query {example['query']}\n"
                 f"p = {fmt(example['p'], 2)} {unit}, l = {fmt(example['l'], 2)} {unit}, "
                 f"{len(seen)} sub-goals", fontsize=8)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    _save(fig, path)
    plt.close(fig)


def kg_neighbourhood(triples: pd.DataFrame, query: str, k: int = 10) -> pd.DataFrame:
    """The query's ``k`` strongest KG neighbours: one row per (neighbour, relation)
    with the relation's scene support (either direction; the strongest first)."""
    t = triples[(triples["head"] == query) | (triples["tail"] == query)]
    other = np.where(t["head"] == query, t["tail"], t["head"])
    rows = pd.DataFrame({"neighbour": other, "relation": t["relation"].to_numpy(),
                         "support": t["support"].to_numpy(np.int64)})
    rows = rows[rows["neighbour"] != query]
    rows = rows.groupby(["neighbour", "relation"], as_index=False, sort=True)["support"].max()
    strength = rows.groupby("neighbour")["support"].max().sort_values(ascending=False, kind="stable")
    keep = sorted(strength.index, key=lambda n: (-int(strength[n]), str(n)))[:k]
    rows = rows[rows["neighbour"].isin(keep)]
    return rows.sort_values(["support", "neighbour", "relation"], ascending=[False, True, True], kind="stable")


def plot_kg_neighbourhoods(triples: pd.DataFrame, similar: Mapping[str, Any], queries: Sequence[str], path: Path,
                           k: int = 10) -> list[dict[str, Any]]:
    """One row per query type: its KG neighbourhood (edges coloured by relation,
    width by the number of training scenes supporting them), then each model's 5
    most similar types (bars; filled when the type is a KG neighbour)."""
    plt = _plt()
    models = sorted(similar.get("models", {}), key=lambda m: (m == "cooccurrence-prior", m))
    queries = [q for q in queries if (triples["head"] == q).any() or (triples["tail"] == q).any()]
    ncol = 1 + len(models)
    fig, axes = plt.subplots(max(1, len(queries)), ncol, figsize=(3.1 * ncol, 3.0 * max(1, len(queries))),
                             squeeze=False, gridspec_kw={"width_ratios": [1.6] + [1.0] * len(models)})
    data: list[dict[str, Any]] = []
    for r, query in enumerate(queries):
        nb = kg_neighbourhood(triples, query, k)
        ax = axes[r][0]
        names = list(dict.fromkeys(nb["neighbour"]))
        angle = {n: 2 * math.pi * i / max(1, len(names)) for i, n in enumerate(names)}
        top = float(nb["support"].max()) if len(nb) else 1.0
        for row in nb.itertuples(index=False):
            a = angle[str(row.neighbour)]
            rels = nb[nb["neighbour"] == row.neighbour]["relation"].tolist()
            off = (rels.index(row.relation) - (len(rels) - 1) / 2) * 0.06
            x, y = math.cos(a + off), math.sin(a + off)
            ax.plot([0, x], [0, y], color=RELATION_COLOURS.get(str(row.relation), "grey"),
                    lw=0.6 + 4.0 * float(row.support) / top, alpha=0.8, solid_capstyle="round")
            data.append({"query": query, "kind": "kg", "name": str(row.neighbour), "relation": str(row.relation),
                         "value": int(row.support)})
        for n in names:
            x, y = math.cos(angle[n]), math.sin(angle[n])
            ax.annotate(n, (x, y), fontsize=6.5, ha="left" if x >= 0 else "right", va="center",
                        xytext=(3 if x >= 0 else -3, 0), textcoords="offset points")
        ax.plot(0, 0, "o", ms=10, color="black")
        ax.annotate(query, (0, 0), fontsize=8, weight="bold", ha="center", va="bottom", xytext=(0, 7),
                    textcoords="offset points")
        ax.set_xlim(-1.9, 1.9)
        ax.set_ylim(-1.3, 1.3)
        ax.axis("off")
        ax.set_title(f"{query}: KG neighbourhood (width = training scenes)", fontsize=7.5)
        neighbours = set(names)
        for c, model in enumerate(models, start=1):
            ax = axes[r][c]
            top5 = similar["models"][model].get(query, [])
            labels = [str(n) for n, _ in top5][::-1]
            vals = [float(v) for _, v in top5][::-1]
            colours = ["#4a4a8a" if n in neighbours else "white" for n in labels]
            ax.barh(range(len(labels)), vals, color=colours, edgecolor="#4a4a8a")
            for y, v in enumerate(vals):
                ax.annotate(f"{v:.2f}", (v, y), fontsize=6, va="center", ha="right", xytext=(-2, 0),
                            textcoords="offset points", color="white" if labels[y] in neighbours else "black")
            ax.set_yticks(range(len(labels)), labels, fontsize=6.5)
            ax.tick_params(axis="x", labelsize=6)
            ax.set_title(f"{model}: top {len(labels)}", fontsize=7.5)
            for n, v in top5:
                data.append({"query": query, "kind": model, "name": str(n), "relation": "", "value": float(v)})
    handles = [plt.Line2D([], [], color=c, lw=3, label=rel) for rel, c in RELATION_COLOURS.items()]
    handles.append(plt.Rectangle((0, 0), 1, 1, fc="#4a4a8a", ec="#4a4a8a", label="top-5 type is a KG neighbour"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=7, frameon=False,
               bbox_to_anchor=(0.5, -0.01))
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    _save(fig, path)
    plt.close(fig)
    return data


def write_csv(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Plot data as CSV: columns in first-row order, floats with 6 decimals, empty for missing."""
    if not rows:
        path.write_text("", encoding="utf-8")
        return
    cols = list(rows[0])

    def cell(v: Any) -> str:
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            return ""
        if isinstance(v, float):
            return f"{v:.6f}"
        text = str(v)
        return f'"{text}"' if any(ch in text for ch in ',"\n') else text

    lines = [",".join(cols)] + [",".join(cell(r.get(c)) for c in cols) for r in rows]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
