"""Compare the artifacts of two pipeline runs: which files are byte-identical, which
differ only in provenance (the code hash a trained or exported table records, and
the store version ids and checksums derived from it), which really differ.

    python scripts/compare_artifacts.py BEFORE_DIR AFTER_DIR

Each DIR is a project root (or a copy of its data/, artifacts/, reports/ folders).
Exit status 0 when nothing really differs, 1 otherwise.
"""
from __future__ import annotations

import json
import re
import sys
from pathlib import Path

FOLDERS = ("data", "artifacts", "reports")
#: Schema-metadata / JSON keys that record where a result came from, not what it is.
PROVENANCE_KEYS = ("code_hash", "version", "sha256", "created")


def files(root: Path) -> dict[str, Path]:
    out = {}
    for folder in FOLDERS:
        base = root / folder
        if base.is_dir():
            for p in sorted(base.rglob("*")):
                if p.is_file() and "__pycache__" not in p.parts:
                    out[str(p.relative_to(root))] = p
    return out


def store_ids(root: Path) -> dict[str, str]:
    """version id / sha256 -> a placeholder naming the model, from the export manifest."""
    manifest = root / "artifacts" / "export_manifest.json"
    if not manifest.is_file():
        return {}
    ids = {}
    for v in json.loads(manifest.read_text()).get("versions", []):
        ids[v["version"]] = f"<{v['model']}-version>"
        if "sha256" in v:  # the store's first format recorded each file's checksum
            ids[v["sha256"]] = f"<{v['model']}-sha256>"
    return ids


def normalise_text(text: str, ids: dict[str, str]) -> str:
    for old, new in ids.items():
        text = text.replace(old, new)
    return re.sub(r'"(code_hash|created)": "[^"]*"', r'"\1": "<provenance>"', text)


def strip_meta(meta: dict[bytes, bytes] | None, ids: dict[str, str]) -> dict[str, str]:
    out = {}
    for k, v in (meta or {}).items():
        key = k.decode()
        if key in PROVENANCE_KEYS:
            continue
        out[key] = normalise_text(v.decode(errors="replace"), ids)
    return out


def same_parquet(a: Path, b: Path, ids_a: dict[str, str], ids_b: dict[str, str]) -> bool:
    import pyarrow.parquet as pq

    ta, tb = pq.read_table(a), pq.read_table(b)
    if not ta.equals(tb.replace_schema_metadata(ta.schema.metadata)):
        return False
    return strip_meta(ta.schema.metadata, ids_a) == strip_meta(tb.schema.metadata, ids_b)


def logical_path(rel: str, ids: dict[str, str]) -> str:
    for old, new in ids.items():
        rel = rel.replace(old, new)
    return rel


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__.strip())
        return 2
    before, after = Path(argv[0]), Path(argv[1])
    ids_a, ids_b = store_ids(before), store_ids(after)
    fa = {logical_path(k, ids_a): v for k, v in files(before).items()}
    fb = {logical_path(k, ids_b): v for k, v in files(after).items()}
    identical, provenance, differ = [], [], []
    for rel in sorted(set(fa) | set(fb)):
        a, b = fa.get(rel), fb.get(rel)
        if a is None or b is None:
            differ.append(f"{rel} ({'only after' if a is None else 'only before'})")
        elif a.read_bytes() == b.read_bytes():
            identical.append(rel)
        elif rel.endswith(".parquet") and same_parquet(a, b, ids_a, ids_b):
            provenance.append(rel)
        elif rel.endswith((".json", ".md", ".html")) and normalise_text(a.read_text(), ids_a) == normalise_text(
            b.read_text(), ids_b
        ):
            provenance.append(rel)
        else:
            differ.append(rel)
    print(f"{len(identical)} byte-identical, {len(provenance)} identical but for provenance "
          f"(code hash, store version ids/checksums), {len(differ)} different")
    for rel in provenance:
        print(f"  provenance only: {rel}")
    for rel in differ:
        print(f"  DIFFERENT: {rel}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
