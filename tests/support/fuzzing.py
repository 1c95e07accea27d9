"""Property-based fuzzing of `acquire` + `extract` through the real engine.

A :class:`FuzzProject` is a copy of this checkout whose ``data.path`` points at a
folder of scene dumps made from real AI2-THOR 5.0 dumps (each trimmed to its Floor
and a few dozen objects, parent links kept within them, in the three dump forms).
:func:`cases` draws a mutation of those dumps (drop / duplicate / retype fields,
NaN / inf / huge numbers, cycles, self and dangling parent links, unicode, empty
lists, wrong top-level shapes) and of the ``data`` / ``extract`` params;
:meth:`FuzzProject.check` runs ``pipeline run extract`` in-process and returns the
outcome's kind after asserting the contract:

* exit 0 and valid outputs (every scene table readable, every scene valid and
  navigable, relations in their schema, the lock naming both stages); or
* exit 1 (a stage refused its input) or 2 (a param refused before any stage ran),
  with no traceback and a message that names the file or the param key; and the
  outputs and the lock byte-equal to what they were before the run.
"""
from __future__ import annotations

import copy
import hashlib
import json
import math
import shutil
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hypothesis import strategies as st

from tests.support.project import copy_checkout, run_in_process, set_params

#: (source file in ai2thor5_dumps, written as, form, objects kept)
BASE = (
    ("FloorPlan8_physics.json", "FloorPlan8_physics.json", "map", 24),
    ("FloorPlan204_physics.json", "FloorPlan204.json", "list", 20),
    ("FloorPlan22_physics.json", "my_kitchen.json", "metadata", 16),
)
NUMERIC = ("position", "axisAlignedBoundingBox")
FLAGS = ("openable", "isOpen", "pickupable", "receptacle")
WEIRD_VALUES: list[Any] = [None, "", "x", 0, -1, 1e308, 10**400, float("nan"), float("inf"), -float("inf"), [],
                           {}, [1, 2, 3], {"x": 1}, True, "Ünïcødé ☃", "FloorPlan8"]


def _trim(objects: list[dict[str, Any]], keep: int) -> list[dict[str, Any]]:
    """The Floor and the first ``keep`` other objects by id, parent links kept within them."""
    floor = [o for o in objects if o["objectType"] == "Floor"]
    others = sorted((o for o in objects if o["objectType"] != "Floor"), key=lambda o: o["objectId"])[:keep]
    kept = floor + others
    ids = {o["objectId"] for o in kept}
    out = []
    for o in kept:
        o = {k: v for k, v in o.items() if k in (
            "objectId", "objectType", "name", "position", "axisAlignedBoundingBox", "objectOrientedBoundingBox",
            "parentReceptacles", *FLAGS)}
        o["parentReceptacles"] = [p for p in (o.get("parentReceptacles") or []) if p in ids] or None
        out.append(o)
    return out


def base_dumps(source: Path, layout_cells: list[dict[str, float]]) -> dict[str, Any]:
    """file name -> content of the unmutated dumps."""
    out: dict[str, Any] = {}
    for src, name, form, keep in BASE:
        objs = _trim(list(json.loads((source / src).read_text()).values()), keep)
        if form == "map":
            out[name] = {o["objectId"]: o for o in objs}
        elif form == "list":
            out[name] = objs
        else:
            out[name] = {"sceneName": "my_kitchen", "objects": objs, "reachablePositions": layout_cells}
    return out


def _objects(content: Any) -> list[dict[str, Any]]:
    if isinstance(content, list):
        return content
    if "objects" in content:
        return content["objects"]
    return list(content.values())


# --------------------------------------------------------------------------- mutations


