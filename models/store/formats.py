"""Readers that turn outside vector files into embedding-store tables.

Formats (``pipeline embeddings import --format ...``):

- ``spatialembeddings-graph``: the paper's DeepWalk "graph" vectors,
  ``graph_vectors.tsv`` (one tab-separated row per entity) with the names in
  ``graph_columns.tsv`` (same row order). PATH is the folder or the .tsv file.
- ``spatialembeddings-robocse``: the paper's RoboCSE vectors, ``robocse_vectors.npy``
  with ``entity2id.txt`` (OpenKE: a count line, then ``name<TAB>id``) beside it.
- ``word2vec``: a word2vec file, text or binary (detected), via gensim
  ``KeyedVectors.load_word2vec_format``; each word once. A file that
  ``pipeline embeddings export --format word2vec`` wrote has its record
  ``<file>.store.json`` beside it (:func:`write_word2vec`): the import takes each
  row's ``kind`` from it and, while the vectors file is byte for byte as exported,
  the table's metadata too, so that importing it under the model's name gives the
  very version that was exported (without the record every row is of kind ``word``).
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
as ``Apple`` through the AI2-THOR type list). Text files are UTF-8: a byte that is
not is an error naming the file and line. word2vec / fastText vocabularies
are imported whole, or, with ``names=[...]``, as vectors of those names
(CamelCase split and averaged, like the language baselines).
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kg.errors import InputError
from kg.files import content_hash, write_json
from kg.vocabulary import SUFFIX_KINDS
from models.store.index import validate_model_name
from models.store.names import kind_of, split_suffix
from models.store.table import ROBOCSE_ALIAS, EmbeddingTable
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
    #: the code that made the vectors (None for vectors from outside the project)
    code_hash: str | None = None
    #: the table's `source`; None: ``import:<format>``
    source: str | None = None


def _robocse_kinds(entities: Sequence[str]) -> list[str]:
    kinds = []
    for e in entities:
        _, suffix = split_suffix(e)
        kinds.append(SUFFIX_KINDS.get(suffix, "other") if suffix else "other")
    return kinds


def read_text_lines(path: Path) -> list[str]:
    """The lines of a UTF-8 text file; a byte that is not UTF-8 is an ImportFormatError
    naming the file, the line and the byte (not a bare UnicodeDecodeError)."""
    data = path.read_bytes()
    try:
        return data.decode("utf-8").splitlines()
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        column = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        raise ImportFormatError(f"{path}:{line}: not UTF-8 text (byte 0x{data[exc.start]:02x} at column {column})"
                                ) from None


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
    names = [line.strip() for line in read_text_lines(col_path) if line.strip()]
    rows = []
    for n, line in enumerate(read_text_lines(vec_path), 1):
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
    numbered = [(n, ln) for n, ln in enumerate(read_text_lines(path), 1) if ln.strip()]
    if not numbered:
        raise ImportFormatError(f"{path}: empty")
    try:
        count = int(numbered[0][1].strip())
    except ValueError:
        raise ImportFormatError(f"{path}:{numbered[0][0]}: the first line must be the entity count") from None
    by_id: dict[int, str] = {}
    for n, line in numbered[1:]:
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


#: The record `pipeline embeddings export --format word2vec` writes beside the vectors file
#: (``<file>.store.json``): what the word2vec format cannot hold (each row's kind, the
#: table's metadata), so that importing the file gives the table back.
RECORD_SUFFIX = ".store.json"
RECORD_FORMAT = "spatial-embeddings-word2vec-record/1"
#: The table metadata a record carries (all of it that enters the version id but the model name).
_RECORD_META = ("params", "input_hash", "code_hash", "metrics", "alias", "source")


def record_path(vectors_path: Path) -> Path:
    return vectors_path.with_name(vectors_path.name + RECORD_SUFFIX)


@dataclass(frozen=True)
class ExportRecord:
    """What a word2vec export wrote beside its vectors file."""

    path: Path
    model: str
    version: str
    #: SHA-256 of the vectors file as exported: the metadata is restored only for that very file.
    file_sha256: str
    entities: list[str]
    kinds: list[str]
    meta: dict[str, Any]

    @classmethod
    def beside(cls, vectors_path: Path) -> ExportRecord | None:
        """The record beside ``vectors_path``, None when there is none."""
        path = record_path(vectors_path)
        if not path.is_file():
            return None
        try:
            data = json.loads("\n".join(read_text_lines(path)))
            if not isinstance(data, dict) or data.get("format") != RECORD_FORMAT:
                raise ValueError(f"format is not {RECORD_FORMAT!r}")
            entities, kinds, meta = data["entities"], data["kinds"], data["meta"]
            if not (isinstance(entities, list) and isinstance(kinds, list) and len(entities) == len(kinds)
                    and all(isinstance(x, str) for x in entities + kinds)):
                raise ValueError("'entities' and 'kinds' must be lists of strings of one length")
            if not isinstance(meta, dict) or sorted(meta) != sorted(_RECORD_META):
                raise ValueError(f"'meta' must hold exactly {', '.join(_RECORD_META)}")
            return cls(path, str(data["model"]), str(data["version"]), str(data["file_sha256"]), entities, kinds,
                       meta)
        except (ValueError, KeyError, TypeError) as exc:
            raise ImportFormatError(f"{path}: not a word2vec export record ({exc}); remove it to import "
                                    f"{vectors_path.name} as plain word2vec (every row of kind 'word')") from None

    def restore(self, vectors_path: Path, entities: list[str], vectors: np.ndarray,
                params: dict[str, Any]) -> ImportedVectors:
        """The rows of ``vectors_path`` with their kinds, and, if the file is as exported,
        the table's metadata (then imported under its model name it is the same version)."""
        if entities != self.entities:
            raise ImportFormatError(
                f"{self.path}: lists other words than {vectors_path} (edited since the export?); remove the "
                f"record to import {vectors_path.name} as plain word2vec (every row of kind 'word')")
        if hashlib.sha256(vectors_path.read_bytes()).hexdigest() == self.file_sha256:
            m = self.meta
            return ImportedVectors(entities, list(self.kinds), vectors, m["alias"], m["input_hash"],
                                   params=m["params"], metrics=m["metrics"], code_hash=m["code_hash"],
                                   source=m["source"])
        # Vectors changed since the export: the kinds still hold, the rest is a new table's.
        return ImportedVectors(entities, list(self.kinds), vectors, None, content_hash(vectors_path, self.path),
                               params={**params, "kinds": self.path.name}, metrics={"vocabulary": len(entities)})


