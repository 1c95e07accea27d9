"""The report: the paper's Table 1 layout with the paper's numbers beside ours,
model metrics read generically, PNG plots (matplotlib Agg). Deterministic output:
no timestamps, sorted keys, PNGs without the software tag.

Inputs are plain Python objects (summary dict, episodes DataFrame, examples dict,
per-model metrics dicts); :func:`build_report` returns the Markdown and HTML text and
writes the plots into a folder.
"""
from __future__ import annotations

import html
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

ROOM_TYPES = ("Kitchen", "LivingRoom", "Bedroom", "Bathroom")
PAPER_EMBEDDINGS = ("Graph Embedding", "RoboCSE", "FastText", "Word2Vec")
#: The paper's Table 1 (all 30 scenes per room type, its own Unity simulator):
#: room type -> embedding -> (SR, SPL, SPL l<10, SPL 10<=l<20, SPL l>=20 or None).
PAPER_TABLE1: dict[str, dict[str, tuple[float, float, float, float, float | None]]] = {
    "Kitchen": {
        "Graph Embedding": (0.992, 0.639, 0.644, 0.642, 0.644),
        "RoboCSE": (0.960, 0.624, 0.650, 0.643, 0.867),
        "FastText": (0.983, 0.615, 0.626, 0.624, 0.573),
        "Word2Vec": (0.984, 0.626, 0.633, 0.649, 0.581),
    },
    "LivingRoom": {
        "Graph Embedding": (0.919, 0.692, 0.777, 0.698, 0.693),
        "RoboCSE": (0.942, 0.686, 0.766, 0.692, 0.614),
        "FastText": (0.908, 0.682, 0.774, 0.727, 0.619),
        "Word2Vec": (0.908, 0.666, 0.793, 0.708, 0.596),
    },
    "Bedroom": {
        "Graph Embedding": (0.954, 0.678, 0.739, 0.631, 0.659),
        "RoboCSE": (0.966, 0.681, 0.731, 0.628, 0.690),
        "FastText": (0.960, 0.686, 0.738, 0.657, 0.544),
        "Word2Vec": (0.956, 0.662, 0.720, 0.624, 0.576),
    },
    "Bathroom": {
        "Graph Embedding": (0.997, 0.694, 0.692, 0.733, None),
        "RoboCSE": (0.994, 0.692, 0.693, 0.716, None),
        "FastText": (0.994, 0.688, 0.692, 0.690, None),
        "Word2Vec": (0.998, 0.701, 0.697, 0.743, None),
    },
}
BUCKETS = ("l<10", "10<=l<20", "l>=20")


def paper_counterpart(agent: str) -> str | None:
    """The paper's row an agent of ours corresponds to (by name), if any."""
    a = agent.lower()
    if "robocse" in a or "analogy" in a:
        return "RoboCSE"
    if "graph" in a or "deepwalk" in a:
        return "Graph Embedding"
    if "fasttext" in a:
        return "FastText"
    if "word2vec" in a or "w2v" in a:
        return "Word2Vec"
    return None


def _f(x: Any, nd: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{nd}f}"


def _ci(v: Mapping, key: str) -> str:
    ci = v.get(f"{key}_ci") or [None, None]
    return f"{_f(v.get(key))} [{_f(ci[0])}, {_f(ci[1])}]"


@dataclass
class Table:
    header: list[str]
    rows: list[list[str]]
    caption: str = ""

    def markdown(self) -> str:
        out = [f"| {' | '.join(self.header)} |", f"|{'|'.join('---' for _ in self.header)}|"]
        out += [f"| {' | '.join(r)} |" for r in self.rows]
        text = "\n".join(out)
        return (f"{self.caption}\n\n{text}" if self.caption else text) + "\n"

    def html(self) -> str:
        head = "".join(f"<th>{html.escape(h)}</th>" for h in self.header)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in self.rows)
        cap = f"<caption>{html.escape(self.caption)}</caption>" if self.caption else ""
        return f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>\n"


def table1(summary: Mapping, protocol: str) -> Table:
    """Room type × agent: our SR/SPL (95% CI) and SPL by l bucket (successful
    episodes only), the paper's counterpart row beside it (seed protocol only: the
    paper's own success rule and accounting)."""
    proto = summary["protocols"][protocol]
    agents = list(proto["agents"])
    unit = proto.get("unit", "nodes")
    with_paper = protocol == "seed"
    labels = BUCKETS if unit == "nodes" else ("l<2.5m", "2.5<=l<5m", "l>=5m")
    header = ["Room type", "Agent", "episodes", "SR [95% CI]", "SPL [95% CI]", *(f"SPL {b}†" for b in labels)]
    if with_paper:
        header += ["paper row", "paper SR / SPL", *(f"paper {b}" for b in BUCKETS)]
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
                *(f"{_f(b[k]['SPL_successful'])} (n={b[k]['n_successful']})" for k in BUCKETS),
            ]
            if with_paper:
                row += [prow or "–", f"{_f(paper[0])} / {_f(paper[1])}" if paper else "–",
                        *((_f(x) for x in paper[2:]) if paper else ("–",) * 3)]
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


