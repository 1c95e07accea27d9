"""Readers that turn outside vector files into embedding-store tables.

Formats (``pipeline embeddings import --format ...``):

- ``spatialembeddings-graph``: the paper's DeepWalk "graph" vectors,
  ``graph_vectors.tsv`` (one tab-separated row per entity) with the names in
  ``graph_columns.tsv`` (same row order). PATH is the folder or the .tsv file.
- ``spatialembeddings-robocse``: the paper's RoboCSE vectors, ``robocse_vectors.npy``
  with ``entity2id.txt`` (OpenKE: a count line, then ``name<TAB>id``) beside it.
- ``word2vec``: a word2vec file, text or binary (detected), via gensim
  ``KeyedVectors.load_word2vec_format``.
- ``fasttext``: a Facebook fastText ``.bin`` model, via gensim ``load_facebook_vectors``.
- ``store-parquet``: a table of an embedding store, this project's or another's
  (``<model>/<version>/embeddings.parquet``; PATH is the file or its version folder):
  entities, kinds, vectors and alias rule exactly as stored, its content checked
  against the version id it carries; where it came from (model, version, source,
  params, hashes, metrics) is kept in the new version's params under ``from``. This
  is how a model trained in one project is scored in another (benchmarks/transfer.py).

The two spatialembeddings formats name entities RoboCSE-style (``apple.o``,
``bed.l``, ``kitchen.r``): they are imported with the RoboCSE alias rule
(``Bed`` scores as the max over ``bed.o`` and ``bed.l``; ``apple.o`` resolves
as ``Apple`` through the AI2-THOR type list). word2vec / fastText vocabularies
are imported whole, or, with ``names=[...]``, as vectors of those names
(CamelCase split and averaged, like the language baselines).
"""
from __future__ import annotations

import os
import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kg.errors import InputError
from kg.files import content_hash
from kg.vocabulary import SUFFIX_KINDS
from models.store.index import validate_model_name
from models.store.names import kind_of, split_suffix
from models.store.table import ROBOCSE_ALIAS
from models.store.versions import StoredVersion, write_version

_FASTTEXT_MAGIC = 793712314  # first int32 of a fastText .bin
#: magic, version; dim ws epoch min_count neg word_ngrams loss model bucket minn maxn lr_update_rate t;
#: vocabulary size, words, labels, tokens, pruned index size (as fastText's args and dictionary write them).
_FASTTEXT_HEADER = struct.Struct("<2i12id3i2q")
FORMATS = ("spatialembeddings-graph", "spatialembeddings-robocse", "word2vec", "fasttext", "store-parquet")


class ImportFormatError(InputError):
    """The file does not match the format it was imported as."""


@dataclass(frozen=True)
class ImportedVectors:
    entities: list[str]
    kinds: list[str]
    vectors: np.ndarray
    alias: dict[str, Any] | None
    #: hash of the files read
    input_hash: str
    params: dict[str, Any] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)


def _robocse_kinds(entities: Sequence[str]) -> list[str]:
    kinds = []
    for e in entities:
        _, suffix = split_suffix(e)
        kinds.append(SUFFIX_KINDS.get(suffix, "other") if suffix else "other")
    return kinds


def _locate(path: Path, default_name: str) -> Path:
    path = Path(path)
    if path.is_dir():
        path = path / default_name
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    return path


