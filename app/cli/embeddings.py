"""`pipeline embeddings ...`: list, show, query, export, import and check tables of the embedding store.

A click group, loaded by the ``pipeline`` CLI only when invoked; this module imports
nothing but click at first, so that ``pipeline --help`` stays light (each command
imports what it needs).

Which store: ``--root DIR`` if given; else, inside a project (``pipeline --project``,
or the nearest folder upwards with params.yaml and pyproject.toml), the project's
``artifacts/embeddings``, the one the pipeline reads and writes; else
``$SPATIAL_EMBEDDINGS_ROOT``. Inside a project that variable is ignored, with a note
when it names another folder: an import must reach the store the pipeline scores
(nav_eval reads the project's store only), and a query must answer about that
store, so the project wins and the note says so; ``--root`` writes elsewhere on
purpose. Commands that change the project's store (``import``, ``fsck --repair``)
hold the project's run lock, so that no run swaps the store away meanwhile.

Every command names the versions it used as ``model@version``; a version
reference is ``current`` (the default: what the current export made, or an imported
model's last import), ``latest`` (the newest stored), an id or a unique prefix.
"""
from __future__ import annotations

import json
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Any, NoReturn

import click

ROOT_ENV = "SPATIAL_EMBEDDINGS_ROOT"
STORE = Path("artifacts") / "embeddings"
#: Exit status of `fsck` when it found (or left) problems.
EXIT_PROBLEMS = 1


def _fail(exc: BaseException | str) -> NoReturn:
    msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
    click.echo(f"error: {msg}", err=True)
    sys.exit(2)


def _note(text: str) -> None:
    click.echo(f"note: {text}", err=True)


def _errors() -> tuple[type[BaseException], ...]:
    """What a command reports as "error: ..." (exit status 2) instead of a traceback."""
    from kg.errors import InputError

    return InputError, KeyError, FileNotFoundError


def project_root(ctx: click.Context) -> Path | None:
    """The project around the command (``pipeline --project`` or the working folder), if any."""
    obj = ctx.find_root().obj
    find_root = obj.get("find_root") if isinstance(obj, dict) else None
    if find_root is None:
        return None
    try:
        root: Path = find_root()
        return root
    except Exception as exc:
        if getattr(type(exc), "user_error", False):  # no project here: the engine's ProjectError
            return None
        raise


def _same(a: str | Path, b: str | Path) -> bool:
    return os.path.realpath(a) == os.path.realpath(b)


def _store(ctx: click.Context) -> tuple[Path, Path | None]:
    """(the store root, the project whose store it is, if it is one)."""
    explicit: Path | None = ctx.obj.get("root") if isinstance(ctx.obj, dict) else None
    project = project_root(ctx)
    env = os.environ.get(ROOT_ENV)
    if explicit is not None:
        owner = project if project is not None and _same(explicit, project / STORE) else None
        return explicit, owner
    if project is not None:
        root = project / STORE
        if env and not _same(env, root):
            _note(f"${ROOT_ENV} ({env}) is not this project's store: using {root}, the store the pipeline "
                  f"reads (pass --root {env} to use the other one)")
        return root, project
    if env:
        return Path(env), None
    _fail(f"not inside a project (no params.yaml and pyproject.toml here or above): pass --root DIR "
          f"or set ${ROOT_ENV} to name the embedding store")


@contextmanager
def _writing(ctx: click.Context, project: Path | None) -> Iterator[None]:
    """Hold the project's run lock while changing its store (no lock for a store outside one)."""
    obj = ctx.find_root().obj
    run_lock = obj.get("run_lock") if isinstance(obj, dict) else None
    with run_lock() if project is not None and run_lock is not None else nullcontext():
        yield


def _load(ref: str, root: Path) -> Any:
    from models.store.index import parse_ref
    from models.store.versions import load_embeddings

    model, version = parse_ref(ref)
    try:
        return load_embeddings(model, version, root=root)
    except _errors() as exc:
        _fail(exc)