def paired_table(summary: Mapping) -> Table:
    rows = []
    for protocol, proto in summary["protocols"].items():
        best = proto.get("best_language_baseline")
        for agent, t in proto.get("paired_vs_best_language", {}).items():
            if not t.get("episodes"):
                continue
            ci = t["SPL_diff_ci"]
            rows.append([protocol, agent, best or "–", str(t["episodes"]), _f(t["SPL_diff"]),
                         f"[{_f(ci[0])}, {_f(ci[1])}]", _f(t["SR_diff"]), f"{t['wilcoxon_p']:.3g}"])
    return Table(["protocol", "agent", "vs best language baseline", "paired episodes", "ΔSPL", "95% CI",
                  "ΔSR", "Wilcoxon p"], rows, "Paired comparison on identical episodes.")


def _flatten(obj: Any, prefix: str = "", depth: int = 0) -> list[tuple[str, Any]]:
    out = []
    if isinstance(obj, Mapping) and depth < 4:
        for k in sorted(obj):
            out += _flatten(obj[k], f"{prefix}.{k}" if prefix else str(k), depth + 1)
    elif isinstance(obj, bool):
        out.append((prefix, str(obj)))
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        out.append((prefix, obj))
    elif isinstance(obj, str) and len(obj) <= 40:
        out.append((prefix, obj))
    return out


def model_metrics_table(models: Mapping[str, Mapping]) -> Table:
    """Every scalar of each model's metrics.json (link prediction, intrinsic...)."""
    rows = []
    for model in sorted(models):
        for key, val in _flatten(models[model]):
            rows.append([model, key, _f(val, 4) if isinstance(val, float) else str(val)])
    return Table(["model", "metric", "value"], rows, "Model metrics (artifacts/models/*/metrics.json).")


# -- plots ------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"svg.hashsalt": "0", "font.size": 8})
    return plt


def _save(fig, path: Path) -> None:
    fig.savefig(path, dpi=110, metadata={"Software": None}, bbox_inches="tight")


def plot_sr_spl(summary: Mapping, protocol: str, path: Path) -> None:
    plt = _plt()
    proto = summary["protocols"][protocol]
    agents = list(proto["agents"])
    groups = [rt for rt in (*ROOM_TYPES, "overall") if any(rt in proto["agents"][a] for a in agents)]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    width = 0.8 / max(1, len(agents))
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
            x = np.arange(len(groups)) + (i - (len(agents) - 1) / 2) * width
            ax.bar(x, vals, width, yerr=[lo, hi], capsize=2, label=agent)
        ax.set_xticks(np.arange(len(groups)), groups)
        ax.set_ylim(0, 1.05)
        ax.set_title(f"{metric} ({protocol} protocol, 95% bootstrap CI)")
    axes[1].legend(fontsize=7, loc="lower right")
    _save(fig, path)
    plt.close(fig)


def plot_spl_by_length(episodes: pd.DataFrame, protocol: str, path: Path, unit: float = 1.0) -> None:
    """Mean SPL term (all playable episodes, failures count 0) by shortest-path length."""
    plt = _plt()
    d = episodes[(episodes["protocol"] == protocol) & (episodes["reason"] != "unreachable")]
    fig, ax = plt.subplots(figsize=(6, 3.4))
    edges = np.arange(0, 45, 5) * unit
    centers = (edges[:-1] + edges[1:]) / 2
    for agent in list(dict.fromkeys(d["embedding"])):
        a = d[d["embedding"] == agent]
        s = a["spl"].to_numpy()  # the SPL metric as emitted per episode by nav_eval
        l = a["l"].to_numpy()
        ys = [s[(l >= lo) & (l < hi)].mean() if ((l >= lo) & (l < hi)).any() else np.nan
              for lo, hi in zip(edges[:-1], edges[1:])]
        ax.plot(centers, ys, marker="o", ms=3, label=agent)
    ax.set_xlabel("shortest path length l (" + ("A* nodes" if unit == 1.0 else "m") + ")")
    ax.set_ylabel("SPL (all episodes)")
    ax.set_ylim(0, 1.05)
    ax.set_title(f"SPL against shortest-path length ({protocol})")
    ax.legend(fontsize=7)
    _save(fig, path)
    plt.close(fig)


