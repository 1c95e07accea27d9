"""The report's PNG plots (matplotlib Agg; no software tag, so the bytes are
deterministic): SR / SPL per room type and agent, SPL against the shortest-path
length, an example trajectory with its sub-goals.
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from kg.vocabulary import ROOM_TYPES
from nav_eval.report.tables import fmt

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def _plt() -> ModuleType:
    """matplotlib's pyplot on the Agg backend (imported on first use: the report's import stays cheap)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"svg.hashsalt": "0", "font.size": 8})
    return plt


def _save(fig: Figure, path: Path) -> None:
    fig.savefig(path, dpi=110, metadata={"Software": None}, bbox_inches="tight")


def plot_sr_spl(summary: Mapping[str, Any], protocol: str, path: Path) -> None:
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


def plot_trajectory(example: Mapping[str, Any], path: Path) -> None:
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
                 f"(p={fmt(example['p'], 1)}, l={fmt(example['l'], 1)}); orange = sub-goals in order")
    ax.legend(fontsize=7, loc="best")
    _save(fig, path)
    plt.close(fig)
