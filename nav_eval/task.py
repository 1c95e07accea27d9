"""The object-goal task: an episode's target, shortest length and success rules.

Two protocols (DESIGN.md, "Navigation evaluation"):

- ``seed``: the reference code's. The target instance is fixed at the start: the
  instance of the query type whose nearest reachable cell has the shortest plan
  from the start (ties: first by objectId); ``l`` = that plan's length (A* nodes in
  the ``seed`` accounting, metres in ``metric``). Success when the query type is in
  a scan (above the visible-area threshold) or when the agent, on the position from
  before a move, is within sqrt(seed_success_sq_distance) of the target instance;
  either way the plan from there to the target's cell is added to p.
- ``objectnav``: stricter, always the ``metric`` accounting. A *success cell* is a
  cell within ``success_distance`` (x, z) of an instance of the query type with at
  least one visible pixel from that cell. ``l`` = geodesic from the start to the
  nearest success cell. The agent stops when it stands on a success cell (it sees
  the object close by; ``objectnav_auto_stop``, a param) or when a scan detects the query type (above the threshold),
  then walks to the nearest success cell of the detected instances. Success iff the
  final cell is a success cell. Episodes with no reachable success cell fail
  (``no_success_cell``); the oracle's SR shows that ceiling.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nav_eval.grid import Grid
from nav_eval.nav_env import SceneEnv

PROTOCOLS = ("seed", "objectnav")


@dataclass(frozen=True)
class TaskConfig:
    protocol: str = "seed"
    accounting: str = "seed"  # for the seed protocol; objectnav is always metric
    success_distance: float = 1.0
    seed_success_sq_distance: float = 5.0
    #: objectnav: stop as soon as the agent stands on a success cell (it sees an
    #: instance close by; the analogue of the seed protocol's distance check). False:
    #: only a scan detection above the threshold ends the search.
    objectnav_auto_stop: bool = True


@dataclass(frozen=True)
class Finish:
    """How an episode ends once the target is found."""

    cost: float  # added to p
    final_cell: int
    success: bool
    reason: str


@dataclass(frozen=True)
class Task:
    protocol: str
    query: str
    start: int
    grid: Grid
    #: shortest length in the grid's unit; nan when the episode has no target.
    l: float
    #: "" for a playable episode, else why not ("unreachable", "no_success_cell").
    invalid: str
    target: int = -1  # seed: the target instance (object index)
    target_cell: int = -1
    success_mask: np.ndarray | None = None  # objectnav: (N,) bool
    sq_distance: float = 5.0  # seed: squared distance of the reference code's check
    success_distance: float = 1.0  # objectnav: metres
    auto_stop: bool = True  # objectnav: see TaskConfig.objectnav_auto_stop

    @property
    def accounting(self) -> str:
        return self.grid.accounting

    def length(self, s: int, t: int) -> float:
        """Plan length s -> t in this task's unit (seed: nodes; metric: metres)."""
        if self.grid.accounting == "seed":
            return float(self.grid.nodes[s, t])
        return float(self.grid.dist[s, t])

    # -- success rules -----------------------------------------------------------
    def stop_here(self, env: SceneEnv, cell: int) -> Finish | None:
        """Checked at every scan before anything else (objectnav only)."""
        if self.auto_stop and self.success_mask is not None and self.success_mask[cell]:
            return Finish(0.0, cell, True, "success")
        return None

    def found_in_scan(self, env: SceneEnv, cell: int, detected: list[int]) -> Finish | None:
        """``detected``: object indices of the query type in the scan (above threshold)."""
        if not detected:
            return None
        if self.protocol == "seed":
            return Finish(self.length(cell, self.target_cell), self.target_cell, True, "success")
        comp = int(self.grid.component[cell])
        mask = self.success_mask
        det = np.asarray(detected, dtype=np.int64)
        close = env.obj_dist2[det] <= (self._succ_d2())
        cand = (close & env.seen_px[:, det].T).any(axis=0) & (self.grid.component == comp)
        if cand.any():
            d = np.where(cand, self.grid.dist[cell], np.inf)
            goal = int(np.argmin(d))
            return Finish(float(d[goal]), goal, bool(mask[goal]), "success")
        near = env.nearest_cell_in_component(self.grid.accounting, comp)[det]
        d = self.grid.dist[cell, near]
        goal = int(near[int(np.argmin(d))])
        return Finish(float(self.grid.dist[cell, goal]), goal, bool(mask[goal]), "stopped_outside")

    def found_near(self, env: SceneEnv, prev_cell: int) -> Finish | None:
        """Seed protocol: the reference code's squared-distance check, on the
        position from before the move."""
        if self.protocol != "seed":
            return None
        if env.obj_dist2[self.target, prev_cell] <= self.sq_distance:
            return Finish(self.length(prev_cell, self.target_cell), self.target_cell, True, "success")
        return None

    def _succ_d2(self) -> float:
        return self.success_distance ** 2 + 1e-12


def make_task(env: SceneEnv, query: str, start: int, config: TaskConfig) -> Task:
    """The task of one episode (target, l, success rules) under a protocol."""
    if config.protocol == "seed":
        grid = env.grids[config.accounting]
        idx = env.type_indices(query)
        comp = grid.component[start]
        reach = [int(m) for m in idx if grid.component[env.obj_cell[m]] == comp]
        if not reach:
            return Task("seed", query, start, grid, float("nan"), "unreachable", sq_distance=config.seed_success_sq_distance)
        if grid.accounting == "seed":
            lengths = [float(grid.nodes[start, env.obj_cell[m]]) for m in reach]
        else:
            lengths = [float(grid.dist[start, env.obj_cell[m]]) for m in reach]
        k = int(np.argmin(lengths))  # first minimum: lowest objectId
        target = reach[k]
        return Task(
            "seed", query, start, grid, lengths[k], "", target=target,
            target_cell=int(env.obj_cell[target]), sq_distance=config.seed_success_sq_distance,
        )
    if config.protocol == "objectnav":
        grid = env.grids["metric"]
        mask = env.success_cells(query, config.success_distance)
        d = np.where(mask, grid.dist[start], np.inf)
        l = float(d.min()) if len(d) else float("inf")
        task = Task(
            "objectnav", query, start, grid, l if np.isfinite(l) else float("nan"),
            "" if np.isfinite(l) else "no_success_cell", success_mask=mask,
            success_distance=config.success_distance, auto_stop=config.objectnav_auto_stop,
        )
        return task
    raise ValueError(f"unknown protocol {config.protocol!r}; expected one of {PROTOCOLS}")