def write_word2vec(table: EmbeddingTable, path: Path, binary: bool = False) -> Path:
    """Write ``table`` as a word2vec file (rows in table order) and its record beside it
    (:data:`RECORD_SUFFIX`); returns the record's path."""
    from gensim.models import KeyedVectors

    bad = [e for e in table.entities if not e or any(c.isspace() for c in e)]
    if bad:
        raise ImportFormatError(f"word2vec names cannot be empty or hold white space: {bad[:5]}")
    record = record_path(path)
    record.unlink(missing_ok=True)  # never beside a file it does not describe
    kv = KeyedVectors(vector_size=table.dim, count=0, dtype=np.float32)
    # gensim writes rows by descending `count` (and warns when there is none): counts in
    # table order keep the rows in table order.
    kv.add_vectors(list(table.entities), np.array(table.vectors))
    kv.allocate_vecattrs(attrs=["count"], types=[np.int64])
    kv.expandos["count"][:] = np.arange(len(table), 0, -1)
    kv.save_word2vec_format(str(path), binary=binary)
    meta = table.meta.as_dict()
    data = {"format": RECORD_FORMAT, "model": table.model, "version": table.version,
            "file_sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "entities": list(table.entities),
            "kinds": list(table.kinds), "meta": {k: meta[k] for k in _RECORD_META}}
    write_json(data, record, indent=None, sort_keys=True)
    return record


def _from_keyed_vectors(kv: Any, fmt: str, path: Path, names: Sequence[str] | None,
                        extra: dict[str, Any], record: ExportRecord | None = None) -> ImportedVectors:
    from models.store.language import embed_names, keyed_vectors_lookup

    params = {"format": fmt, **extra}
    if names is None:
        entities = list(kv.index_to_key)
        vectors = np.asarray(kv.vectors, dtype=np.float32)
        if record is not None:
            return record.restore(path, entities, vectors, params)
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
    except UnicodeDecodeError as exc:
        if not binary:
            read_text_lines(path)  # names the line
        raise ImportFormatError(f"{path}: not a {'binary' if binary else 'text'} word2vec file ({exc})") from None
    except (ValueError, EOFError, struct.error, KeyError) as exc:
        raise ImportFormatError(f"{path}: not a {'binary' if binary else 'text'} word2vec file ({exc})") from None
    _check_word2vec_words(path, binary, kv)
    record = ExportRecord.beside(path) if names is None else None
    return _from_keyed_vectors(kv, "word2vec", path, names, {"binary": bool(binary)}, record)


def _word2vec_words(path: Path, binary: bool) -> Iterator[tuple[str, bytes]]:
    """(where, word) of each record of a word2vec file in the order gensim reads them:
    ``line N`` of a text file, ``record N`` of a binary one."""
    count, dim, header, _ = _word2vec_header(path)
    with open(path, "rb") as f:
        f.seek(header)
        for n in range(1, count + 1):
            if binary:
                word = bytearray()
                while (ch := f.read(1)) not in (b" ", b""):
                    if ch != b"\n":  # some writers end each vector with a newline
                        word += ch
                f.seek(4 * dim, os.SEEK_CUR)
                yield f"record {n}", bytes(word)
            else:
                line = f.readline()
                if not line:
                    return
                yield f"line {n + 1}", line.split(b" ", 1)[0].strip()


def _check_word2vec_words(path: Path, binary: bool, kv: Any) -> None:
    """Every word once. gensim keeps the first of a repeated word and leaves an empty
    (None) slot for each repeat; such a file is refused naming the word and both places
    (found by a second pass, only when gensim's vocabulary came out short)."""
    if None not in kv.index_to_key and len(kv.key_to_index) == len(kv.index_to_key):
        return
    seen: dict[bytes, str] = {}
    for where, word in _word2vec_words(path, binary):
        first = seen.setdefault(word, where)
        if first != where:
            shown = word.decode("utf-8", errors="backslashreplace")
            raise ImportFormatError(f"{path}: {where}: the word {shown!r} is given twice (first at {first}): "
                                    "each word needs exactly one vector")
    raise ImportFormatError(f"{path}: gensim read {len(kv.key_to_index)} distinct words where the header "
                            f"claims {len(kv.index_to_key)}")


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
        code_hash=imp.code_hash, metrics=imp.metrics, alias=imp.alias, source=imp.source or f"import:{fmt}",
        origin=origin, root=root,
    )
