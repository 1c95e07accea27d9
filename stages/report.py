"""Stage `report`: reports/nav_eval.md + reports/index.html + PNG plots.

Thin glue over :mod:`nav_eval.report.document`: reads artifacts/nav_eval/ (summary, episodes,
examples, coverage), the trained models' metrics.json and the KG's.
"""
from __future__ import annotations

import json

from pipeline.stage import StageContext

OUT = "reports/"
#: The trained models whose metrics the report shows (each one a declared dep).
MODELS = ("deepwalk", "analogy", "spatial")


def run(ctx: StageContext) -> None:
    import pandas as pd

    from nav_eval.report.document import build_report

    nav = ctx.dep("artifacts/nav_eval")
    summary = json.loads((nav / "summary.json").read_text(encoding="utf-8"))
    episodes = pd.read_parquet(nav / "episodes.parquet")
    examples_path = nav / "examples.json"
    examples = json.loads(examples_path.read_text(encoding="utf-8")) if examples_path.is_file() else {}
    cov_path = nav / "coverage.parquet"
    coverage = pd.read_parquet(cov_path) if cov_path.is_file() else None
    models = {}
    for name in sorted(MODELS):
        metrics = ctx.dep(f"artifacts/models/{name}/") / "metrics.json"
        if metrics.is_file():
            models[name] = json.loads(metrics.read_text(encoding="utf-8"))
    kg_metrics = ctx.dep("data/kg/metrics.json")
    if kg_metrics.is_file():
        models["kg"] = json.loads(kg_metrics.read_text(encoding="utf-8"))
    out = ctx.out(OUT)
    md, page = build_report(summary, episodes, examples, models, out,
                            main_protocol=ctx.param("report.main_protocol", "seed"),
                            example_agent=ctx.param("report.example_agent", None), coverage=coverage)
    (out / "nav_eval.md").write_text(md, encoding="utf-8")
    (out / "index.html").write_text(page, encoding="utf-8")
