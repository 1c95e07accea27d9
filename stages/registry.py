"""The project's stage list: pure declarations, no imports of stage code.

`pipeline dvc` generates dvc.yaml from this list; the engine derives the DAG
from outs -> deps, and each stage's code from the imports of its entry module
(so no code list is kept here); `data` names the non-Python project files the
code reads. Keep paths here in sync with docs/CONTRACTS.md.
"""
from pipeline.stage import Plot, StageSpec
from stages.trained import FOLDERS as MODEL_FOLDERS
from stages.trained import KGE_FOLDER, NATIVE, SEEDS_PARAM
from stages.trained import PARAMS as MODEL_LIST_PARAMS

#: acquire's tables (not its summary.json/metrics.json: a param that changes only
#: what acquire reports, e.g. data.reachable=derive on FloorPlans given their
#: layouts, leaves the tables and so every stage below fresh).
SCENE_TABLES = ("data/scenes/scenes.parquet", "data/scenes/objects.parquet", "data/scenes/reachable.parquet")

STAGES = [
    StageSpec(
        name="acquire",
        entry="stages.acquire:run",
        deps=(),
        outs=("data/scenes/",),
        params=("data",),
        path_params=("data.path",),
        metrics=("data/scenes/metrics.json",),
        description="Real AI2-THOR scene metadata and reachable cells -> scenes/objects/reachable tables",
    ),
    StageSpec(
        name="extract",
        entry="stages.extract:run",
        deps=SCENE_TABLES,
        outs=("data/relations/",),
        params=("extract",),
        metrics=("data/relations/metrics.json",),
        description="Typed spatial relations (on/in/near/in_room) per scene",
    ),
    StageSpec(
        name="build_kg",
        entry="stages.build_kg:run",
        deps=("data/relations/",),
        outs=("data/kg/",),
        params=("kg", "seed"),
        path_params=("kg.openke_path",),
        metrics=("data/kg/metrics.json",),
        description="Multi-relational knowledge graph, triples and link-prediction splits",
    ),
    StageSpec(
        name="train_deepwalk",
        entry="stages.train_deepwalk:run",
        deps=("data/kg/", "data/relations/", "data/scenes/objects.parquet"),
        outs=("artifacts/models/deepwalk/",),
        params=("deepwalk", "seed", SEEDS_PARAM),
        metrics=("artifacts/models/deepwalk/metrics.json",),
        description="DeepWalk (CSR random walks + gensim skip-gram)",
    ),
    StageSpec(
        name="train_analogy",
        entry="stages.train_analogy:run",
        deps=("data/kg/",),
        outs=("artifacts/models/analogy/",),
        params=("analogy", "seed", SEEDS_PARAM),
        metrics=("artifacts/models/analogy/metrics.json",),
        description="ANALOGY multi-relational embeddings with filtered link-prediction evaluation",
    ),
    StageSpec(
        name="train_kge",
        entry="stages.train_kge:run",
        deps=("data/kg/",),
        outs=(KGE_FOLDER,),
        params=("kge", "seed", SEEDS_PARAM),
        description="The kge.models list (PyKEEN's model zoo) on the same split, both evaluators' filtered ranks",
    ),
    StageSpec(
        name="train_spatial",
        entry="stages.train_spatial:run",
        # The other models' vectors only for the intrinsic check in metrics.json.
        deps=(*SCENE_TABLES, "data/kg/", "artifacts/models/deepwalk/vectors.parquet",
              "artifacts/models/analogy/vectors.parquet"),
        outs=("artifacts/models/spatial/",),
        params=("spatial", "seed", "kg.scene_splits", SEEDS_PARAM),
        metrics=("artifacts/models/spatial/metrics.json",),
        description="Vectors fitted to the object types' distances in the training scenes (geodesic, box gap)",
    ),
    StageSpec(
        name="export",
        entry="stages.export:run",
        deps=MODEL_FOLDERS,
        # The store is append-only: the engine hands the stage the current store to add to,
        # so versions made by `pipeline embeddings import` stay.
        outs=("artifacts/embeddings/", "artifacts/export_manifest.json"),
        persist=("artifacts/embeddings/",),
        params=("export", "seed", SEEDS_PARAM, *MODEL_LIST_PARAMS),
        path_params=("export.reference_path",),
        data=("kg/data/thor_types.txt",),
        description="Versioned, append-only embedding tables + language baselines",
    ),
    StageSpec(
        name="visibility",
        entry="stages.visibility:run",
        deps=SCENE_TABLES,
        outs=("data/visibility/",),
        params=("sight",),
        data=("kg/data/query_types.txt",),
        metrics=("data/visibility/metrics.json",),
        description="Per (scene, cell, view) visible-bbox area fraction of every object (box ray casting)",
    ),
    StageSpec(
        name="train_context",
        entry="stages.train_context:run",
        deps=(*SCENE_TABLES, "data/visibility/visibility.parquet",
              *(f"artifacts/models/{m}/vectors.parquet" for m in NATIVE)),
        outs=("artifacts/models/context/", "artifacts/scorers/"),
        # the versioned scorer store keeps every version trained (models.store.scorers)
        persist=("artifacts/scorers/",),
        params=("context", "seed", "kg.scene_splits", "nav.visible_area_threshold", "nav.step_multiple",
                "nav.move_mode", "nav.max_path_factor", "nav.success_distance", "nav.objectnav_auto_stop"),
        data=("kg/data/query_types.txt",),
        metrics=("artifacts/models/context/metrics.json",),
        description="Contextual sub-goal prior: boosted trees scoring seen instances, from training-scene decisions",
    ),
    StageSpec(
        name="nav_eval",
        entry="stages.nav_eval:run",
        # Only the table: visibility's metrics.json may change without the sight changing.
        deps=(*SCENE_TABLES, "data/visibility/visibility.parquet", "artifacts/embeddings/",
              "artifacts/export_manifest.json", "data/relations/relations.parquet",
              "artifacts/models/context/model.json"),
        outs=("artifacts/nav_eval/",),
        params=("nav", "seed"),
        data=("kg/data/query_types.txt", "kg/data/thor_types.txt"),
        metrics=("artifacts/nav_eval/metrics.json",),
        description="Algorithm 1 object-goal navigation: SR / SPL per embedding, strata, controls, prior_gain",
    ),
    StageSpec(
        name="report",
        entry="stages.report:run",
        deps=("artifacts/nav_eval/", "data/kg/", *MODEL_FOLDERS),
        outs=("reports/",),
        params=("report", *MODEL_LIST_PARAMS),
        data=("nav_eval/report/templates/index.html.j2", "nav_eval/report/templates/nav_eval.md.j2"),
        # The figures, and the data of each as a table DVC draws (`dvc plots show`) on the
        # columns the report writes (nav_eval/report).
        plots=("reports/prior_gain.png", "reports/headroom.png", "reports/sr_spl_seed.png",
               "reports/sr_spl_objectnav.png",
               "reports/spl_by_length_seed.png", "reports/spl_by_length_objectnav.png", "reports/trajectory.png",
               "reports/kg_neighbourhoods.png", "reports/spl_by_n.png", "reports/spl_by_leg.png",
               Plot("reports/plots/prior_gain.csv", x="prior_gain", y="agent", template="bar_horizontal"),
               Plot("reports/plots/headroom.csv", x="SPL", y="agent", template="bar_horizontal"),
               Plot("reports/plots/sr_spl.csv", x="value", y="agent", template="bar_horizontal"),
               Plot("reports/plots/spl_by_length.csv", x="l_mid", y="SPL", template="scatter"),
               Plot("reports/plots/kg_neighbourhoods.csv", x="value", y="name", template="bar_horizontal"),
               Plot("reports/plots/spl_by_n.csv", x="n", y="SPL", template="scatter"),
               Plot("reports/plots/spl_by_leg.csv", x="leg", y="SPL", template="scatter")),
        description="HTML + Markdown report: prior_gain headline, the paper's Table 1 beside ours, strata, controls",
    ),
]