def read_spatialembeddings_graph(path: str | Path) -> ImportedVectors:
    vec_path = _locate(Path(path), "graph_vectors.tsv")
    col_path = vec_path.with_name("graph_columns.tsv")
    if not col_path.is_file():
        raise ImportFormatError(f"{col_path}: the names file graph_columns.tsv must lie beside {vec_path.name}")
    names = [line.strip() for line in col_path.read_text(encoding="utf-8").splitlines() if line.strip()]
    rows = []
    for n, line in enumerate(vec_path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            rows.append([float(x) for x in re.split(r"[\t ,]+", line.strip())])
        except ValueError:
            raise ImportFormatError(f"{vec_path}:{n}: not a row of numbers") from None
    if len({len(r) for r in rows}) > 1:
        raise ImportFormatError(f"{vec_path}: rows have different lengths {sorted({len(r) for r in rows})}")
    if len(rows) != len(names):
        raise ImportFormatError(f"{vec_path}: {len(rows)} vector rows but {len(names)} names in {col_path.name}")
    vectors = np.asarray(rows, dtype=np.float32)
    return ImportedVectors(names, _robocse_kinds(names), vectors, dict(ROBOCSE_ALIAS),
                           content_hash(vec_path, col_path), params={"format": "spatialembeddings-graph"})


def read_openke_entities(path: Path) -> list[str]:
    """OpenKE entity2id.txt (count line, then ``name<sep>id``; tabs, spaces or commas) -> names by id."""
    lines = [ln for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]
    if not lines:
        raise ImportFormatError(f"{path}: empty")
    try:
        count = int(lines[0].strip())
    except ValueError:
        raise ImportFormatError(f"{path}: the first line must be the entity count") from None
    by_id: dict[int, str] = {}
    for n, line in enumerate(lines[1:], 2):
        parts = re.split(r"[\t ,]+", line.strip())
        try:
            name, idx = parts[0], int(parts[-1])
        except (ValueError, IndexError):
            raise ImportFormatError(f"{path}:{n}: expected 'name<TAB>id'") from None
        if idx in by_id:
            raise ImportFormatError(f"{path}:{n}: id {idx} given twice")
        by_id[idx] = name
    if count != len(by_id) or sorted(by_id) != list(range(count)):
        raise ImportFormatError(f"{path}: ids are not 0..{count - 1} ({len(by_id)} rows)")
    return [by_id[i] for i in range(count)]


def _size_claim(path: Path, fmt: str, claim: str, needed: int, exact: bool = False) -> None:
    """Refuse a file whose header claims more data than the file holds (before anything
    is allocated for it), or, with ``exact``, other than it holds."""
    actual = path.stat().st_size
    if needed > actual or (exact and needed != actual):
        least = "" if exact else "at least "
        raise ImportFormatError(
            f"{path}: not a {fmt} file: its header claims {claim}, which takes {least}{needed:,} bytes, "
            f"but the file holds {actual:,} bytes (truncated?)"
        )


def _check_npy_header(path: Path) -> None:
    """The shape and dtype an .npy header claims must be what the file holds."""
    with open(path, "rb") as fh:
        try:
            major, minor = np.lib.format.read_magic(fh)
            read_header = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
            shape, _, dtype = read_header(fh)
        except ValueError as exc:
            raise ImportFormatError(f"{path}: not a numeric .npy array ({exc})") from None
        data_start = fh.tell()
    if dtype.hasobject or dtype.kind not in "fiu":
        raise ImportFormatError(f"{path}: not a numeric .npy array (dtype {dtype})")
    count = 1
    for n in shape:
        count *= int(n)
    dims = " x ".join(f"{int(n):,}" for n in shape) or "a scalar"
    _size_claim(path, "valid .npy", f"a {dims} array of {dtype}", data_start + count * dtype.itemsize, exact=True)


def read_spatialembeddings_robocse(path: str | Path) -> ImportedVectors:
    npy = _locate(Path(path), "robocse_vectors.npy")
    ent_path = npy.with_name("entity2id.txt")
    if not ent_path.is_file():
        raise ImportFormatError(f"{ent_path}: entity2id.txt must lie beside {npy.name}")
    _check_npy_header(npy)
    try:
        vectors = np.load(npy, allow_pickle=False)
    except ValueError as exc:
        raise ImportFormatError(f"{npy}: not a numeric .npy array ({exc})") from None
    if vectors.ndim != 2:
        raise ImportFormatError(f"{npy}: expected a 2-d array, got shape {vectors.shape}")
    names = read_openke_entities(ent_path)
    if vectors.shape[0] != len(names):
        raise ImportFormatError(f"{npy}: {vectors.shape[0]} rows but {len(names)} entities in {ent_path.name}")
    return ImportedVectors(names, _robocse_kinds(names), vectors.astype(np.float32), dict(ROBOCSE_ALIAS),
                           content_hash(npy, ent_path), params={"format": "spatialembeddings-robocse"})


def _word2vec_header(path: Path) -> tuple[int, int, int, bytes]:
    """(count, dim, header length, start of the first record) of a word2vec file."""
    with open(path, "rb") as f:
        header = f.readline(1 << 10)
        try:
            count, dim = (int(x) for x in header.split())
        except ValueError:
            raise ImportFormatError(f"{path}: the first line must be '<count> <dim>' (word2vec format)") from None
        if count < 1 or dim < 1:
            raise ImportFormatError(f"{path}: the header '{count} {dim}' claims no vectors")
        return count, dim, len(header), f.readline(1 << 16)


def _is_binary_word2vec(path: Path) -> bool:
    _, dim, _, line = _word2vec_header(path)
    try:
        parts = line.decode("utf-8").rstrip("\n").rstrip().split(" ")
        [float(x) for x in parts[1:]]
        return len(parts) != dim + 1
    except (UnicodeDecodeError, ValueError):
        return True


def _check_word2vec_size(path: Path, binary: bool) -> None:
    """The vectors a word2vec header claims must fit in the file: a record is a word of
    at least one byte and a separator, then ``dim`` 4-byte floats (binary) or ``dim``
    space-separated numbers of at least one character and a newline (text)."""
    count, dim, header, _ = _word2vec_header(path)
    record = 4 * dim + 2 if binary else 2 * dim + 2
    _size_claim(path, f"{'binary' if binary else 'text'} word2vec", f"{count:,} vectors of {dim:,} dimensions",
                header + count * record)


def _from_keyed_vectors(kv: Any, fmt: str, path: Path, names: Sequence[str] | None,
                        extra: dict[str, Any]) -> ImportedVectors:
    from models.store.language import embed_names, keyed_vectors_lookup

    params = {"format": fmt, **extra}
    if names is None:
        entities = list(kv.index_to_key)
        vectors = np.asarray(kv.vectors, dtype=np.float32)
        kinds = ["word"] * len(entities)
        metrics: dict[str, Any] = {"vocabulary": len(entities)}
    else:
        emb = embed_names(list(names), keyed_vectors_lookup(kv), kv.vector_size, model=fmt)
        entities, vectors = emb.entities, emb.vectors
        kinds = [kind_of(e) for e in entities]
        metrics = emb.coverage()
        params["names"] = "given"
        if not entities:
            raise ImportFormatError(f"{path}: none of the {len(names)} names has a vector")
    return ImportedVectors(entities, kinds, vectors, None, content_hash(path), params=params, metrics=metrics)


def read_word2vec(path: str | Path, names: Sequence[str] | None = None, binary: bool | None = None) -> ImportedVectors:
    from gensim.models import KeyedVectors

    path = _locate(Path(path), "vectors.bin")
    if binary is None:
        binary = _is_binary_word2vec(path)
    _check_word2vec_size(path, binary)
    try:
        kv = KeyedVectors.load_word2vec_format(str(path), binary=binary)
    except (ValueError, EOFError, UnicodeDecodeError, struct.error, KeyError) as exc:
        raise ImportFormatError(f"{path}: not a {'binary' if binary else 'text'} word2vec file ({exc})") from None
    return _from_keyed_vectors(kv, "word2vec", path, names, {"binary": bool(binary)})


def read_fasttext(path: str | Path, names: Sequence[str] | None = None) -> ImportedVectors:
    from gensim.models.fasttext import load_facebook_vectors

    path = _locate(Path(path), "model.bin")
    with open(path, "rb") as f:
        head = f.read(_FASTTEXT_HEADER.size)
    if len(head) < 4 or struct.unpack("<i", head[:4])[0] != _FASTTEXT_MAGIC:
        raise ImportFormatError(f"{path}: not a Facebook fastText .bin model (no fastText magic number)")
    if len(head) < _FASTTEXT_HEADER.size:
        raise ImportFormatError(f"{path}: a fastText header, then nothing (truncated)")
    fields = _FASTTEXT_HEADER.unpack(head)
    dim, bucket, vocab, nwords = fields[2], fields[10], fields[15], fields[16]
    if min(dim, bucket, vocab, nwords) < 0 or dim == 0:
        raise ImportFormatError(f"{path}: fastText header with negative or zero sizes (dim {dim}, bucket {bucket}, "
                                f"words {nwords})")
    # Each word takes at least its terminator, its count and its type; then the
    # (words + buckets) x dim float32 input matrix.
    _size_claim(path, "Facebook fastText .bin model", f"{vocab:,} words and {nwords + bucket:,} vectors of "
                f"{dim:,} dimensions", _FASTTEXT_HEADER.size + vocab * 10 + (nwords + bucket) * dim * 4)
    try:
        kv = load_facebook_vectors(str(path))
    except (ValueError, EOFError, NotImplementedError, AssertionError, struct.error) as exc:
        raise ImportFormatError(f"{path}: not a Facebook fastText .bin model ({exc})") from None
    return _from_keyed_vectors(kv, "fasttext", path, names, {})


def read_store_parquet(path: str | Path) -> ImportedVectors:
    from models.store.errors import CorruptTableError
    from models.store.versions import read_table_file, table_version

    file = _locate(Path(path), "embeddings.parquet")
    try:
        table = read_table_file(file)
    except CorruptTableError as exc:
        raise ImportFormatError(f"not an embedding-store table: {exc}") from None
    actual = table_version(table)
    if actual != table.version:
        raise ImportFormatError(f"{file}: content changed since it was stored as {table.model}@{table.version} "
                                f"(its content is version {actual})")
    meta = table.meta
    source = {"model": meta.model, "version": meta.version, "source": meta.source, "params": meta.params,
              "input_hash": meta.input_hash, "code_hash": meta.code_hash, "metrics": meta.metrics}
    return ImportedVectors(table.entities, table.kinds, np.array(table.vectors), meta.alias, content_hash(file),
                           params={"format": "store-parquet", "from": source})


def read_vectors_file(fmt: str, path: str | Path, names: Sequence[str] | None = None) -> ImportedVectors:
    if fmt == "spatialembeddings-graph":
        return read_spatialembeddings_graph(path)
    if fmt == "spatialembeddings-robocse":
        return read_spatialembeddings_robocse(path)
    if fmt == "word2vec":
        return read_word2vec(path, names)
    if fmt == "fasttext":
        return read_fasttext(path, names)
    if fmt == "store-parquet":
        return read_store_parquet(path)
    raise InputError(f"unknown import format {fmt!r} (known: {', '.join(FORMATS)})")


def import_vectors(fmt: str, path: str | Path, name: str, root: str | os.PathLike[str] | None = None,
                   names: Sequence[str] | None = None, origin: dict[str, Any] | None = None) -> StoredVersion:
    """Read a vector file and add it to the store as model ``name`` (no duplicate if
    already there; a damaged folder of the same content is rewritten), pinned as the
    model's ``current`` version.

    Imported vectors come from outside the project: their ``code_hash`` is null and
    ``input_hash`` is the content hash of the files read (:func:`kg.files.content_hash`).
    ``origin`` is recorded with a new version: what made it, so that a damaged copy can
    be restored (``pipeline embeddings import`` records its format, path and names).
    """
    validate_model_name(name)  # before reading a possibly large file
    imp = read_vectors_file(fmt, path, names)
    return write_version(
        name, imp.entities, imp.kinds, imp.vectors, params=imp.params, input_hash=imp.input_hash,
        code_hash=None, metrics=imp.metrics, alias=imp.alias, source=f"import:{fmt}", origin=origin, root=root,
    )
