"""The report document: HTML and Markdown rendered by Jinja2 templates
(``templates/index.html.j2``, ``templates/nav_eval.md.j2``) from one list of
sections, with the plots and their data (CSV under ``plots/``) written beside them.
Deterministic output: no timestamps, sorted keys, PNGs without the software tag.

Order of the page: the benchmark's headline (on the test scenes: SPL, prior_gain
and static_gain per agent on the headline stratum and protocol, with scene-level
intervals, the comparisons that survive the Holm correction and the headroom
figure), the val scenes apart, the paper-layout Table 1 (unchanged), the strata
and comparisons on every evaluated scene, the controls,
the multi-object and sequential tasks when they were run, the figures (both
protocols), what the models learned, the model metrics, the
coverage, and an appendix of per-episode statistics.
"""
from __future__ import annotations

import html
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from nav_eval.report import tasks as task_report
from nav_eval.report.config import ReportConfig
from nav_eval.report.plots import (
    plot_headroom,
    plot_kg_neighbourhoods,
    plot_prior_gain,
    plot_spl_by_length,
    plot_sr_spl,
    plot_trajectory,
    write_csv,
)
from nav_eval.report.tables import (
    Table,
    benchmark_set,
    comparisons_table,
    controls_table,
    coverage_summary_table,
    episode_ci_table,
    fmt,
    group_text,
    headline_table,
    model_metrics_tables,
    p_text,
    paired_table,
    strata_counts_table,
    strata_table,
    table1,
    unreachable_table,
)

TEMPLATES = Path(__file__).resolve().parent / "templates"
HTML_TEMPLATE = "index.html.j2"
MARKDOWN_TEMPLATE = "nav_eval.md.j2"
TITLE = "Spatial-semantic embeddings: navigation report"
_CODE = re.compile(r"`([^`]+)`")


@dataclass
class Block:
    kind: str  # p | table | figure
    text: str = ""
    table: Table | None = None
    src: str = ""
    caption: str = ""


@dataclass
class Section:
    title: str
    id: str
    blocks: list[Block] = field(default_factory=list)

    def p(self, text: str) -> None:
        self.blocks.append(Block("p", text=text))

    def table(self, t: Table) -> None:
        self.blocks.append(Block("table", table=t))

    def figure(self, src: str, caption: str) -> None:
        self.blocks.append(Block("figure", src=src, caption=caption))


def inline_html(text: Any) -> str:
    """Escaped text with `code` spans as <code> elements."""
    return _CODE.sub(r"<code>\1</code>", html.escape(str(text)))


def _render(template: str, **context: Any) -> str:
    import jinja2

    env = jinja2.Environment(autoescape=False, keep_trailing_newline=True, undefined=jinja2.StrictUndefined)
    env.filters["inline"] = inline_html
    return env.from_string((TEMPLATES / template).read_text(encoding="utf-8")).render(**context)


def _p_eq(p: Any) -> str:
    t = p_text(p)
    return t.replace("<", "< ") if t.startswith("<") else "= " + t


def comparison_text(c: Mapping[str, Any]) -> str:
    return (f"ΔSPL {fmt(c['SPL_diff'])} [{fmt(c['SPL_diff_ci'][0])}, {fmt(c['SPL_diff_ci'][1])}], sign-flip p "
            f"{_p_eq(c['sign_flip_p'])}, Holm p {_p_eq(c.get('sign_flip_p_holm'))}")


def shown_and_not(comparisons: Sequence[Mapping[str, Any]], alpha: float,
                  ) -> tuple[list[Mapping[str, Any]], list[Mapping[str, Any]]]:
    """The comparisons whose Holm-adjusted sign-flip p is below ``alpha`` (shown), and the rest."""
    shown = [c for c in comparisons if c.get("sign_flip_p_holm") is not None and c["sign_flip_p_holm"] < alpha]
    return shown, [c for c in comparisons if c not in shown]


