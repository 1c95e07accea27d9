"""One scene's objects as the contextual features read them: types, positions,
heights, box sizes and parent receptacles, from the rows of objects.parquet.

Objects are those of the scorer's types, sorted by object_id (the navigation
environment's order); ``parent[j]`` is the index of the first of ``j``'s parent
receptacles kept here (-1: none), ``on_floor[j]`` whether one of its parents is the
scene's floor (the agent sees what an object stands on when it sees the object).
Heights are metres above y = 0, the top of iTHOR's floors.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from kg.errors import InputError
from kg.vocabulary import FLOOR_TYPE

#: the columns of objects.parquet a layout reads (besides ``scene``)
LAYOUT_COLUMNS = ("object_id", "object_type", "pos_x", "pos_z", "aabb_cy", "aabb_sx", "aabb_sy", "aabb_sz",
                  "parent_ids")


@dataclass(frozen=True, eq=False)
class SceneLayout:
    scene: str
    room_type: str
    split: str
    ids: tuple[str, ...]
    types: tuple[str, ...]
    xz: np.ndarray  # (M, 2)
    bottom: np.ndarray  # (M,)
    top: np.ndarray  # (M,)
    size: np.ndarray  # (M, 3)
    parent: np.ndarray  # (M,) int64, -1 none
    on_floor: np.ndarray  # (M,) bool

    def aligned(self, ids: Sequence[str]) -> SceneLayout:
        """The layout's rows in the order of ``ids`` (an environment's objects), parents re-indexed."""
        pos = {o: k for k, o in enumerate(self.ids)}
        missing = [o for o in ids if o not in pos]
        if missing:
            raise InputError(f"data/scenes/objects.parquet, scene {self.scene}: no row of object(s) {missing[:5]}")
        take = np.asarray([pos[o] for o in ids], dtype=np.int64)
        new = np.full(len(self.ids), -1, dtype=np.int64)
        new[take] = np.arange(len(take))
        par = self.parent[take]
        return SceneLayout(self.scene, self.room_type, self.split, tuple(ids), tuple(self.types[k] for k in take),
                           self.xz[take], self.bottom[take], self.top[take], self.size[take],
                           np.where(par >= 0, new[np.maximum(par, 0)], -1), self.on_floor[take])


def scene_layout(scene: str, room_type: str, split: str, rows: Mapping[str, Sequence], keep: Iterable[str],
                 ) -> SceneLayout:
    """The layout of one scene from its rows of objects.parquet (columns :data:`LAYOUT_COLUMNS`)."""
    wanted = frozenset(keep)
    ids_all = [str(o) for o in rows["object_id"]]
    types_all = [str(t) for t in rows["object_type"]]
    type_of = dict(zip(ids_all, types_all))
    order = sorted((o, k) for k, (o, t) in enumerate(zip(ids_all, types_all)) if t in wanted)
    take = [k for _, k in order]
    ids = tuple(o for o, _ in order)
    index = {o: j for j, o in enumerate(ids)}

    def col(name: str) -> np.ndarray:
        try:
            return np.asarray(rows[name], dtype=np.float64)[take] if take else np.zeros(0)
        except (TypeError, ValueError):
            raise InputError(f"data/scenes/objects.parquet, scene {scene}: column {name} is not numeric") from None

    cy, sx, sy, sz = col("aabb_cy"), col("aabb_sx"), col("aabb_sy"), col("aabb_sz")
    parents = [list(rows["parent_ids"][k] or ()) for k in take]
    parent = np.asarray([next((index[p] for p in ps if p in index and index[p] != j), -1)
                         for j, ps in enumerate(parents)], dtype=np.int64)
    on_floor = np.asarray([any(type_of.get(p) == FLOOR_TYPE for p in ps) for ps in parents], dtype=bool)
    xz = np.column_stack([col("pos_x"), col("pos_z")]).reshape(-1, 2)
    return SceneLayout(scene, room_type, split, ids, tuple(types_all[k] for k in take), xz, cy - sy / 2,
                       cy + sy / 2, np.column_stack([sx, sy, sz]).reshape(-1, 3), parent, on_floor)


def scene_layouts(meta: Sequence[tuple[str, str, str]], objects: Mapping[str, Sequence], keep: Iterable[str],
                  ) -> dict[str, SceneLayout]:
    """The layouts of the scenes ``meta`` ((scene, room_type, split)) from the columns of
    objects.parquet (``scene`` and :data:`LAYOUT_COLUMNS`); a scene without rows has none."""
    wanted = frozenset(keep)
    scene_col = [str(s) for s in objects["scene"]]
    rows_of: dict[str, list[int]] = {}
    for k, s in enumerate(scene_col):
        rows_of.setdefault(s, []).append(k)
    out = {}
    for scene, room, split in meta:
        rows = rows_of.get(scene)
        if not rows:
            continue
        part = {c: [objects[c][k] for k in rows] for c in LAYOUT_COLUMNS}
        out[scene] = scene_layout(scene, room, split, part, wanted)
    return out
