"""Stage `nav_eval`: Algorithm 1 on the cached sight, every embedding + baselines.

Thin glue: reads the scene tables, the visibility table, the relations (the
training scenes' rows make the cooccurrence-prior control) and the embedding store
(the `current` version of every model, or of those in ``nav.models``) and the
contextual prior (``artifacts/models/context/model.json``, played with its inversion
beside the controls), calls
:func:`nav_eval.evaluation.driver.evaluate_all` with ``ctx.imap`` bound to the worker count (the
scenes on the run's executor: the run's workers as local processes, or a Ray cluster, streamed
in scene order), writes ``artifacts/nav_eval/``:
``episodes.parquet`` (each scene's rows written as it arrives: :class:`RowGroupWriter`),
``summary.json``, ``metrics.json`` (the headline numbers),
``coverage.parquet``, ``examples.json``, ``similar.json``; with ``nav.multi.enabled``
or ``nav.sequential.enabled`` also the multi-object and sequential tasks
(:mod:`nav_eval.tasks.evaluation`): ``task_episodes.parquet``, ``task_summary.json``.
"""
from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.stage import StageContext

if TYPE_CHECKING:
    import pyarrow as pa

OUT = "artifacts/nav_eval/"
STORE = "artifacts/embeddings/"
RELATIONS = "data/relations/relations.parquet"
CONTEXT_MODEL = "artifacts/models/context/model.json"
MANIFEST = "artifacts/export_manifest.json"


class RowGroupWriter:
    """A Parquet file written as its rows arrive, in row groups of exactly ``rows``
    rows (the last one: the rest). At most one row group plus the last arrival are
    held; every row group is written from one contiguous array per column, so the
    bytes are those of the whole table written at once with this row-group size,
    however the rows were split when they arrived."""

    def __init__(self, path: Path, schema: pa.Schema, rows: int) -> None:
        import pyarrow.parquet as pq

        self.rows = rows
        self.held: list[pa.Table] = []
        self.held_rows = 0
        self.writer = pq.ParquetWriter(path, schema)

    def write(self, table: pa.Table) -> None:
        import pyarrow as pa

        self.held.append(table)
        self.held_rows += table.num_rows
        if self.held_rows >= self.rows:
            block = pa.concat_tables(self.held).combine_chunks()
            full = self.held_rows - self.held_rows % self.rows
            self.writer.write_table(block.slice(0, full), row_group_size=self.rows)
            self.held, self.held_rows = [block.slice(full)], self.held_rows - full

    def close(self) -> None:
        import pyarrow as pa

        if self.held_rows:
            self.writer.write_table(pa.concat_tables(self.held).combine_chunks(), row_group_size=self.rows)
        self.writer.close()


