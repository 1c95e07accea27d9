"""The object-goal task of one episode: its target, its shortest length ``l`` (in
the accounting it is measured in) and the rules that end the search.

One type per protocol; :func:`make_task` picks it by the protocol's name.

- :class:`SeedTask` (``seed``, the reference code's). The target instance is fixed
  at the start: the instance of the query type whose nearest reachable cell has
  the shortest plan from the start (ties: first by objectId); ``l`` = that plan's
  length (A* nodes in the ``seed`` accounting, metres in ``metric``). Success when
  the query type is in a scan (above the visible-area threshold) or when the
  agent, on the position from before a move, is within
  sqrt(``seed_success_sq_distance``) of the target instance; either way the plan
  from there to the target's cell is added to p.
- :class:`ObjectNavTask` (``objectnav``): stricter, always the ``metric``
  accounting. A *success cell* is a cell within ``success_distance`` (x, z) of an
  instance of the query type with at least one visible pixel from that cell.
  ``l`` = geodesic from the start to the nearest success cell. The agent stops when
  it stands on a success cell (it sees the object close by; ``objectnav_auto_stop``)
  or when a scan detects the query type (above the threshold), then walks to the
  nearest success cell of the detected instances. Success iff the final cell is a
  success cell. Episodes with no reachable success cell fail (``no_success_cell``);
  the oracle's SR shows that ceiling.

The policy loop (:func:`nav_eval.core.agents.run_episode`) reads a task's rules as
plain-Python per-cell lists (``stop_cells``, ``near_cells``, ``subgoal_cells``) and
calls its methods only once, when the search ends.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Protocol

import numpy as np

from kg.errors import InputError
from kg.params import default_of
from nav_eval.choices import ACCOUNTINGS, PROTOCOLS
from nav_eval.config import NavConfig
from nav_eval.core.env import SceneEnv
from nav_eval.core.grid import Grid, tie_argmin


@dataclass(frozen=True)
class TaskConfig:
    """One protocol's task settings (:meth:`NavConfig.task`; the defaults are NavConfig's)."""

    protocol: str
    accounting: str = str(default_of(NavConfig, "accounting"))  # for the seed protocol; objectnav is always metric
    success_distance: float = float(default_of(NavConfig, "success_distance"))
    seed_success_sq_distance: float = float(default_of(NavConfig, "seed_success_sq_distance"))
    #: objectnav: stop as soon as the agent stands on a success cell (it sees an
    #: instance close by; the analogue of the seed protocol's distance check). False:
    #: only a scan detection above the threshold ends the search.
    objectnav_auto_stop: bool = bool(default_of(NavConfig, "objectnav_auto_stop"))

    def __post_init__(self) -> None:
        if self.protocol not in TASK_TYPES:
            raise InputError(f"nav.protocols: unknown protocol {self.protocol!r}; expected one of {PROTOCOLS}")
        if self.accounting not in ACCOUNTINGS:
            raise InputError(f"nav.accounting must be one of {ACCOUNTINGS}, got {self.accounting!r}")


@dataclass(frozen=True)
class Finish:
    """How an episode ends once the search stops."""

    cost: float  # added to p
    final_cell: int
    success: bool
    reason: str
    #: the query type found, when the task searches several at once ("" otherwise)
    target: str = ""
    #: other searched types detected at the same time, with their detected object
    #: indices (the multi-object agent walks to them later)
    seen: tuple[tuple[str, tuple[int, ...]], ...] = ()


class Task(Protocol):
    """One episode's task under a protocol (see the module docstring)."""

    @property
    def protocol(self) -> str: ...

    @property
    def query(self) -> str: ...

    @property
    def start(self) -> int: ...

    @property
    def grid(self) -> Grid:
        """The grid of the task's accounting: every length is in its unit."""

    @property
    def l(self) -> float:  # noqa: E743 (the paper's name)
        """Shortest length in the grid's unit; nan when the episode has no target."""

    @property
    def invalid(self) -> str:
        """"" for a playable episode, else why not (``unreachable``, ``no_success_cell``)."""

    @property
    def stop_cells(self) -> list[bool] | None:
        """Per cell: standing there ends the search, before the scan (None: no such rule)."""

    @property
    def near_cells(self) -> list[bool] | None:
        """Per cell: having stood there before a move ends the search (None: no such rule)."""

    @property
    def subgoal_cells(self) -> list[int]:
        """Per object, the cell a plan to it ends at: its nearest cell in the start's component."""

    def target_set(self, env: SceneEnv) -> frozenset[int]:
        """The object indices whose detection in a scan ends the search."""

    def finish_at(self, cell: int) -> Finish:
        """The end of the search when ``stop_cells`` or ``near_cells`` fires at ``cell``."""

    def found_in_scan(self, env: SceneEnv, cell: int, detected: list[int]) -> Finish:
        """The end of the search when a scan at ``cell`` detects the query type
        (``detected``: its object indices in the scan, above the threshold)."""

    def oracle_cell(self) -> int:
        """Where the shortest path of length ``l`` ends."""