@st.composite
def mutation(draw: st.DrawFn, dumps: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """(description, mutated dumps)."""
    dumps = copy.deepcopy(dumps)
    name = draw(st.sampled_from(sorted(dumps)))
    content = dumps[name]
    objs = _objects(content)
    i = draw(st.integers(0, len(objs) - 1))
    o = objs[i]
    kind = draw(st.sampled_from([
        "drop_field", "retype_field", "non_finite", "retype_vector", "duplicate_object", "cycle", "self_parent",
        "dangling_parent", "unicode", "empty_objects", "empty_parents", "cells_scalar", "cells_retype",
        "top_level", "drop_floor", "negative_size", "unchanged",
    ]))
    weird = draw(st.sampled_from(WEIRD_VALUES))
    key = draw(st.sampled_from(sorted(o)))
    if kind == "drop_field":
        del o[key]
    elif kind == "retype_field":
        o[key] = weird
    elif kind in ("non_finite", "retype_vector"):
        vec_key = draw(st.sampled_from(NUMERIC))
        vec = o[vec_key] if vec_key == "position" else o[vec_key]["center" if draw(st.booleans()) else "size"]
        vec[draw(st.sampled_from("xyz"))] = draw(st.sampled_from([float("nan"), float("inf"), -1e9, 1e300]))\
            if kind == "non_finite" else weird
    elif kind == "duplicate_object":
        if isinstance(content, list) or "objects" in content:
            objs.append(copy.deepcopy(o))
        else:  # a map cannot hold a key twice: the twin's key differs from its objectId
            content[o["objectId"] + "|twin"] = copy.deepcopy(o)
    elif kind == "cycle":
        j = draw(st.integers(0, len(objs) - 1))
        a, b = o, objs[j]
        a["parentReceptacles"] = [b["objectId"]]
        b["parentReceptacles"] = [a["objectId"]]
    elif kind == "self_parent":
        o["parentReceptacles"] = [o["objectId"]]
    elif kind == "dangling_parent":
        o["parentReceptacles"] = [draw(st.sampled_from(["Ghost|1|2|3", "", "Ünïcødé|0"]))]
    elif kind == "unicode":
        text = draw(st.text(min_size=1, max_size=12))
        field_name = draw(st.sampled_from(["objectType", "objectId", "sceneName"]))
        if field_name == "sceneName" and isinstance(content, dict) and "objects" in content:
            content["sceneName"] = text
        elif field_name == "objectId" and not (isinstance(content, list) or "objects" in content):
            del content[o["objectId"]]
            o["objectId"] = text
            content[text] = o
        else:
            o[field_name if field_name != "sceneName" else "objectType"] = text
    elif kind == "empty_objects":
        if isinstance(content, list):
            dumps[name] = []
        elif "objects" in content:
            content["objects"] = []
        else:
            dumps[name] = {}
    elif kind == "empty_parents":
        for x in objs:
            x["parentReceptacles"] = []
    elif kind in ("cells_scalar", "cells_retype"):
        value: Any = 5 if kind == "cells_scalar" else draw(st.sampled_from(
            [[], [{"x": 1.0}], [{"x": float("nan"), "z": 0}], "cells", [[0.0, 0.0]], {"x": 0, "z": 0}]))
        if isinstance(content, dict) and "objects" in content:
            content["reachablePositions"] = value
        else:
            dumps[name] = {"objects": objs, "reachablePositions": value}
    elif kind == "top_level":
        dumps[name] = draw(st.sampled_from([5, "text", None, [1, 2], {"objects": None}, {"metadata": 3}]))
    elif kind == "drop_floor":
        kept = [x for x in objs if x.get("objectType") != "Floor"]
        dumps[name] = kept
    elif kind == "negative_size":
        o["axisAlignedBoundingBox"]["size"]["y"] = -0.5
    return f"{name}: {kind} {key if kind in ('drop_field', 'retype_field') else ''}".strip(), dumps


PARAM_VALUES: dict[str, list[str]] = {
    "data.reachable": ["given", "derive", "derive_all", "bogus", "5", "[given]"],
    "data.scenes": ["null", "[FloorPlan8]", "[FloorPlan8, FloorPlan204]", "[]", "FloorPlan8", "[Nowhere]", "[1]"],
    "data.grid_size": ["0.25", "0.5", "0", "-1", "abc", "null", "100"],
    "data.source": ["metadata_dir", "procthor_x", "5"],
    "extract.near_gap": ["0.25", "0", "0.5", "-1", "abc", "null", "1e9", "[0.1]"],
    "extract.keep_floor": ["true", "false", "yes", "0", "abc"],
    "extract.skip_invalid": ["true", "false", "maybe"],
    "extract": ["5", "null"],
    "data.unknown_key": ["1"],
}


@st.composite
def overrides(draw: st.DrawFn) -> list[str]:
    """A few ``-P key=value`` overrides of the data/extract sections (valid or not)."""
    keys = draw(st.lists(st.sampled_from(sorted(PARAM_VALUES)), max_size=2, unique=True))
    out: list[str] = []
    for k in keys:
        out += ["-P", f"{k}={draw(st.sampled_from(PARAM_VALUES[k]))}"]
    return out


@st.composite
def cases(draw: st.DrawFn, dumps: dict[str, Any]) -> tuple[str, dict[str, Any], list[str]]:
    """(description, dumps, overrides): mostly dump mutations, some param ones, some both."""
    mode = draw(st.sampled_from(["dump", "dump", "dump", "params", "both"]))
    desc, mutated = draw(mutation(dumps)) if mode != "params" else ("dumps unchanged", copy.deepcopy(dumps))
    params = draw(overrides()) if mode != "dump" else []
    return f"{desc} | {' '.join(params[1::2]) or 'params unchanged'}", mutated, params


# --------------------------------------------------------------------------- the check


def _hashes(project: Path) -> dict[str, str]:
    out = {}
    for path in sorted((project / "data").rglob("*")) if (project / "data").exists() else []:
        if path.is_file():
            out[str(path.relative_to(project))] = hashlib.sha256(path.read_bytes()).hexdigest()
    lock = project / "pipeline.lock"
    if lock.exists():
        out["pipeline.lock"] = hashlib.sha256(lock.read_bytes()).hexdigest()
    return out


def _write_dump(path: Path, content: Any) -> None:
    # NaN and inf go out as the NaN / Infinity tokens Python's json (and so most
    # AI2-THOR dump scripts) writes and reads
    path.write_text(json.dumps(content), encoding="utf-8")


@dataclass
class FuzzProject:
    root: Path
    dumps: Path
    base: dict[str, Any]
    outcomes: Counter[str] = field(default_factory=Counter)

    @classmethod
    def create(cls, where: Path, shared_data: Path) -> FuzzProject:
        import numpy as np

        from kg.sources.layouts import read_layouts
        from kg.sources.wheels import ALFWORLD

        cells = read_layouts(shared_data / "wheels" / ALFWORLD.filename, [22])[22]
        layout = [{"x": float(x), "y": 0.9, "z": float(z)} for x, z in np.asarray(cells)]
        project = copy_checkout(where / "project")
        dumps = where / "dumps"
        dumps.mkdir()
        set_params(project, data={"source": "metadata_dir", "path": str(dumps),
                                  "wheelhouse": str(shared_data / "wheels"), "cache_dir": str(where / "cache")})
        fp = cls(project, dumps, base_dumps(shared_data / "ai2thor5_dumps", layout))
        assert fp.check("base", fp.base, []) == "ok"
        return fp

    def check(self, desc: str, dumps: dict[str, Any], params: list[str]) -> str:
        """Run one case; assert the contract; the outcome's kind (``ok``, ``refused: <field>``,
        ``params refused``)."""
        for p in self.dumps.iterdir():
            p.unlink()
        for name, content in dumps.items():
            _write_dump(self.dumps / name, content)
        before = _hashes(self.root)
        code, out = run_in_process(self.root, "run", "extract", *params)
        assert "Traceback" not in out, f"{desc}: traceback\n{out}"
        if code == 0:
            self._check_outputs(desc, dumps, params)
            kind = "ok"
        elif code in (1, 2):
            assert _hashes(self.root) == before, f"{desc}: outputs or lock changed by a failed run\n{out}"
            if code == 2:
                assert any(k.split("=")[0] in out for k in params[1::2]), f"{desc}: no param key named\n{out}"
                kind = "params refused (exit 2)"
            else:
                named = [k.split("=")[0] for k in params[1::2] if k.split("=")[0] in out]
                assert str(self.dumps) in out or named, f"{desc}: error names no file or key\n{out}"
                kind = "input refused (exit 1): " + _field_of(out)
        else:
            raise AssertionError(f"{desc}: exit {code}\n{out}")
        self.outcomes[kind] += 1
        return kind

    def _check_outputs(self, desc: str, dumps: dict[str, Any], params: list[str]) -> None:
        import pyarrow.parquet as pq

        from kg.relations.tables import RELATIONS_SCHEMA
        from kg.scenes.tables import load_scenes
        from kg.scenes.validation import validate_navigable, validate_scene

        scenes = load_scenes(self.root / "data" / "scenes")
        assert scenes, desc
        for s in scenes:
            validate_scene(s)
            validate_navigable(s)
            assert all(math.isfinite(v) for o in s.objects for v in (*o.position, *o.aabb_size)), desc
        rel = pq.read_table(self.root / "data" / "relations" / "relations.parquet")
        assert rel.schema.equals(RELATIONS_SCHEMA), desc
        assert set(rel.column("scene").to_pylist()) <= {s.name for s in scenes}, desc
        lock = (self.root / "pipeline.lock").read_text()
        assert "acquire" in lock and "extract" in lock, desc
        assert len(scenes) <= len(dumps), desc


def _field_of(message: str) -> str:
    """The ``field X`` an error names (for the outcome counts), else its first words."""
    import re

    m = re.search(r"field ([\w.() ]+?):", message)
    if m:
        return m.group(1)
    m = re.search(r"params ([\w.]+)", message)
    if m:
        return m.group(1)
    m = re.search(r"\.json(?:\.gz)?: ([^:(\n]{0,40})", message)
    return m.group(1).strip() if m else "other"


def clear(where: Path) -> None:
    shutil.rmtree(where, ignore_errors=True)