def run(ctx: StageContext) -> None:
    import pyarrow.parquet as pq
    from tqdm import tqdm

    from kg import vocabulary
    from kg.errors import InputError
    from kg.files import write_json
    from models.context.layout import LAYOUT_COLUMNS
    from nav_eval.config import NavConfig
    from nav_eval.core.env import NAV_CELL_COLUMNS, NAV_OBJECT_COLUMNS, NAV_SIGHT_COLUMNS, nav_tables
    from nav_eval.core.metrics import EPISODE_SCHEMA
    from nav_eval.evaluation.driver import ROW_GROUP_ROWS, evaluate_all
    from nav_eval.evaluation.episodes import split_scene_names
    from nav_eval.tasks.evaluation import TASK_EPISODE_SCHEMA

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
    context = _context_scorer(ctx, tables, objects)
    relations = pq.read_table(ctx.dep(RELATIONS), columns=["head", "relation", "tail", "scene", "split"]).to_pandas()

    embeddings, seeds = _embeddings(ctx, config.models)

    out = ctx.out(OUT)
    # Each scene's rows are written as the scenes arrive, in scene order.
    writers = {"episodes": RowGroupWriter(out / "episodes.parquet", EPISODE_SCHEMA, ROW_GROUP_ROWS)}
    if tasks.enabled:
        writers["tasks"] = RowGroupWriter(out / "task_episodes.parquet", TASK_EPISODE_SCHEMA, ROW_GROUP_ROWS)

    def sink(episodes: pa.Table, task_rows: pa.Table | None) -> None:
        writers["episodes"].write(episodes)
        if task_rows is not None:
            writers["tasks"].write(task_rows)

    # The policy loop is pure Python: local workers are processes (threads would take
    # turns under the GIL); the outputs are the same for any number of them (the run's
    # worker count, which ctx.imap reads itself).
    mapper: Any = functools.partial(ctx.imap, processes=True)
    try:
        result, more = evaluate_all(
            tables, embeddings, config, tasks, relations, mapper=mapper,
            progress=lambda items: tqdm(items, total=len(tables.scenes), desc="nav_eval", unit="scene"),
            context=context, sink=sink, seed_embeddings=seeds)
    finally:  # a failed run's outputs are discarded by the engine, never swapped in
        for writer in writers.values():
            writer.close()
    result.summary["embedding_versions"] = {n: t.version for n, t in embeddings.items()}

    pq.write_table(result.coverage, out / "coverage.parquet")
    write_json(result.summary, out / "summary.json", sort_keys=True)
    write_json(result.examples, out / "examples.json", indent=1, sort_keys=True)
    write_json(result.metrics, out / "metrics.json", sort_keys=True)
    write_json(result.similar, out / "similar.json", indent=1, sort_keys=True)
    if more is not None:
        write_json(more.summary, out / "task_summary.json", indent=1, sort_keys=True)


def _context_scorer(ctx: StageContext, tables: Any, objects: pa.Table) -> Any:
    """The contextual prior, reading the evaluated scenes' objects (parents, boxes) as it
    sees them. Under the engine train_context always ran first; a hand-made project may
    have no model (then None: the prior is not played)."""
    from kg import vocabulary
    from models.context.layout import LAYOUT_COLUMNS, scene_layouts
    from models.context.model import ContextScorer, read_model

    if not ctx.dep(CONTEXT_MODEL).is_file():
        ctx.log.warning("nav_eval: no %s: the contextual prior is not played", CONTEXT_MODEL)
        return None
    return ContextScorer(read_model(ctx.dep(CONTEXT_MODEL)), scene_layouts(
        tables.scenes, {c: objects.column(c).to_pylist() for c in ("scene", *LAYOUT_COLUMNS)},
        vocabulary.query_types()))


def _embeddings(ctx: StageContext, wanted: Any) -> tuple[dict[str, Any], dict[str, dict[int, Any]]]:
    """The played tables: each model's `current` version (the one this run's export
    made, not the store's newest: the store is append-only, so after `-P deepwalk.dim=32`
    and back `latest` is still the dim-32 table; an imported model's last import), and
    the retraining seeds' versions of the trained models (bench.seeds; export's
    manifest), pooled only with the main seed's version they were trained beside."""
    from models.store import list_models, load_embeddings

    root = ctx.dep(STORE)
    models = list_models(root) if wanted == "all" else list(wanted)
    embeddings = {name: load_embeddings(name, "current", root=root) for name in sorted(models)}
    ctx.log.info("nav_eval: embeddings %s", ", ".join(f"{n}@{t.version}" for n, t in embeddings.items()))
    manifest = json.loads(ctx.dep(MANIFEST).read_text(encoding="utf-8")) if ctx.dep(MANIFEST).is_file() else {}
    main_seed = str((manifest.get("seeds") or {}).get("main"))
    seeds = {m: {int(s): load_embeddings(m, v, root=root) for s, v in by_seed.items() if s != main_seed}
             for m, by_seed in ((manifest.get("seeds") or {}).get("models") or {}).items()
             if m in embeddings and by_seed.get(main_seed) == embeddings[m].version}
    return embeddings, seeds