@dataclass(frozen=True)
class SeedTask:
    """The reference code's task: a target instance fixed at the start."""

    protocol: ClassVar[str] = "seed"
    query: str
    start: int
    grid: Grid
    l: float
    invalid: str = ""
    target: int = -1  # the target instance (object index)
    target_cell: int = -1
    near_cells: list[bool] | None = None
    subgoal_cells: list[int] = field(default_factory=list)
    stop_cells: list[bool] | None = None

    @classmethod
    def make(cls, env: SceneEnv, query: str, start: int, config: TaskConfig) -> SeedTask:
        grid = env.grids[config.accounting]
        comp = int(grid.component[start])
        # (a few instances per type: plain loops beat numpy's per-call cost here)
        reach = [int(m) for m in env.type_indices(query) if grid.component[env.obj_cell[m]] == comp]
        if not reach:
            return cls(query, start, grid, float("nan"), "unreachable")
        lengths = [grid.plan_length(start, int(env.obj_cell[m])) for m in reach]
        k = min(range(len(reach)), key=lengths.__getitem__)  # first minimum: lowest objectId
        target = reach[k]
        return cls(
            query, start, grid, lengths[k], "", target=target, target_cell=int(env.obj_cell[target]),
            # the reference code's squared-distance check, on the position before a move
            near_cells=env.cells_within(target, config.seed_success_sq_distance),
            subgoal_cells=env.subgoal_cells(grid.accounting, comp),
        )

    @staticmethod
    def length_unit(accounting: str, cell_size: float) -> float:
        """Length of one orthogonal step in this protocol's unit."""
        return 1.0 if accounting == "seed" else cell_size

    @staticmethod
    def length_name(accounting: str) -> str:
        """What this protocol's lengths count."""
        return "nodes" if accounting == "seed" else "metres"

    def target_set(self, env: SceneEnv) -> frozenset[int]:
        return env.type_set(self.query)

    def finish_at(self, cell: int) -> Finish:
        """Found: the plan from ``cell`` to the target's cell is added."""
        return Finish(self.grid.plan_length(cell, self.target_cell), self.target_cell, True, "success")

    def found_in_scan(self, env: SceneEnv, cell: int, detected: list[int]) -> Finish:  # noqa: ARG002
        """Found: whichever instance was seen, the plan to the target's cell is added."""
        return self.finish_at(cell)

    def oracle_cell(self) -> int:
        return self.target_cell


@dataclass(frozen=True)
class ObjectNavTask:
    """Reach a success cell: close to an instance of the query type that is seen from there."""

    protocol: ClassVar[str] = "objectnav"
    query: str
    start: int
    grid: Grid
    l: float
    invalid: str
    success_mask: np.ndarray  # (N,) bool: the success cells
    success_distance: float = 1.0  # metres
    stop_cells: list[bool] | None = None
    subgoal_cells: list[int] = field(default_factory=list)
    near_cells: list[bool] | None = None

    @classmethod
    def make(cls, env: SceneEnv, query: str, start: int, config: TaskConfig) -> ObjectNavTask:
        grid = env.grids["metric"]
        mask = env.success_cells(query, config.success_distance)
        d = np.where(mask, grid.dist[start], np.inf)
        l = float(d.min()) if len(d) else float("inf")
        if not np.isfinite(l):
            return cls(query, start, grid, float("nan"), "no_success_cell", mask, config.success_distance)
        return cls(
            query, start, grid, l, "", mask, config.success_distance,
            stop_cells=env.success_flags(query, config.success_distance) if config.objectnav_auto_stop else None,
            subgoal_cells=env.subgoal_cells("metric", int(grid.component[start])),
        )

    @staticmethod
    def length_unit(accounting: str, cell_size: float) -> float:  # noqa: ARG004
        """Length of one orthogonal step in this protocol's unit (metres, whatever ``nav.accounting``)."""
        return cell_size

    @staticmethod
    def length_name(accounting: str) -> str:  # noqa: ARG004
        """What this protocol's lengths count."""
        return "metres"

    def target_set(self, env: SceneEnv) -> frozenset[int]:
        return env.type_set(self.query)

    def finish_at(self, cell: int) -> Finish:
        """The agent stops where it stands: a success iff that is a success cell."""
        ok = bool(self.success_mask[cell])
        return Finish(0.0, cell, ok, "success" if ok else "stopped_outside")

    def found_in_scan(self, env: SceneEnv, cell: int, detected: list[int]) -> Finish:
        """Walk to the nearest success cell of the detected instances; when none is
        reachable, to the nearest cell of the nearest detected instance (a failure
        unless that is a success cell of another instance)."""
        comp = int(self.grid.component[cell])
        det = np.asarray(detected, dtype=np.int64)
        close = env.obj_dist2[det] <= self.success_distance ** 2 + 1e-12
        cand = (close & env.seen_px[:, det].T).any(axis=0) & (self.grid.component == comp)
        if cand.any():
            d = np.where(cand, self.grid.dist[cell], np.inf)
            goal = int(tie_argmin(d))
            return Finish(float(d[goal]), goal, bool(self.success_mask[goal]), "success")
        near = env.nearest_cell_in_component(self.grid.accounting, comp)[det]
        goal = int(near[int(tie_argmin(self.grid.dist[cell, near]))])
        return Finish(float(self.grid.dist[cell, goal]), goal, bool(self.success_mask[goal]), "stopped_outside")

    def oracle_cell(self) -> int:
        return int(tie_argmin(np.where(self.success_mask, self.grid.dist[self.start], np.inf)))


#: protocol name -> task type.
TASK_TYPES: dict[str, type[SeedTask] | type[ObjectNavTask]] = {SeedTask.protocol: SeedTask,
                                                                ObjectNavTask.protocol: ObjectNavTask}


def make_task(env: SceneEnv, query: str, start: int, config: TaskConfig) -> Task:
    """The task of one episode (target, l, success rules) under ``config.protocol``."""
    return TASK_TYPES[config.protocol].make(env, query, start, config)
