"""The report's tables: the paper's Table 1 layout with the paper's numbers beside
ours, the paired tests, and every scalar of the models' metrics; each renders as
Markdown and HTML.
"""
from __future__ import annotations

import html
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


def model_metrics_table(models: Mapping[str, Mapping[str, Any]]) -> Table:
    """Every scalar of each model's metrics.json (link prediction, intrinsic...)."""
    rows = []
    for model in sorted(models):
        for key, val in _flatten(models[model]):
            rows.append([model, key, fmt(val, 4) if isinstance(val, float) else str(val)])
    return Table(["model", "metric", "value"], rows, "Model metrics (artifacts/models/*/metrics.json).")
