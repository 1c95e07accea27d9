"""The navigation environment of one scene: reachable-cell grids + cached sight.

Built from the acquire tables (reachable cells, objects) and the visibility table
(per cell, view and object: visible-bbox area fraction and visible pixels). A 360°
scan from a cell is the union over its views; nothing is rendered here: every
query is a lookup in arrays precomputed per scene.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np
import pyarrow as pa

from kg.errors import InputError
from nav_eval.choices import ACCOUNTINGS
from nav_eval.core.grid import Grid, build_grid, tie_argmin

if TYPE_CHECKING:
    import pandas as pd


@dataclass(frozen=True)
class SceneObjects:
    """The scene's objects of the query types (rows sorted by object_id)."""

    ids: tuple[str, ...]
    types: tuple[str, ...]
    xz: np.ndarray  # (M, 2) float64 object positions (x, z)


@dataclass
class SceneEnv:
    """Everything a policy may look up in one scene."""

    scene: str
    room_type: str
    split: str
    cells: np.ndarray  # (N, 2) cell centres
    objects: SceneObjects
    #: (N, M) float32: max over views of the visible-bbox area fraction.
    area: np.ndarray
    #: (N, M) bool: at least one visible pixel in some view.
    seen_px: np.ndarray
    visible_area_threshold: float
    #: the spacing of the scene's reachable lattice (metres): scenes.parquet's grid_size
    cell_size: float
    grids: dict[str, Grid] = field(default_factory=dict)
    #: per cell: object indices visible above the threshold, ascending.
    visible: tuple[tuple[int, ...], ...] = ()
    _nearest: dict[tuple[str, int], np.ndarray] = field(default_factory=dict)
    _subgoal_cells: dict[tuple[str, int], list[int]] = field(default_factory=dict)
    _types: dict[str, np.ndarray] = field(default_factory=dict)
    _type_sets: dict[str, frozenset[int]] = field(default_factory=dict)
    _success: dict[tuple[str, float], np.ndarray] = field(default_factory=dict)
    _success_flags: dict[tuple[str, float], list[bool]] = field(default_factory=dict)
    _within: dict[tuple[int, float], list[bool]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.grids:
            try:
                self.grids = {acc: build_grid(self.cells, acc, self.cell_size) for acc in ACCOUNTINGS}
            except InputError as e:
                raise InputError(f"data/scenes/reachable.parquet, scene {self.scene}: {e}") from e
        above = self.area > self.visible_area_threshold
        self.visible = tuple(tuple(int(j) for j in np.nonzero(row)[0]) for row in above)
        # Global nearest reachable cell of each object (equal distances -> lowest cell index).
        d2 = ((self.objects.xz[:, None, :] - self.cells[None, :, :]) ** 2).sum(-1)
        self.obj_dist2 = d2  # (M, N) squared horizontal distance object -> cell
        self.obj_cell = tie_argmin(d2, axis=1).astype(np.int64) if d2.size else np.zeros(0, np.int64)

    @property
    def n_cells(self) -> int:
        return int(self.cells.shape[0])

    def type_indices(self, object_type: str) -> np.ndarray:
        got = self._types.get(object_type)
        if got is None:
            got = np.asarray([i for i, t in enumerate(self.objects.types) if t == object_type], dtype=np.int64)
            self._types[object_type] = got
        return got

    def type_set(self, object_type: str) -> frozenset[int]:
        """:meth:`type_indices` as a set (the policy loop's membership test)."""
        got = self._type_sets.get(object_type)
        if got is None:
            got = self._type_sets[object_type] = frozenset(self.type_indices(object_type).tolist())
        return got

    def nearest_cell_in_component(self, accounting: str, comp: int) -> np.ndarray:
        """(M,) nearest cell of every object among the cells of component ``comp``."""
        key = (accounting, comp)
        got = self._nearest.get(key)
        if got is None:
            mask = self.grids[accounting].component == comp
            got = tie_argmin(np.where(mask[None, :], self.obj_dist2, np.inf), axis=1).astype(np.int64)
            self._nearest[key] = got
        return got

    def subgoal_cells(self, accounting: str, comp: int) -> list[int]:
        """Per object, the cell a plan to it ends at from component ``comp``: its
        nearest cell there (:meth:`nearest_cell_in_component` as a plain list)."""
        key = (accounting, comp)
        got = self._subgoal_cells.get(key)
        if got is None:
            got = self._subgoal_cells[key] = self.nearest_cell_in_component(accounting, comp).tolist()
        return got

    def success_cells(self, object_type: str, distance: float) -> np.ndarray:
        """objectnav: cells within ``distance`` (x, z) of an instance of the type that
        has at least one visible pixel from that cell. Boolean (N,)."""
        key = (object_type, float(distance))
        got = self._success.get(key)
        if got is None:
            idx = self.type_indices(object_type)
            if len(idx) == 0:
                got = np.zeros(self.n_cells, dtype=bool)
            else:
                close = self.obj_dist2[idx] <= distance * distance + 1e-12  # (k, N)
                got = (close & self.seen_px[:, idx].T).any(axis=0)
            got.setflags(write=False)
            self._success[key] = got
        return got

    def success_flags(self, object_type: str, distance: float) -> list[bool]:
        """:meth:`success_cells` as a plain list (cached)."""
        key = (object_type, float(distance))
        got = self._success_flags.get(key)
        if got is None:
            got = self._success_flags[key] = self.success_cells(object_type, distance).tolist()
        return got

    def cells_within(self, obj: int, sq_distance: float) -> list[bool]:
        """Per cell: whether its squared (x, z) distance to object ``obj`` is at most
        ``sq_distance`` (a plain list, cached)."""
        key = (obj, float(sq_distance))
        got = self._within.get(key)
        if got is None:
            got = self._within[key] = (self.obj_dist2[obj] <= sq_distance).tolist()
        return got


def build_scene_env(
    scene: str,
    room_type: str,
    split: str,
    cells: np.ndarray,
    object_ids: list[str],
    object_types: list[str],
    object_xz: np.ndarray,
    vis_cell: np.ndarray,
    vis_object_id: list[str] | np.ndarray,
    vis_area: np.ndarray,
    vis_pixels: np.ndarray,
    query_types: Iterable[str],
    visible_area_threshold: float,
    cell_size: float,
) -> SceneEnv:
    """Assemble a scene's environment from plain arrays (rows of the tables)."""
    wanted = frozenset(query_types)
    order = sorted((oid, typ, k) for k, (oid, typ) in enumerate(zip(object_ids, object_types)) if typ in wanted)
    ids = tuple(o for o, _, _ in order)
    types = tuple(t for _, t, _ in order)
    xz = np.asarray(object_xz, dtype=np.float64).reshape(-1, 2)[[k for _, _, k in order]].reshape(-1, 2)
    col = {oid: j for j, oid in enumerate(ids)}
    n, m = len(cells), len(ids)
    area = np.zeros((n, m), dtype=np.float32)
    seen = np.zeros((n, m), dtype=bool)
    vis_cell = np.asarray(vis_cell, dtype=np.int64)
    js = np.asarray([col.get(str(o), -1) for o in vis_object_id], dtype=np.int64)
    ok = (js >= 0) & (vis_cell >= 0) & (vis_cell < n)
    if ok.any():
        np.maximum.at(area, (vis_cell[ok], js[ok]), np.asarray(vis_area, dtype=np.float32)[ok])
        px = np.asarray(vis_pixels)[ok] > 0
        seen[vis_cell[ok][px], js[ok][px]] = True
    return SceneEnv(
        scene=scene,
        room_type=room_type,
        split=split,
        cells=np.asarray(cells, dtype=np.float64).reshape(-1, 2),
        objects=SceneObjects(ids=ids, types=types, xz=xz),
        area=area,
        seen_px=seen,
        visible_area_threshold=float(visible_area_threshold),
        cell_size=cell_size,
    )


def build_scene_envs(
    scenes: pd.DataFrame,
    objects: pd.DataFrame,
    reachable: pd.DataFrame,
    visibility: pd.DataFrame,
    query_types: Iterable[str],
    visible_area_threshold: float,
    scene_names: list[str] | None = None,
) -> list[SceneEnv]:
    """Environments of the given scenes (default: every scene, table order) from the
    rows of scenes, objects, reachable and visibility.parquet (docs/CONTRACTS.md, as
    pandas frames; each scene's grid size from scenes'); a scene without objects or reachable cells is left out. The
    frames go through :func:`nav_tables`, the stage's path, so both build the same
    environments."""
    def arrow(frame: pd.DataFrame, columns: Iterable[str]) -> pa.Table:
        return pa.Table.from_pandas(frame[["scene", *columns]], preserve_index=False)

    tables = nav_tables(arrow(scenes, NAV_SCENE_COLUMNS), arrow(objects, NAV_OBJECT_COLUMNS),
                        arrow(reachable, NAV_CELL_COLUMNS), arrow(visibility, NAV_SIGHT_COLUMNS), query_types,
                        visible_area_threshold, scene_names=scene_names)
    return [tables.env(name) for name, _, _ in tables.scenes]


class SceneSource(Protocol):
    """Where the per-scene evaluation gets its environments: the scenes in order
    (``(scene, room_type, split)``), the types their objects may have, and each
    scene's :class:`SceneEnv`."""

    @property
    def scenes(self) -> tuple[tuple[str, str, str], ...]: ...

    @property
    def object_types(self) -> frozenset[str]: ...

    def env(self, name: str) -> SceneEnv: ...

    @property
    def cell_size(self) -> float:
        """The grid size every scene shares (metres): the unit of lengths counted in cells."""
        ...


def shared_cell_size(sizes: Mapping[str, float]) -> float:
    """The one grid size of the scenes ``sizes`` (scene -> grid size); scenes of
    several grid sizes raise :class:`kg.errors.InputError` naming them (the length
    buckets count cells of one size)."""
    values = sorted(set(sizes.values()))
    if len(values) > 1:
        first = {v: next(n for n, s in sizes.items() if s == v) for v in values}
        raise InputError("data/scenes/scenes.parquet: the evaluated scenes have several grid sizes ("
                         + ", ".join(f"{v:g} m: {n}" for v, n in first.items())
                         + "); evaluate scenes of one grid size together (nav.split, data.scenes)")
    if not values:
        raise InputError("nav_eval: no scene to evaluate, so no grid size")
    return values[0]


@dataclass(frozen=True)
class BuiltEnvs:
    """Environments already built (a library caller's list), as a :class:`SceneSource`."""

    envs: tuple[SceneEnv, ...]

    @property
    def scenes(self) -> tuple[tuple[str, str, str], ...]:
        return tuple((e.scene, e.room_type, e.split) for e in self.envs)

    @property
    def object_types(self) -> frozenset[str]:
        return frozenset(t for e in self.envs for t in e.objects.types)

    def env(self, name: str) -> SceneEnv:
        for e in self.envs:
            if e.scene == name:
                return e
        raise KeyError(f"no environment of scene {name!r}")

    @property
    def cell_size(self) -> float:
        return shared_cell_size({e.scene: e.cell_size for e in self.envs})


#: The columns of each table a :class:`NavTables` holds (besides ``scene``).
NAV_SCENE_COLUMNS = ("room_type", "split", "grid_size")
NAV_OBJECT_COLUMNS = ("object_id", "object_type", "pos_x", "pos_z")
NAV_CELL_COLUMNS = ("x", "z")
NAV_SIGHT_COLUMNS = ("cell", "object_id", "area_fraction", "visible_pixels")


@dataclass(frozen=True)
class NavTables:
    """The scenes to evaluate as the per-scene work reads them: their rows of
    objects.parquet, reachable.parquet and the visibility table as Arrow tables, each
    scene's rows together and in input order, and where each scene's rows are. Built
    once (:func:`nav_tables`) and shared by every scene's work: an executor on many
    machines ships it once per machine (its Arrow buffers are read in place), and
    :meth:`env` builds a scene's :class:`SceneEnv` exactly as :func:`build_scene_envs`
    does."""

    scenes: tuple[tuple[str, str, str], ...]
    objects: pa.Table
    cells: pa.Table
    sight: pa.Table
    #: scene -> (first row, rows) in objects, cells and sight
    spans: Mapping[str, tuple[int, int, int, int, int, int]]
    query_types: frozenset[str]
    visible_area_threshold: float
    #: scene -> the grid size of its cells (metres), scenes.parquet's
    grid_sizes: Mapping[str, float]

    @property
    def object_types(self) -> frozenset[str]:
        """An environment keeps the objects of the query types only."""
        return self.query_types

    @property
    def cell_size(self) -> float:
        return shared_cell_size(self.grid_sizes)

    def env(self, name: str) -> SceneEnv:
        o0, on, c0, cn, v0, vn = self.spans[name]
        room_type, split = next((r, s) for n, r, s in self.scenes if n == name)
        o = self.objects.slice(o0, on)
        c = self.cells.slice(c0, cn)
        v = self.sight.slice(v0, vn)
        return build_scene_env(
            scene=name, room_type=room_type, split=split,
            cells=np.column_stack([_floats(c, "x"), _floats(c, "z")]).reshape(-1, 2),
            object_ids=[str(x) for x in o.column("object_id").to_pylist()],
            object_types=[str(x) for x in o.column("object_type").to_pylist()],
            object_xz=np.column_stack([_floats(o, "pos_x"), _floats(o, "pos_z")]).reshape(-1, 2),
            vis_cell=v.column("cell").to_numpy(),
            vis_object_id=[str(x) for x in v.column("object_id").to_pylist()],
            vis_area=v.column("area_fraction").to_numpy(),
            vis_pixels=v.column("visible_pixels").to_numpy(),
            query_types=self.query_types,
            visible_area_threshold=self.visible_area_threshold,
            cell_size=self.grid_sizes[name],
        )


def _floats(table: pa.Table, column: str) -> np.ndarray:
    return np.asarray(table.column(column).to_numpy(), dtype=np.float64)


def _grouped(table: pa.Table, names: list[str], columns: Iterable[str]) -> tuple[pa.Table, np.ndarray, np.ndarray]:
    """The rows of the scenes ``names`` (in that order; each scene's rows in input
    order), the given columns; and per name its first row and its number of rows."""
    import pyarrow.compute as pc

    code = pc.index_in(table.column("scene"), value_set=pa.array(names, pa.string())).fill_null(-1)
    codes = np.asarray(code.to_numpy(), dtype=np.int64)
    keep = np.flatnonzero(codes >= 0)
    order = keep[np.argsort(codes[keep], kind="stable")]
    counts = np.bincount(codes[keep], minlength=len(names)).astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64) if len(names) else counts
    rows = table.select(list(columns)).take(pa.array(order, pa.int64())).combine_chunks()
    return rows, starts, counts