def verdict(summary: Mapping[str, Any], protocol: str, stratum: str, group: str | None = None) -> list[str]:
    """What the numbers of one episode set say, in plain sentences: the scale (floor,
    static and scene ceilings), then only the comparisons that survive the Holm
    correction; every other one is listed as not shown."""
    bench = summary["benchmark"]
    s = benchmark_set(summary, protocol, stratum, group)
    if not s or not s.get("agents"):
        return [f"No `{stratum}` episodes under `{protocol}` on {group_text(group)}."]
    roles = bench["roles"]
    alpha = 1.0 - bench["confidence"]
    agents = s["agents"]

    def spl(a: str | None) -> str:
        v = agents.get(a or "")
        return f"{fmt(v['SPL'])} [{fmt(v['SPL_ci'][0])}, {fmt(v['SPL_ci'][1])}]" if v else "–"

    out = []
    scale = (f"On the `{stratum}` episodes under `{protocol}` on {group_text(group)} ({s['episodes']} episodes in "
             f"{s['scenes']} scenes; every value a mean over scenes): the floor (`{roles.get('floor')}`) has SPL "
             f"{spl(roles.get('floor'))}, the per-scan `random` {spl(roles['random'])}")
    if roles.get("type_oracle_prior") in agents:
        scale += f", the static ceiling (`{roles['type_oracle_prior']}`) {spl(roles['type_oracle_prior'])}"
    scale += f", the scene ceiling (`{roles['scene_oracle_prior']}`) {spl(roles['scene_oracle_prior'])}."
    out.append(scale)
    emb = [e for e in roles["embeddings"] if e in agents and agents[e]["prior_gain"] is not None]
    if emb:
        best = max(emb, key=lambda e: (agents[e]["SPL"], e))
        v = agents[best]
        line = (f"The highest SPL among the embeddings is `{best}`'s, {spl(best)}: prior_gain "
                f"{fmt(v['prior_gain'])} [{fmt(v['prior_gain_ci'][0])}, {fmt(v['prior_gain_ci'][1])}]")
        if v.get("static_gain") is not None:
            line += (f", static_gain {fmt(v['static_gain'])} [{fmt(v['static_gain_ci'][0])}, "
                     f"{fmt(v['static_gain_ci'][1])}]")
        line += " (the ranking itself is a claim only where a comparison below survives)."
        out.append(line)
    if s.get("context_gap") is not None:
        out.append(f"Headroom: the static ceiling stands {fmt(s.get('static_headroom'))} SPL above the floor; the "
                   f"context gap, what only the scene itself can give (scene-oracle − type-oracle), is "
                   f"{fmt(s['context_gap'])} [{fmt(s['context_gap_ci'][0])}, {fmt(s['context_gap_ci'][1])}].")
    shown, not_shown = shown_and_not(s["comparisons"], alpha)
    n = len(s["comparisons"])
    if shown:
        out.append(f"Shown (Holm-adjusted sign-flip p < {alpha:.2f} in the family of these {n} comparisons): "
                   + "; ".join(f"`{c['a']}` {'above' if c['SPL_diff'] > 0 else 'below'} `{c['b']}` "
                               f"({comparison_text(c)})" for c in shown) + ".")
    else:
        out.append(f"No comparison of these {n} survives the Holm correction at {alpha:.2f}.")
    if not_shown:
        out.append("Not shown (no difference at this power after the correction): "
                   + "; ".join(f"`{c['a']}` vs `{c['b']}` ({comparison_text(c)})" for c in not_shown) + ".")
    mdes = [c["min_detectable_diff"] for c in s["comparisons"] if c.get("min_detectable_diff") is not None]
    if mdes:
        out.append(f"Power: with {s['scenes']} scenes these paired tests detect a per-scene mean ΔSPL of "
                   f"{fmt(min(mdes))}–{fmt(max(mdes))} at {int(round(100 * bench['power']))}% power "
                   f"(α = {alpha:.2f}, before the correction); smaller true differences can go unseen.")
    return out


def task_sections(tasks: Mapping[str, Any], out_dir: Path, plot_dir: Path, protocol: str) -> list[Section]:
    """The multi-object and sequential sections (those in ``tasks``): what the numbers
    say under ``protocol`` and the other protocols, the tables, one figure each."""
    r = task_report
    kinds = (
        ("multi", "Multi-object search: n targets given at the start", r.intro_multi, r.multi_verdict,
         r.multi_delta_table, r.multi_agents_table, r.plot_spl_by_n, "spl_by_n",
         "SPL against the shortest tour by number of targets: joint (solid) and greedy-sequential (dashed) per "
         "prior (scene-clustered 95% CI)"),
        ("sequential", "Sequential search: one query after another, with memory", r.intro_sequential,
         r.sequential_verdict, r.sequential_gain_table, r.sequential_agents_table, r.plot_spl_by_leg, "spl_by_leg",
         "SPL by leg index: memory (solid) and no-memory (dashed) per prior (scene-clustered 95% CI)"),
    )
    out = []
    for key, title, intro, verdict, delta_table, agents_table, plot, figure, caption in kinds:
        if not tasks.get(key):
            continue
        protocols = list(tasks[key]["protocols"])
        first = protocol if protocol in protocols else protocols[0]
        ordered = [first, *(q for q in protocols if q != first)]
        sec = Section(title, key)
        sec.p(intro(tasks))
        for p in ordered:
            for line in verdict(tasks, p):
                sec.p(line)
        sec.p(tasks["statistics_note"])
        for p in ordered:
            sec.table(delta_table(tasks, p))
        sec.table(agents_table(tasks, first))
        write_csv(plot(tasks, out_dir / f"{figure}.png"), plot_dir / f"{figure}.csv")
        sec.figure(f"{figure}.png", caption)
        out.append(sec)
    return out


