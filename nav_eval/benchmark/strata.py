"""Episode strata: how much an episode can tell sub-goal choosers apart.

Every (scene, query type, start cell) gets one stratum per protocol, from the
task's rules alone (no agent involved):

- ``unreachable``: no cell of the start's component lets the protocol succeed.
  ``objectnav``: there is no reachable success cell (a cell within
  ``success_distance`` of an instance seen from it by at least one pixel).
  ``seed``: no instance of the query type is in the start's component, or no
  cell of the component sees an instance above the visible-area threshold and
  none lies within sqrt(``seed_success_sq_distance``) of the target instance.
  Left out of every SR/SPL denominator of the strata tables; counted and listed.
- ``trivial``: the start scan already shows the query type above the threshold,
  or the start is within the protocol's success distance (``seed``: the
  reference code's squared-distance check to the target instance; ``objectnav``:
  the start is a success cell). No sub-goal is ever chosen.
- ``hard``: not trivial, and the shortest length l is at least
  :attr:`StrataConfig.hard_min_nodes` (lengths in A* nodes: ``seed`` protocol,
  ``seed`` accounting) or :attr:`StrataConfig.hard_min_metres` (lengths in
  metres: ``objectnav``, or ``seed`` under the ``metric`` accounting).
- ``medium``: the rest.

:func:`start_strata` computes them for many start cells of one (scene, query) at
once, with the same l as :mod:`nav_eval.core.task` (tests check both agree).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kg.errors import InputError
from kg.params import default_of
from nav_eval.config import NavConfig
from nav_eval.core.env import SceneEnv
from nav_eval.core.task import TaskConfig

_EPS = 1e-9


@dataclass(frozen=True)
class StrataConfig:
    """Thresholds of the ``hard`` stratum (``nav.hard_min_nodes``, ``nav.hard_min_metres``;
    :meth:`NavConfig.strata`, the defaults are NavConfig's)."""

    hard_min_nodes: float = float(default_of(NavConfig, "hard_min_nodes"))
    hard_min_metres: float = float(default_of(NavConfig, "hard_min_metres"))

    def __post_init__(self) -> None:
        for key in ("hard_min_nodes", "hard_min_metres"):
            if not float(getattr(self, key)) > 0:
                raise InputError(f"nav.{key} must be positive, got {getattr(self, key)!r}")

    def hard_min(self, task: TaskConfig) -> float:
        """The ``hard`` threshold on l in the unit the task's lengths are in."""
        if task.protocol == "seed" and task.accounting == "seed":
            return float(self.hard_min_nodes)
        return float(self.hard_min_metres)


@dataclass(frozen=True)
class StartStrata:
    """Strata of start cells: ``stratum[i]`` and the task's shortest length ``l[i]``
    (nan where the task has no target) for ``cells[i]``."""

    cells: np.ndarray
    l: np.ndarray
    stratum: np.ndarray  # object array of STRATA names


def _component_any(flags: np.ndarray, component: np.ndarray) -> np.ndarray:
    """Per component label: whether any cell of it has the flag."""
    n = int(component.max()) + 1 if len(component) else 0
    return np.bincount(component, weights=flags.astype(np.float64), minlength=n) > 0


def start_strata(env: SceneEnv, query: str, cells: np.ndarray, task: TaskConfig,
                 strata: StrataConfig | None = None) -> StartStrata:
    """The stratum of every start cell in ``cells`` for ``query`` under ``task``."""
    strata = strata or StrataConfig()
    cells = np.asarray(cells, dtype=np.int64).reshape(-1)
    idx = env.type_indices(query)
    n = len(cells)
    out = np.full(n, "unreachable", dtype=object)
    l = np.full(n, np.nan)
    if n == 0 or len(idx) == 0:
        return StartStrata(cells, l, out)
    seen_start = (env.area[np.ix_(cells, idx)] > env.visible_area_threshold).any(axis=1)
    if task.protocol == "seed":
        grid = env.grids[task.accounting]
        comp = grid.component
        inst = env.obj_cell[idx]
        same = comp[cells][:, None] == comp[inst][None, :]
        table = grid.nodes if task.accounting == "seed" else grid.dist
        lengths = np.where(same, table[np.ix_(cells, inst)].astype(np.float64), np.inf)
        valid = same.any(axis=1)
        k = np.argmin(lengths, axis=1)  # first minimum: the lowest objectId, as SeedTask
        target = idx[k]
        near_start = env.obj_dist2[target, cells] <= task.seed_success_sq_distance
        # solvable: some cell of the component sees the type above the threshold, or
        # lies within the distance check of the target instance
        seen_anywhere = np.asarray((env.area[:, idx] > env.visible_area_threshold).any(axis=1))
        comp_seen = _component_any(seen_anywhere, comp)
        near_any = np.stack([_component_any(np.asarray(env.obj_dist2[m] <= task.seed_success_sq_distance), comp)
                             for m in idx])
        solvable = valid & (comp_seen[comp[cells]] | near_any[k, comp[cells]])
        trivial = seen_start | near_start
        l = np.where(valid, lengths[np.arange(n), k], np.nan)
    elif task.protocol == "objectnav":
        grid = env.grids["metric"]
        mask = env.success_cells(query, task.success_distance)
        goal = np.nonzero(mask)[0]
        if len(goal) == 0:
            return StartStrata(cells, l, out)
        d = grid.dist[np.ix_(cells, goal)].min(axis=1)
        solvable = np.isfinite(d)
        trivial = seen_start | mask[cells]
        l = np.where(solvable, d, np.nan)
    else:
        raise InputError(f"nav.protocols: no strata for protocol {task.protocol!r}")
    hard = ~trivial & (np.nan_to_num(l, nan=-np.inf) >= strata.hard_min(task) - _EPS)
    out[solvable] = np.where(trivial, "trivial", np.where(hard, "hard", "medium"))[solvable]
    return StartStrata(cells, l, out)
