"""Stage `nav_eval`: Algorithm 1 on the cached sight, every embedding + baselines.

Thin glue: reads the scene tables, the visibility table, the relations (the
training scenes' rows make the cooccurrence-prior control) and the embedding store
(the `current` version of every model, or of those in ``nav.models``) and the
contextual prior (``artifacts/models/context/model.json``, played with its inversion
beside the controls), calls
:func:`nav_eval.scene_eval.evaluate_all` with ``ctx.map`` (the scenes on the run's
executor: the run's workers as local processes, or a Ray cluster), writes
``artifacts/nav_eval/``:
``episodes.parquet``, ``summary.json``, ``metrics.json`` (the headline numbers),
``coverage.parquet``, ``examples.json``, ``similar.json``; with ``nav.multi.enabled``
or ``nav.sequential.enabled`` also the multi-object and sequential tasks
(:mod:`nav_eval.task_eval`): ``task_episodes.parquet``, ``task_summary.json``.
"""
from __future__ import annotations

import json

from pipeline.stage import StageContext

OUT = "artifacts/nav_eval/"
STORE = "artifacts/embeddings/"
RELATIONS = "data/relations/relations.parquet"
CONTEXT_MODEL = "artifacts/models/context/model.json"


def run(ctx: StageContext) -> None:
    import pyarrow.parquet as pq
    from tqdm import tqdm

    from kg import vocabulary
    from kg.errors import InputError
    from models.context.layout import LAYOUT_COLUMNS, scene_layouts
    from models.context.model import ContextScorer, read_model
    from models.store import list_models, load_embeddings
    from nav_eval.config import NavConfig
    from nav_eval.env import NAV_CELL_COLUMNS, NAV_OBJECT_COLUMNS, NAV_SIGHT_COLUMNS, nav_tables
    from nav_eval.episodes import split_scene_names
    from nav_eval.scene_eval import evaluate_all

    config = NavConfig.from_params(ctx.param("nav"), ctx.param("seed"))
    tasks = config.tasks
    scenes = pq.read_table(ctx.dep("data/scenes/scenes.parquet"))
    objects = pq.read_table(ctx.dep("data/scenes/objects.parquet"),
                            columns=sorted({"scene", *NAV_OBJECT_COLUMNS, *LAYOUT_COLUMNS}))
    reachable = pq.read_table(ctx.dep("data/scenes/reachable.parquet"), columns=["scene", *NAV_CELL_COLUMNS])
    sight_path = ctx.dep("data/visibility/visibility.parquet")
    visibility = pq.read_table(sight_path, columns=["scene", *NAV_SIGHT_COLUMNS])
    names = split_scene_names(scenes.select(["scene", "split"]).to_pandas(), config.split)
    if not names:
        raise InputError(f"nav_eval: the acquired scenes have no scene of nav.split {config.split!r} "
                         f"(their splits: {sorted(set(scenes.column('split').to_pylist()))}); "
                         "try -P nav.split=all")
    # Scenes the visibility stage did not cast (sight.scenes) would play as "nothing
    # visible" and drag SR down silently: leave them out, and say so.
    meta = pq.read_schema(sight_path).metadata or {}
    if b"rendered_scenes" in meta:
        rendered = set(json.loads(meta[b"rendered_scenes"]))
        dropped = [n for n in names if n not in rendered]
        if dropped:
            ctx.log.warning("nav_eval: %d scene(s) of split %r have no cached sight (sight.scenes) "
                            "and are left out: %s", len(dropped), config.split, ", ".join(dropped))
        names = [n for n in names if n in rendered]
        if not names:
            raise InputError(f"nav_eval: no scene of split {config.split!r} was rendered by the visibility stage "
                             f"(sight.scenes); nothing to evaluate")
    tables = nav_tables(scenes, objects, reachable, visibility, vocabulary.query_types(),
                        config.visible_area_threshold, scene_names=names)
    # The contextual prior reads the evaluated scenes' objects (parents, boxes) as it sees them.
    # Under the engine train_context always ran first; a hand-made project may have no model.
    context = None
    if ctx.dep(CONTEXT_MODEL).is_file():
        context = ContextScorer(read_model(ctx.dep(CONTEXT_MODEL)), scene_layouts(
            tables.scenes, {c: objects.column(c).to_pylist() for c in ("scene", *LAYOUT_COLUMNS)},
            vocabulary.query_types()))
    else:
        ctx.log.warning("nav_eval: no %s: the contextual prior is not played", CONTEXT_MODEL)
    relations = pq.read_table(ctx.dep(RELATIONS), columns=["head", "relation", "tail", "scene", "split"]).to_pandas()

    root = ctx.dep(STORE)
    wanted = config.models
    models = list_models(root) if wanted == "all" else list(wanted)
    # Each model's `current` version: the one this run's export made, not the store's
    # newest (the store is append-only: after `-P deepwalk.dim=32` and back, `latest` is
    # still the dim-32 table); an imported model's last import.
    embeddings = {name: load_embeddings(name, "current", root=root) for name in sorted(models)}
    ctx.log.info("nav_eval: embeddings %s", ", ".join(f"{n}@{t.version}" for n, t in embeddings.items()))

    # The policy loop is pure Python: local workers are processes (threads would take
    # turns under the GIL); the outputs are the same for any number of them.
    result, more = evaluate_all(
        tables, embeddings, config, tasks, relations, mapper=ctx.map, workers=ctx.workers,
        processes=True,
        progress=lambda items: tqdm(items, total=len(tables.scenes), desc="nav_eval", unit="scene"), context=context)
    result.summary["embedding_versions"] = {n: t.version for n, t in embeddings.items()}

    out = ctx.out(OUT)
    pq.write_table(result.episodes, out / "episodes.parquet")
    pq.write_table(result.coverage, out / "coverage.parquet")
    (out / "summary.json").write_text(json.dumps(result.summary, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    (out / "examples.json").write_text(json.dumps(result.examples, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    (out / "metrics.json").write_text(json.dumps(result.metrics, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    (out / "similar.json").write_text(json.dumps(result.similar, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    if more is not None:
        pq.write_table(more.episodes, out / "task_episodes.parquet")
        (out / "task_summary.json").write_text(json.dumps(more.summary, indent=1, sort_keys=True) + "\n",
                                               encoding="utf-8")
