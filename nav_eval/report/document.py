"""The report document: Markdown and HTML from the evaluation's results, with the
plots written beside them. Deterministic output: no timestamps, sorted keys, PNGs
without the software tag.

Inputs are plain Python objects (summary dict, episodes DataFrame, examples dict,
per-model metrics dicts); :func:`build_report` returns the Markdown and HTML text and
writes the plots into a folder.
"""
from __future__ import annotations

import html
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pandas as pd

from nav_eval.report.plots import plot_spl_by_length, plot_sr_spl, plot_trajectory
from nav_eval.report.tables import Table, model_metrics_table, paired_table, table1


def build_report(
    summary: Mapping[str, Any],
    episodes: pd.DataFrame,
    examples: Mapping[str, Any],
    model_metrics: Mapping[str, Mapping[str, Any]],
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
    sections: list[tuple[str, list[str | Table]]] = [("Navigation evaluation", [intro])]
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
        body.append(f'<figure><img src="{f}" alt="{html.escape(cap)}">'
                    f'<figcaption>{html.escape(cap)}</figcaption></figure>')
    markdown = "# Spatial-semantic embeddings: navigation report\n\n" + "\n".join(md)
    style = ("body{font-family:sans-serif;max-width:1200px;margin:auto}table{border-collapse:collapse;font-size:12px;"
             "margin:8px 0}td,th{border:1px solid #ccc;padding:2px 6px}caption{text-align:left;font-size:12px}"
             "img{max-width:100%}")
    page = ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>Navigation report</title>"
            f"<style>{style}</style></head><body><h1>Spatial-semantic embeddings: navigation report</h1>\n"
            + "\n".join(body) + "\n</body></html>\n")
    return markdown, page