def _label(ref: str, table: Any) -> str:
    """``model@version`` and, when the reference was an alias, which (``deepwalk@8ca6... (current)``)."""
    from models.store.index import parse_ref

    asked = parse_ref(ref)[1]
    alias = f" ({asked})" if asked in ("current", "latest") else ""
    return f"{table.model}@{table.version}{alias}"


@click.group()
@click.option("--root", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Embedding-store folder (default: the project's artifacts/embeddings; outside a project "
                   f"${ROOT_ENV}).")
@click.pass_context
def embeddings(ctx: click.Context, root: Path | None) -> None:
    """The versioned embedding store: list, show, similar, export, import, fsck."""
    parent = ctx.obj if isinstance(ctx.obj, dict) else {}
    ctx.obj = {**parent, "root": root}


@embeddings.command("list")
@click.option("--json", "as_json", is_flag=True, help="Print the index as JSON.")
@click.pass_context
def list_cmd(ctx: click.Context, as_json: bool) -> None:
    """Every model with its versions (oldest first), marking `current` and `latest`."""
    from models.store.index import read_index

    root, _ = _store(ctx)
    try:
        index = read_index(root)
    except _errors() as exc:
        _fail(exc)
    if as_json:
        click.echo(json.dumps(json.loads(index.to_json()), indent=2))
        return
    if not index.models:
        click.echo(f"(no embeddings in {root})")
        return
    click.echo(f"# store {root}")
    click.echo(f"{'model@version':<38} {'seq':>4} {'rows':>8} {'dim':>5}  source")
    for model in sorted(index.models):
        entries = index.models[model]
        current = index.current.get(model, entries[-1].version)
        for e in entries:
            marks = [m for m, on in (("current", e.version == current), ("latest", e is entries[-1])) if on]
            aliases = f" ({', '.join(marks)})" if marks else ""
            click.echo(f"{e.ref:<38} {e.seq:>4} {e.rows:>8} {e.dim:>5}  {e.source}{aliases}")


@embeddings.command("show")
@click.argument("ref", metavar="MODEL[@VERSION]")
@click.pass_context
def show_cmd(ctx: click.Context, ref: str) -> None:
    """Metadata of one version (params, hashes, metrics, alias rule, kinds), as JSON."""
    from models.store.table import describe

    table = _load(ref, _store(ctx)[0])
    click.echo(json.dumps({"ref": _label(ref, table), **describe(table)}, indent=2, sort_keys=True))


@embeddings.command("similar")
@click.argument("ref", metavar="MODEL[@VERSION]")
@click.argument("entity")
@click.option("-k", "k", type=click.IntRange(min=1), default=10, show_default=True)
@click.option("--kind", default=None, metavar="KIND",
              help="Only candidates of this kind: object, room, location, ... (see `show`: kinds).")
@click.option("--url", default=None, metavar="URL",
              help="Ask a running `pipeline serve` (e.g. http://127.0.0.1:8765) instead of reading the store.")
@click.option("--token-file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="With --url: the file holding the service's bearer token.")
@click.pass_context
def similar_cmd(ctx: click.Context, ref: str, entity: str, k: int, kind: str | None, url: str | None,
                token_file: Path | None) -> None:
    """The K names most similar to ENTITY: rank, cosine, and z-score.

    z = (cosine - mean) / sd over ENTITY's cosines to every other name (of KIND):
    how far a neighbour stands out, which matters where all cosines are close (a
    DeepWalk table's lie between 0.98 and 0.995).
    """
    if url is not None:
        _similar_remote(url, token_file, ref, entity, k, kind)
        return
    if token_file is not None:
        _fail("--token-file applies with --url only")
    table = _load(ref, _store(ctx)[0])
    try:
        hits = table.neighbours(entity, k, kind=kind)
        rows = ", ".join(table.resolve(entity))
    except _errors() as exc:
        _fail(exc)
    pool = f" of kind {kind!r}" if kind else ""
    click.echo(f"# {_label(ref, table)}: nearest to {entity!r} ({rows}){pool}; "
               f"z = (cosine - mean) / sd over its cosines to all other names{pool}")
    click.echo(f"{'rank':>4}  {'cosine':>7}  {'z':>6}  name")
    for n in hits:
        click.echo(f"{n.rank:>4}  {n.cosine:>7.4f}  {n.z:>+6.2f}  {n.name}")


def _similar_remote(url: str, token_file: Path | None, ref: str, entity: str, k: int, kind: str | None) -> None:
    """`similar` answered by the service at ``url`` (app.serve.client), printed as from the store."""
    from app.serve.client import EmbeddingClient, ServiceError
    from models.store.index import parse_ref

    model, version = parse_ref(ref)
    token = None
    if token_file is not None:
        try:
            token = token_file.read_text(encoding="utf-8").strip().splitlines()[0].strip()
        except (OSError, UnicodeDecodeError, IndexError) as exc:
            _fail(f"--token-file {token_file}: cannot be read ({exc})")
    try:
        with EmbeddingClient(url, token=token) as client:
            answer = client.similar(model, entity, k=k, kind=kind, version=version)
    except (ServiceError, ValueError) as exc:
        _fail(str(exc))
    alias = f" ({version})" if version in ("current", "latest") else ""
    pool = f" of kind {kind!r}" if kind else ""
    rows = ", ".join(answer.get("rows") or [])
    click.echo(f"# {answer['model']}@{answer['version']}{alias} from {url}: nearest to {entity!r} ({rows}){pool}; "
               f"z = (cosine - mean) / sd over its cosines to all other names{pool}")
    click.echo(f"{'rank':>4}  {'cosine':>7}  {'z':>6}  name")
    for n in answer["results"]:
        click.echo(f"{n['rank']:>4}  {n['score']:>7.4f}  {n['z']:>+6.2f}  {n['name']}")


@embeddings.command("export")
@click.argument("ref", metavar="MODEL[@VERSION]")
@click.option("--format", "fmt", type=click.Choice(["word2vec", "csv"]), required=True)
@click.option("--binary", is_flag=True, help="word2vec: binary instead of text.")
@click.argument("path", type=click.Path(dir_okay=False, path_type=Path))
@click.pass_context
def export_cmd(ctx: click.Context, ref: str, fmt: str, binary: bool, path: Path) -> None:
    """Write one version as a word2vec file (gensim) or a CSV (entity, kind, v0..v{dim-1})."""
    table = _load(ref, _store(ctx)[0])
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "word2vec":
        from models.store.formats import write_word2vec

        try:
            record = write_word2vec(table, path, binary=binary)
        except _errors() as exc:
            _fail(exc)
        _note(f"each row's kind and the table's metadata are in {record}: keep it beside {path.name}, "
              f"and `embeddings import --format word2vec {path} --name {table.model}` gives "
              f"{table.model}@{table.version} back")
    else:
        import pandas as pd

        df = pd.DataFrame(table.vectors, columns=[f"v{i}" for i in range(table.dim)])
        df.insert(0, "kind", table.kinds)
        df.insert(0, "entity", table.entities)
        df.to_csv(path, index=False, float_format="%.8g")
    click.echo(f"wrote {_label(ref, table)} ({len(table)} x {table.dim}) to {path}")


@embeddings.command("import")
@click.option("--format", "fmt", type=click.Choice(["spatialembeddings-graph", "spatialembeddings-robocse",
                                                    "word2vec", "fasttext", "store-parquet"]), required=True)
@click.argument("path", type=click.Path(exists=True, path_type=Path))
@click.option("--name", required=True, help="Model name in the store (e.g. reference-graph, word2vec).")
@click.option("--names", "names_from", default=None, metavar="thor|FILE",
              help="word2vec/fasttext: store vectors of these names only (CamelCase split, averaged): "
                   "'thor' = the AI2-THOR object and room types, or a file with one name a line.")
@click.pass_context
def import_cmd(ctx: click.Context, fmt: str, path: Path, name: str, names_from: str | None) -> None:
    """Add a vector file to the store as a version of NAME (nothing new if identical content
    is there) and make it NAME's `current` version.

    In a project it goes to the project's store, which the pipeline reads: the next
    `pipeline run all` reruns export (its output, the store, changed; it checks the
    store and adds nothing), then nav_eval, which scores the import, and report.
    """
    from models.store.formats import import_vectors
    from models.store.index import validate_model_name

    root, project = _store(ctx)
    try:
        validate_model_name(name)
    except _errors() as exc:
        _fail(exc)
    names = None
    given = None
    if names_from is not None:
        if fmt not in ("word2vec", "fasttext"):
            _fail("--names applies to word2vec and fasttext imports only")
        if names_from == "thor":
            from kg.vocabulary import ROOM_TYPES, thor_types

            names, given = list(thor_types()) + list(ROOM_TYPES), "thor"
        else:
            p = Path(names_from)
            if not p.is_file():
                _fail(f"--names: {p} is not a file")
            from models.store.formats import read_text_lines

            try:
                names = [ln.strip() for ln in read_text_lines(p) if ln.strip()]
            except _errors() as exc:
                _fail(exc)
            given = str(p.resolve())
    origin = {"by": "import", "format": fmt, "path": str(path.resolve()), "names": given}
    with _writing(ctx, project):
        try:
            sv = import_vectors(fmt, path, name, root=root, names=names, origin=origin)
        except _errors() as exc:
            _fail(exc)
    e = sv.entry
    state = ("restored (its stored copy was damaged)" if sv.repaired else "new version" if sv.created_new
             else "already stored (identical content)")
    click.echo(f"{e.ref}: {e.rows} x {e.dim}, {state}; now {e.model}@current")
    if project is None:
        _note(f"stored in {root}, which is no project's store: the pipeline does not read it")
    else:
        click.echo(f"stored in {root}; `pipeline run all` scores it (nav_eval)")


@embeddings.command("fsck")
@click.option("--repair", is_flag=True, help="Fix what the store can fix by itself: rebuild index.json from "
                                            "the version folders, remove leftovers, record adoptable folders.")
@click.pass_context
def fsck_cmd(ctx: click.Context, repair: bool) -> None:
    """Check the store: every table decoded and its content hashed against the version id
    it is stored under, its record, the index against the version folders; list damage,
    orphans and leftovers with how to fix each.

    Exit status 0 when the store is whole (after --repair: when nothing is left to fix),
    1 when problems are listed.
    """
    from models.store.integrity import repair_store, scan_store

    root, project = _store(ctx)
    if not root.is_dir():
        _fail(f"no embedding store at {root}")
    try:
        if repair:
            with _writing(ctx, project):
                scan = repair_store(root, current=_exported(project), forget_lost=True)
        else:
            scan = scan_store(root)
    except _errors() as exc:
        _fail(exc)
    for line in scan.repaired:
        click.echo(f"repaired {line}")
    for finding in scan.findings:
        click.echo(finding.line())
    versions = sum(len(es) for es in scan.index.models.values())
    state = "whole" if scan.clean else f"{len(scan.findings)} problem(s)"
    click.echo(f"# store {root}: {versions} version(s) of {len(scan.index.models)} model(s); {state}")
    scorers_clean = _fsck_scorers(root.parent / "scorers", repair)
    if not scan.clean or not scorers_clean:
        sys.exit(EXIT_PROBLEMS)


def _fsck_scorers(folder: Path, repair: bool) -> bool:
    """The scorer store beside the embedding store (models.store.scorers), when there is one."""
    from models.store.scorers import repair_scorers, scan_scorers

    if not folder.is_dir():
        return True
    scan = repair_scorers(folder) if repair else scan_scorers(folder)
    for line in scan.repaired:
        click.echo(f"repaired scorers: {line}")
    for finding in scan.findings:
        click.echo(f"scorers: {finding}")
    click.echo(f"# scorers {folder}: {scan.versions} version(s); "
               f"{'whole' if scan.clean else f'{len(scan.findings)} problem(s)'}")
    return scan.clean


def _exported(project: Path | None) -> dict[str, str]:
    """model -> version the project's export manifest names (the `current` pins, should the index lose them)."""
    if project is None:
        return {}
    try:
        manifest = json.loads((project / "artifacts" / "export_manifest.json").read_text(encoding="utf-8"))
        return {str(v["model"]): str(v["version"]) for v in manifest.get("versions", [])}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return {}
