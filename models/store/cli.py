"""`pipeline embeddings ...`: list, show, query, export and import tables of the embedding store.

A click group, loaded by the ``pipeline`` CLI only when invoked. The store root is ``--root``, else
``$SPATIAL_EMBEDDINGS_ROOT``, else ``<project>/artifacts/embeddings`` (the
``--project`` of ``pipeline``, or the nearest folder upwards with params.yaml
and pyproject.toml).
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import NoReturn

import click

from kg.vocabulary import ROOM_TYPES, thor_types
from models.store.errors import StoreError
from models.store.formats import FORMATS, ImportFormatError, import_vectors
from models.store.index import ROOT_ENV, parse_ref, read_index, store_root
from models.store.table import describe
from models.store.versions import load_embeddings


def _find_project(start: Path) -> Path | None:
    for d in (start, *start.parents):
        if (d / "params.yaml").is_file() and (d / "pyproject.toml").is_file():
            return d
    return None


def _root(ctx: click.Context) -> Path:
    obj = ctx.find_root().obj or {}
    explicit = ctx.obj.get("root") if isinstance(ctx.obj, dict) else None
    if explicit is not None:
        return Path(explicit)
    if os.environ.get(ROOT_ENV):
        return Path(os.environ[ROOT_ENV])
    given = obj.get("project") if isinstance(obj, dict) else None
    project = Path(given) if given else _find_project(Path.cwd())
    if project is not None:
        return project / "artifacts" / "embeddings"
    return store_root(None)


def _fail(exc: Exception) -> NoReturn:
    msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
    click.echo(f"error: {msg}", err=True)
    sys.exit(2)


#: What a command reports as "error: ..." (exit status 2) instead of a traceback.
_ERRORS = (StoreError, ImportFormatError, KeyError, FileNotFoundError, ValueError)


@click.group()
@click.option("--root", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Embedding-store folder (default: <project>/artifacts/embeddings or $SPATIAL_EMBEDDINGS_ROOT).")
@click.pass_context
def embeddings(ctx: click.Context, root: Path | None) -> None:
    """The versioned embedding store: list, show, similar, export, import."""
    parent = ctx.obj if isinstance(ctx.obj, dict) else {}
    ctx.obj = {**parent, "root": root}


@embeddings.command("list")
@click.option("--json", "as_json", is_flag=True, help="Print the index as JSON.")
@click.pass_context
def list_cmd(ctx: click.Context, as_json: bool) -> None:
    """Every model with its versions (newest last)."""
    root = _root(ctx)
    try:
        index = read_index(root)
    except _ERRORS as exc:
        _fail(exc)
    if as_json:
        click.echo(json.dumps({m: [e.__dict__ for e in es] for m, es in sorted(index.items())}, indent=2))
        return
    if not index:
        click.echo(f"(no embeddings in {root})")
        return
    click.echo(f"{'model':<20} {'version':<16} {'rows':>7} {'dim':>5}  {'created':<27} source")
    for model in sorted(index):
        entries = index[model]
        for i, e in enumerate(entries):
            mark = " (latest)" if i == len(entries) - 1 else ""
            click.echo(f"{model:<20} {e.version:<16} {e.rows:>7} {e.dim:>5}  {e.created:<27} {e.source}{mark}")


@embeddings.command("show")
@click.argument("ref", metavar="MODEL[@VERSION]")
@click.pass_context
def show_cmd(ctx: click.Context, ref: str) -> None:
    """Metadata of one version (params, hashes, metrics, alias rule, kinds)."""

    model, version = parse_ref(ref)
    try:
        table = load_embeddings(model, version, root=_root(ctx))
    except _ERRORS as exc:
        _fail(exc)
    click.echo(json.dumps(describe(table), indent=2, sort_keys=True))


@embeddings.command("similar")
@click.argument("ref", metavar="MODEL[@VERSION]")
@click.argument("entity")
@click.option("-k", "k", type=click.IntRange(min=1), default=10, show_default=True)
@click.pass_context
def similar_cmd(ctx: click.Context, ref: str, entity: str, k: int) -> None:
    """The K names most similar to ENTITY (cosine)."""

    model, version = parse_ref(ref)
    try:
        table = load_embeddings(model, version, root=_root(ctx))
        hits = table.most_similar(entity, k)
    except _ERRORS as exc:
        _fail(exc)
    click.echo(f"# {table.model}@{table.version}: nearest to {entity!r} ({', '.join(table.resolve(entity))})")
    for name, sim in hits:
        click.echo(f"{sim:+.4f}  {name}")


@embeddings.command("export")
@click.argument("ref", metavar="MODEL[@VERSION]")
@click.option("--format", "fmt", type=click.Choice(["word2vec", "csv"]), required=True)
@click.option("--binary", is_flag=True, help="word2vec: binary instead of text.")
@click.argument("path", type=click.Path(dir_okay=False, path_type=Path))
@click.pass_context
def export_cmd(ctx: click.Context, ref: str, fmt: str, binary: bool, path: Path) -> None:
    """Write one version as a word2vec file (gensim) or a CSV (entity, kind, v0..v{dim-1})."""

    model, version = parse_ref(ref)
    try:
        table = load_embeddings(model, version, root=_root(ctx))
    except _ERRORS as exc:
        _fail(exc)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "word2vec":
        bad = [e for e in table.entities if any(c.isspace() for c in e)]
        if bad:
            _fail(ValueError(f"word2vec names cannot hold white space: {bad[:5]}"))
        table.to_keyed_vectors().save_word2vec_format(str(path), binary=binary)
    else:
        import pandas as pd

        df = pd.DataFrame(table.vectors, columns=[f"v{i}" for i in range(table.dim)])
        df.insert(0, "kind", table.kinds)
        df.insert(0, "entity", table.entities)
        df.to_csv(path, index=False, float_format="%.8g")
    click.echo(f"wrote {table.model}@{table.version} ({len(table)} x {table.dim}) to {path}")


@embeddings.command("import")
@click.option("--format", "fmt", type=click.Choice(FORMATS), required=True)
@click.argument("path", type=click.Path(exists=True, path_type=Path))
@click.option("--name", required=True, help="Model name in the store (e.g. reference-graph, word2vec).")
@click.option("--names", "names_from", default=None, metavar="thor|FILE",
              help="word2vec/fasttext: store vectors of these names only (CamelCase split, averaged): "
                   "'thor' = the AI2-THOR object and room types, or a file with one name a line.")
@click.pass_context
def import_cmd(ctx: click.Context, fmt: str, path: Path, name: str, names_from: str | None) -> None:
    """Add a vector file to the store as a new version of NAME (nothing if identical content is there)."""
    names = None
    if names_from is not None:
        if fmt.startswith("spatialembeddings"):
            _fail(ValueError("--names applies to word2vec and fasttext imports only"))
        if names_from == "thor":
            names = list(thor_types()) + list(ROOM_TYPES)
        else:
            p = Path(names_from)
            if not p.is_file():
                _fail(FileNotFoundError(f"--names: {p} is not a file"))
            names = [ln.strip() for ln in p.read_text(encoding="utf-8").splitlines() if ln.strip()]
    try:
        sv = import_vectors(fmt, path, name, root=_root(ctx), names=names)
    except _ERRORS as exc:
        _fail(exc)
    e = sv.entry
    state = "new version" if sv.created_new else "already stored (identical content)"
    click.echo(f"{e.model}@{e.version}: {e.rows} x {e.dim}, {state}")