def build_report(
    summary: Mapping[str, Any],
    episodes: pd.DataFrame,
    examples: Mapping[str, Any],
    model_metrics: Mapping[str, Mapping[str, Any]],
    out_dir: Path,
    config: ReportConfig = ReportConfig(),
    coverage: pd.DataFrame | None = None,
    similar: Mapping[str, Any] | None = None,
    triples: pd.DataFrame | None = None,
    tasks: Mapping[str, Any] | None = None,
) -> tuple[str, str]:
    """Write the plots (PNG) and their data (``plots/*.csv``) into ``out_dir``;
    return (markdown, html). ``tasks``: ``task_summary.json`` of the multi-object
    and sequential tasks (a section each after the controls), when they were run."""
    main_protocol, example_agent, kg_queries = config.main_protocol, config.example_agent, config.kg_queries
    headline_protocol, headline_stratum = config.headline_protocol, config.headline_stratum
    out_dir = Path(out_dir)
    plot_dir = out_dir / "plots"
    plot_dir.mkdir(parents=True, exist_ok=True)
    protocols = list(summary["protocols"])
    main = main_protocol if main_protocol in protocols else protocols[0]
    ordered = [main, *[q for q in protocols if q != main]]
    bench = summary.get("benchmark") or {}
    has_bench = bool(bench.get("protocols"))
    head_p = headline_protocol if headline_protocol in bench.get("protocols", {}) else (
        sorted(bench["protocols"])[0] if has_bench else headline_protocol)
    figures: list[tuple[str, str]] = []

    sr_rows: list[dict[str, Any]] = []
    for p in ordered:
        sr_rows += plot_sr_spl(summary, p, out_dir / f"sr_spl_{p}.png")
        figures.append((f"sr_spl_{p}.png", f"SR and SPL per room type and agent (`{p}`, base episodes)"))
    write_csv(sr_rows, plot_dir / "sr_spl.csv")
    length_rows: list[dict[str, Any]] = []
    curve_agents = None
    if has_bench:
        r = bench["roles"]
        curve_agents = [*r["embeddings"], *([r["cooccurrence_prior"]] if r.get("cooccurrence_prior") else []),
                        r["random"], *([r["type_oracle_prior"]] if r.get("type_oracle_prior") else []),
                        r["scene_oracle_prior"]]
    for p in ordered:
        unit = 1.0 if summary["protocols"][p].get("unit") == "nodes" else float(summary["grid_size"])
        length_rows += plot_spl_by_length(episodes, p, out_dir / f"spl_by_length_{p}.png", unit, curve_agents,
                                          seed=int(summary.get("config", {}).get("seed", 33)))
        figures.append((f"spl_by_length_{p}.png", f"SPL against shortest-path length (`{p}`; base episodes "
                                                  f"less the unreachable ones; bands: scene-clustered 95% CI)"))
    write_csv(length_rows, plot_dir / "spl_by_length.csv")
    head_group = bench.get("headline_split") if has_bench else None
    if has_bench:
        write_csv(plot_prior_gain(summary, out_dir / "prior_gain.png", group=head_group), plot_dir / "prior_gain.csv")
        write_csv(plot_headroom(summary, out_dir / "headroom.png", headline_stratum, group=head_group),
                  plot_dir / "headroom.csv")
    ex_name = example_agent if example_agent in examples else (sorted(examples)[0] if examples else None)
    if ex_name is not None:
        plot_trajectory(examples[ex_name], out_dir / "trajectory.png")
        ex = examples[ex_name]
        figures.append(("trajectory.png", f"Example trajectory: `{ex_name}` on a `{ex.get('stratum', '')}` "
                                          f"`{ex.get('protocol', '')}` episode, sub-goals numbered in order"))
    learned = False
    if similar and triples is not None and len(triples):
        kg_rows = plot_kg_neighbourhoods(triples, similar, list(kg_queries), out_dir / "kg_neighbourhoods.png")
        write_csv(kg_rows, plot_dir / "kg_neighbourhoods.csv")
        learned = bool(kg_rows)

    cfg = summary.get("config", {})
    intro = Section("Navigation evaluation", "setup")
    intro.p(f"Object-goal navigation with Algorithm 1 on cached sight: {summary.get('scenes')} scenes "
            f"(split `{cfg.get('split')}`), {summary.get('episodes_per_agent_protocol')} base episodes per agent "
            f"and protocol (episode mode `{cfg.get('episode_mode')}`, {cfg.get('starts_per_pair')} start cells per "
            f"scene and query type, seed {cfg.get('seed')}), move mode `{cfg.get('move_mode')}`, "
            f"STEP_MULTIPLE {cfg.get('step_multiple')}, VISIBLE_AREA_THRESHOLD {cfg.get('visible_area_threshold')}.")
    sections = [intro]

    head = Section("Headline: which embedding gives the best spatial prior?", "headline-section")
    if has_bench:
        head.p(f"The headline is measured on {group_text(head_group)} only; choices may be tuned on the `val` "
               f"scenes, reported apart below. The paper's released vectors (`reference-*`) come from a knowledge "
               f"base that is not split by scene: they may have seen the evaluation scenes.")
        for line in verdict(summary, head_p, headline_stratum, head_group):
            head.p(line)
        head.table(headline_table(summary, head_p, headline_stratum, head_group))
        head.table(comparisons_table(summary, head_p, headline_stratum, "headline-comparisons", head_group))
        head.figure("headroom.png", "The scale of the benchmark: floor → each prior → static ceiling → scene ceiling "
                                    "(SPL, 95% t intervals on scene means)")
        head.figure("prior_gain.png", "prior_gain per agent, protocol and stratum (95% t intervals; hatched: "
                                      "inverted controls)")
    else:
        head.p(f"No benchmark: {bench.get('skipped', 'the summary has no benchmark section')}.")
    sections.append(head)
    other_groups = [g for g in bench.get("scene_groups", []) if g != head_group] if has_bench else []
    for g in other_groups:
        sec = Section(f"The `{g}` scenes apart", f"group-{g}")
        sec.p(f"The same set on {group_text(g)} (where model settings may have been chosen: not the headline).")
        for line in verdict(summary, head_p, headline_stratum, g):
            sec.p(line)
        sec.table(headline_table(summary, head_p, headline_stratum, g, table_id=f"headline-{g}"))
        sec.table(comparisons_table(summary, head_p, headline_stratum, f"comparisons-{g}", g))
        sections.append(sec)

    for p in ordered:
        sec = Section(f"Table 1 layout — protocol `{p}`", f"table1-{p}")
        sec.p("The paper's layout on the base episodes, as reproduced since the start. Its intervals are "
              "per-episode bootstrap intervals (episodes treated as independent); the benchmark sections above and "
              "below use scene-clustered ones.")
        sec.table(table1(summary, p))
        sections.append(sec)

    if has_bench:
        st = Section("Strata", "strata")
        st.p(bench["statistics_note"])
        st.table(strata_counts_table(summary))
        for p in bench["protocols"]:
            st.table(strata_table(summary, p))
        for p in bench["protocols"]:
            for name in ("hard", "all"):
                st.table(comparisons_table(summary, p, name))
        sections.append(st)
        ctl = Section("Controls", "controls")
        ctl.table(controls_table(summary, headline_stratum))
        ctl.table(unreachable_table(summary))
        sections.append(ctl)
    if tasks:
        sections += task_sections(tasks, out_dir, plot_dir, head_p)

    figs = Section("Figures", "figures")
    for src, cap in figures:
        if (out_dir / src).is_file():
            figs.figure(src, cap)
    sections.append(figs)
    if learned:
        lw = Section("What the models learned", "learned")
        lw.p("For a few query types: their neighbourhood in the knowledge graph of the training scenes (edges "
             "coloured by relation, width by the number of scenes supporting them), and beside it each model's "
             "5 most similar types among the query types (filled bars: the type is also a KG neighbour).")
        lw.figure("kg_neighbourhoods.png", "KG neighbourhoods and each model's top-5 most similar types")
        sections.append(lw)
    tables = model_metrics_tables(model_metrics) if model_metrics else []
    if tables:
        mm = Section("Model metrics", "model-metrics")
        for t in tables:
            mm.table(t)
        sections.append(mm)
    if coverage is not None and len(coverage):
        cov = Section("Coverage", "coverage")
        cov.table(coverage_summary_table(coverage))
        sections.append(cov)
    app = Section("Appendix: per-episode statistics", "appendix")
    app.p("Everything above is scene-clustered. The numbers below treat every episode as independent, as the "
          "paper-layout tables' intervals do: they are too narrow and are kept for comparison only.")
    app.table(paired_table(summary))
    if has_bench:
        app.table(episode_ci_table(summary, head_p, headline_stratum, head_group))
    sections.append(app)

    markdown = _render(MARKDOWN_TEMPLATE, title=TITLE, sections=sections)
    page = _render(HTML_TEMPLATE, title=TITLE, sections=sections)
    return markdown, page