def plot_trajectory(example: Mapping, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 6))
    cells = np.asarray(example["cells_xz"])
    ax.scatter(cells[:, 0], cells[:, 1], s=22, marker="s", color="#dddddd", label="reachable cells")
    objs = example["objects"]
    oxz = np.asarray([o["xz"] for o in objs]) if objs else np.zeros((0, 2))
    ax.scatter(oxz[:, 0], oxz[:, 1], s=8, color="#8888aa")
    for o in objs:
        ax.annotate(o["object_type"], o["xz"], fontsize=5, color="#555577")
    pth = cells[example["path"]]
    ax.plot(pth[:, 0], pth[:, 1], "-", color="tab:blue", lw=1.5, label="path")
    ax.plot(*pth[0], "*", ms=12, color="tab:green", label="start")
    for k, sg in enumerate(example["subgoals"], 1):
        ax.plot(*sg["xz"], "o", ms=7, mfc="none", color="tab:orange")
        ax.annotate(f"{k}", sg["xz"], color="tab:orange", fontsize=9, weight="bold")
    if example.get("target_xz"):
        ax.plot(*example["target_xz"], "*", ms=14, color="tab:red", label=f"target: {example['query']}")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_title(f"{example['agent']} in {example['scene']}: query {example['query']} "
                 f"(p={_f(example['p'], 1)}, l={_f(example['l'], 1)}); orange = sub-goals in order")
    ax.legend(fontsize=7, loc="best")
    _save(fig, path)
    plt.close(fig)


# -- the document -----------------------------------------------------------------
PLOTS = ("sr_spl.png", "spl_by_length.png", "trajectory.png")


def build_report(
    summary: Mapping,
    episodes: pd.DataFrame,
    examples: Mapping,
    model_metrics: Mapping[str, Mapping],
    out_dir: Path,
    main_protocol: str = "seed",
    example_agent: str | None = None,
    coverage: pd.DataFrame | None = None,
) -> tuple[str, str]:
    """Write the plots into ``out_dir``; return (markdown, html)."""
    out_dir = Path(out_dir)
    protocols = list(summary["protocols"])
    main = main_protocol if main_protocol in protocols else protocols[0]
    unit = 1.0 if summary["protocols"][main].get("unit") == "nodes" else 0.25
    plot_sr_spl(summary, main, out_dir / "sr_spl.png")
    plot_spl_by_length(episodes, main, out_dir / "spl_by_length.png", unit)
    ex_name = example_agent if example_agent in examples else (sorted(examples)[0] if examples else None)
    if ex_name is not None:
        plot_trajectory(examples[ex_name], out_dir / "trajectory.png")

    cfg = summary.get("config", {})
    intro = (f"Object-goal navigation with Algorithm 1 on cached sight: {summary.get('scenes')} scenes "
             f"(split `{cfg.get('split')}`), {summary.get('episodes_per_agent_protocol')} episodes per agent and "
             f"protocol (episode mode `{cfg.get('episode_mode')}`, {cfg.get('starts_per_pair')} start cells per "
             f"scene and query type, seed {cfg.get('seed')}), move mode `{cfg.get('move_mode')}`, "
             f"STEP_MULTIPLE {cfg.get('step_multiple')}, VISIBLE_AREA_THRESHOLD {cfg.get('visible_area_threshold')}.")
    sections: list[tuple[str, list]] = [("Navigation evaluation", [intro])]
    for p in [main, *[q for q in protocols if q != main]]:
        sections.append((f"Table 1 layout — protocol `{p}`", [table1(summary, p)]))
    sections.append(("Paired tests", [paired_table(summary)]))
    if coverage is not None and len(coverage):
        miss = coverage[~coverage["present"]]
        rows = [[e, r, str(len(g)), ", ".join(sorted(g["name"])[:12]) + (" …" if len(g) > 12 else "")]
                for (e, r), g in miss.groupby(["embedding", "role"], sort=True)]
        sections.append(("Coverage", [Table(["embedding", "role", "missing names", "names"], rows,
                                            "Names an embedding lacks rank last as sub-goals.")]))
    if model_metrics:
        sections.append(("Model metrics", [model_metrics_table(model_metrics)]))
    figs = [("sr_spl.png", f"SR and SPL per room type and agent ({main})"),
            ("spl_by_length.png", "SPL against shortest-path length"),
            ("trajectory.png", "Example trajectory with the sub-goals chosen")]
    figs = [f for f in figs if (out_dir / f[0]).is_file()]

    md = []
    body = []
    for title, parts in sections:
        md.append(f"## {title}\n")
        body.append(f"<h2>{html.escape(title)}</h2>")
        for part in parts:
            if isinstance(part, Table):
                md.append(part.markdown())
                body.append(part.html())
            else:
                md.append(part + "\n")
                body.append(f"<p>{html.escape(part)}</p>")
    md.append("## Figures\n")
    body.append("<h2>Figures</h2>")
    for f, cap in figs:
        md.append(f"![{cap}]({f})\n")
        body.append(f'<figure><img src="{f}" alt="{html.escape(cap)}"><figcaption>{html.escape(cap)}</figcaption></figure>')
    markdown = "# Spatial-semantic embeddings: navigation report\n\n" + "\n".join(md)
    style = ("body{font-family:sans-serif;max-width:1200px;margin:auto}table{border-collapse:collapse;font-size:12px;"
             "margin:8px 0}td,th{border:1px solid #ccc;padding:2px 6px}caption{text-align:left;font-size:12px}"
             "img{max-width:100%}")
    page = ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>Navigation report</title>"
            f"<style>{style}</style></head><body><h1>Spatial-semantic embeddings: navigation report</h1>\n"
            + "\n".join(body) + "\n</body></html>\n")
    return markdown, page
