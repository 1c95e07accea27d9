"""Stage `export`: trained vectors + language baselines (+ the paper's vectors) -> embedding store.

Thin glue over :func:`models.store.export.export_all`. Its outs are the store
``artifacts/embeddings/``, a persisted out (the engine hands over a copy of the
current store: versions imported with `pipeline embeddings import` stay, the export
checks and repairs the copy and adds to it), and ``artifacts/export_manifest.json``:
the versions this run stands for, with the language-coverage report (and, with
``bench.seeds``, each trained model's version per training seed). No wall-clock
time in either, so an unchanged run leaves both byte-identical.
"""
from __future__ import annotations

from pathlib import Path

from pipeline.stage import StageContext
from stages.trained import retraining_seeds, seed_vectors, trained_models

MANIFEST = "artifacts/export_manifest.json"
STORE = "artifacts/embeddings/"


def run(ctx: StageContext) -> None:
    from kg.errors import InputError
    from kg.files import write_json
    from kg.params import from_section
    from models.store.config import ExportConfig
    from models.store.export import export_all

    trained = {}
    more = retraining_seeds(ctx.params)
    main = int(ctx.params["seed"]) if more else None
    seeded: dict[str, dict[int, Path]] = {}
    for model, where in trained_models(ctx.params).items():
        path = ctx.dep(f"{where.folder}vectors.parquet")
        if not path.is_file():
            raise InputError(f"export: {path} is missing (run {where.stage} first)")
        trained[model] = path
        for seed in more:
            seed_path = ctx.dep(seed_vectors(where.folder, seed, int(ctx.params["seed"])))
            if not seed_path.is_file():
                raise InputError(f"export: {seed_path} (bench.seeds {seed}) is missing (run {where.stage} first)")
            seeded.setdefault(model, {})[seed] = seed_path
    config: ExportConfig = from_section(ExportConfig, ctx.param("export"), "export")
    baselines = list(config.language_baselines)
    ref = config.reference_path
    ref_path = None
    if ref:
        ref_path = Path(ref) if Path(ref).is_absolute() else ctx.root / ref
    manifest = export_all(trained, baselines, ref_path, ctx.out(STORE), code_hash=ctx.code_hash, seeded=seeded,
                          main_seed=main)
    out = ctx.out(MANIFEST)
    write_json(manifest, out, sort_keys=True)
