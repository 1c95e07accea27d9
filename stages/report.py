"""Stage `report`: reports/index.html + reports/nav_eval.md (Jinja2 templates), PNG
plots and their data (reports/plots/*.csv).

Thin glue over :mod:`nav_eval.report.document`: reads artifacts/nav_eval/ (summary,
episodes, examples, coverage, similar types, and the multi-object and sequential
tasks' summary when nav_eval ran them), the trained models' metrics.json, the
KG's metrics.json and triples (the "what the models learned" picture).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pipeline.stage import StageContext
from stages.trained import trained_models

OUT = "reports/"


def _json(path: Path) -> Any:
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}


def _figures(folder: Path) -> dict[str, Any] | None:
    """A stage's full figures: its summary.json, else its (headline) metrics.json."""
    for name in ("summary.json", "metrics.json"):
        if (folder / name).is_file():
            figures: dict[str, Any] = json.loads((folder / name).read_text(encoding="utf-8"))
            return figures
    return None


#: the columns of episodes.parquet the report reads (the SPL-by-length curves)
EPISODE_COLUMNS = ("scene", "embedding", "protocol", "reason", "episode_set", "stratum", "l", "spl")


def run(ctx: StageContext) -> None:
    import pandas as pd

    from kg.params import from_section
    from nav_eval.report.config import ReportConfig
    from nav_eval.report.document import build_report

    nav = ctx.dep("artifacts/nav_eval")
    summary = json.loads((nav / "summary.json").read_text(encoding="utf-8"))
    episodes = pd.read_parquet(nav / "episodes.parquet", columns=list(EPISODE_COLUMNS))
    examples = _json(nav / "examples.json")
    similar = _json(nav / "similar.json")
    cov_path = nav / "coverage.parquet"
    coverage = pd.read_parquet(cov_path) if cov_path.is_file() else None
    tasks = _json(nav / "task_summary.json")  # the multi-object and sequential tasks, when run
    models = {}
    for name, where in sorted(trained_models(ctx.params).items()):
        figures = _figures(ctx.dep(where.folder))
        if figures is not None:
            models[name] = figures
    kg = ctx.dep("data/kg/")
    if (kg_figures := _figures(kg)) is not None:
        models["kg"] = kg_figures
    triples = pd.read_parquet(kg / "triples.parquet") if (kg / "triples.parquet").is_file() else None
    out = ctx.out(OUT)
    config: ReportConfig = from_section(ReportConfig, ctx.param("report"), "report")
    md, page = build_report(summary, episodes, examples, models, out, config, coverage=coverage, similar=similar,
                            triples=triples, tasks=tasks)
    (out / "nav_eval.md").write_text(md, encoding="utf-8")
    (out / "index.html").write_text(page, encoding="utf-8")
