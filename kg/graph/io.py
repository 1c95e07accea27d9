"""The KG's files: the relation table it is built from, and the ``data/kg/`` folder
(``nodes.parquet``, ``triples.parquet``, ``kg.graphml``, ``openke/``, ``summary.json`` and
its headline ``metrics.json``)
that :func:`write_kg` writes and :func:`load_kg` reads back."""
from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from kg.files import write_json
from kg.graph.config import KGInputError
from kg.graph.metrics import kg_headline, kg_metrics
from kg.graph.model import KnowledgeGraph
from kg.openke import write_openke
from kg.vocabulary import LP_SPLITS, SCENE_SPLITS

if TYPE_CHECKING:
    import pandas as pd

RELATION_COLUMNS: tuple[str, ...] = ("head", "relation", "tail", "scene", "room_type", "split", "count")
TRIPLE_COLUMNS: tuple[str, ...] = ("head", "relation", "tail", "weight", "support", "p_tail", "split")


def read_relations(path: Path) -> pd.DataFrame:
    """Read ``relations.parquet`` and check its columns (errors name the file and field)."""
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.exists():
        raise KGInputError(f"{path}: relation table not found")
    table = pq.read_table(path)
    missing = [c for c in RELATION_COLUMNS if c not in table.column_names]
    if missing:
        raise KGInputError(f"{path}: missing column(s) {missing}; have {table.column_names}")
    df = table.select(list(RELATION_COLUMNS)).to_pandas()
    return validate_relations(df, str(path))


def validate_relations(df: pd.DataFrame, where: str = "relations") -> pd.DataFrame:
    """``df`` itself once its columns are there, its key fields are not null, its
    splits are scene splits and every count is an integer >= 1."""
    missing = [c for c in RELATION_COLUMNS if c not in df.columns]
    if missing:
        raise KGInputError(f"{where}: missing column(s) {missing}")
    for col in ("head", "relation", "tail", "scene", "split"):
        if df[col].isna().any():
            row = int(np.flatnonzero(df[col].isna().to_numpy())[0])
            raise KGInputError(f"{where}: field {col!r} is null in row {row}")
    bad = sorted(set(df["split"].unique()) - set(SCENE_SPLITS))
    if bad:
        raise KGInputError(f"{where}: field 'split' has unknown values {bad}; expected {list(SCENE_SPLITS)}")
    counts = df["count"].to_numpy()
    if df["count"].isna().any() or (counts < 1).any():
        row = int(np.flatnonzero(df["count"].isna().to_numpy() | (np.nan_to_num(counts.astype(float)) < 1))[0])
        raise KGInputError(f"{where}: field 'count' must be an integer >= 1 (row {row}: {df['count'].iloc[row]!r})")
    return df


def write_kg(folder: Path, kg: KnowledgeGraph) -> dict[str, Any]:
    """Write the five outputs into ``folder``; returns the metrics written."""
    import networkx as nx
    import pyarrow as pa
    import pyarrow.parquet as pq

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    meta = {b"kg": json.dumps({"source": kg.source, "relations": list(kg.relations)}, sort_keys=True).encode()}
    nodes = pa.table(
        [
            pa.array(list(kg.entities), pa.string()),
            pa.array(list(kg.kinds), pa.string()),
            pa.array(kg.degrees(), pa.int64()),
        ],
        schema=pa.schema([("entity", pa.string()), ("kind", pa.string()), ("degree", pa.int64())], metadata=meta),
    )
    pq.write_table(nodes, folder / "nodes.parquet", compression="zstd")
    tschema = pa.schema(
        [("head", pa.string()), ("relation", pa.string()), ("tail", pa.string()), ("weight", pa.float64()),
         ("support", pa.int64()), ("p_tail", pa.float64()), ("split", pa.string())],
        metadata=meta,
    )
    triples = pa.Table.from_pandas(kg.to_frame(), schema=tschema, preserve_index=False).replace_schema_metadata(meta)
    pq.write_table(triples, folder / "triples.parquet", compression="zstd")
    nx.write_graphml(kg.graph, folder / "kg.graphml")
    splits = {sp: kg.split_triples(sp) for sp in LP_SPLITS}
    splits["gt"] = kg.triples  # every triple: the filter set of filtered ranking
    write_openke(folder / "openke", list(kg.entities), list(kg.relations), splits)
    metrics = kg_metrics(kg)
    write_json(metrics, folder / "summary.json", sort_keys=True)
    write_json(kg_headline(metrics), folder / "metrics.json", sort_keys=True)
    return metrics


def load_kg(path: Path) -> KnowledgeGraph:
    """Read a folder written by :func:`write_kg` (``data/kg/``)."""
    import pyarrow.parquet as pq

    folder = Path(path)
    for name in ("nodes.parquet", "triples.parquet"):
        if not (folder / name).exists():
            raise KGInputError(f"{folder / name}: not found (run build_kg)")
    nodes = pq.read_table(folder / "nodes.parquet")
    for col in ("entity", "kind"):
        if col not in nodes.column_names:
            raise KGInputError(f"{folder / 'nodes.parquet'}: missing column {col!r}")
    tt = pq.read_table(folder / "triples.parquet")
    missing = [c for c in TRIPLE_COLUMNS if c not in tt.column_names]
    if missing:
        raise KGInputError(f"{folder / 'triples.parquet'}: missing column(s) {missing}")
    meta = json.loads((tt.schema.metadata or {}).get(b"kg", b"{}"))
    entities = nodes.column("entity").to_pylist()
    eidx = {e: i for i, e in enumerate(entities)}
    rel_col = tt.column("relation").to_pylist()
    relations = list(meta.get("relations") or dict.fromkeys(rel_col))
    ridx = {r: i for i, r in enumerate(relations)}

    def ids(col: str, index: dict[str, int], fname: str) -> np.ndarray:
        vals = tt.column(col).to_pylist() if col != "relation" else rel_col
        try:
            return np.fromiter((index[v] for v in vals), dtype=np.int64, count=len(vals))
        except KeyError as e:
            raise KGInputError(
                f"{folder / 'triples.parquet'}: field {col!r} value {e.args[0]!r} not in {fname}"
            ) from None

    trip = np.stack([ids("head", eidx, "nodes.parquet"), ids("relation", ridx, "the relation list"),
                     ids("tail", eidx, "nodes.parquet")], axis=1) if tt.num_rows else np.zeros((0, 3), np.int64)
    return KnowledgeGraph(
        entities=tuple(entities),
        kinds=tuple(nodes.column("kind").to_pylist()),
        relations=tuple(relations),
        triples=trip,
        weight=tt.column("weight").to_numpy().astype(np.float64),
        support=tt.column("support").to_numpy().astype(np.int64),
        p_tail=tt.column("p_tail").to_numpy().astype(np.float64),
        split=np.asarray(tt.column("split").to_pylist(), dtype=object),
        source=str(meta.get("source", "relations")),
    )