def nav_tables(
    scenes: pa.Table,
    objects: pa.Table,
    reachable: pa.Table,
    visibility: pa.Table,
    query_types: Iterable[str],
    visible_area_threshold: float,
    scene_names: list[str] | None = None,
) -> NavTables:
    """:class:`NavTables` of the given scenes (default: every scene, table order) from
    the rows of scenes, objects, reachable and visibility.parquet (docs/CONTRACTS.md,
    as Arrow tables); a scene without objects or reachable cells is left out, as
    :func:`build_scene_envs` leaves it out."""
    import pyarrow.compute as pc

    if "grid_size" not in scenes.column_names:
        raise InputError("data/scenes/scenes.parquet: no column grid_size (the spacing of the reachable cells; "
                         "tables of an older acquire: rerun it with pipeline run acquire --force)")
    all_names = [str(n) for n in scenes.column("scene").to_pylist()]
    grid_sizes = dict(zip(all_names, (float(g) for g in scenes.column("grid_size").to_pylist())))
    meta = dict(zip(all_names, zip((str(r) for r in scenes.column("room_type").to_pylist()),
                                   (str(s) for s in scenes.column("split").to_pylist()))))
    names = all_names if scene_names is None else list(scene_names)
    unknown = [n for n in names if n not in meta]
    if unknown:
        raise InputError(f"data/scenes/scenes.parquet: no row of scene(s) {unknown}")
    objs, o_start, o_count = _grouped(objects, names, NAV_OBJECT_COLUMNS)
    cells, c_start, c_count = _grouped(reachable, names, NAV_CELL_COLUMNS)
    sight, v_start, v_count = _grouped(visibility, names, NAV_SIGHT_COLUMNS)
    # A scene has tens of objects and thousands of rows: its ids as a dictionary ship
    # as small integers (the same strings when read).
    ids = sight.schema.get_field_index("object_id")
    sight = sight.set_column(ids, "object_id", pc.dictionary_encode(sight.column(ids))).combine_chunks()
    kept = [i for i in range(len(names)) if o_count[i] > 0 and c_count[i] > 0]
    return NavTables(
        scenes=tuple((names[i], *meta[names[i]]) for i in kept),
        objects=objs, cells=cells, sight=sight,
        spans={names[i]: (int(o_start[i]), int(o_count[i]), int(c_start[i]), int(c_count[i]), int(v_start[i]),
                          int(v_count[i])) for i in kept},
        query_types=frozenset(query_types),
        visible_area_threshold=float(visible_area_threshold),
        grid_sizes={names[i]: grid_sizes[names[i]] for i in kept},
    )
