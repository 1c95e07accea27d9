"""The ``nav`` params section, parsed once: the single-object benchmark's settings and
the multi-object and sequential tasks' sections (:mod:`nav_eval.tasks.evaluation`)."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from kg.errors import InputError
from kg.params import SEED, derived, from_section, param_fields, section, setting
from nav_eval.choices import (
    ACCOUNTINGS,
    BASELINES,
    EPISODE_MODES,
    EVALUATED_SPLITS,
    JOINT_SCORES,
    MOVE_MODES,
    PROTOCOLS,
)

if TYPE_CHECKING:
    from nav_eval.benchmark.strata import StrataConfig
    from nav_eval.benchmark.summary import BenchmarkConfig
    from nav_eval.core.agents import PolicyConfig
    from nav_eval.core.task import TaskConfig

#: the fields of the nav section that are no setting of the single-object evaluation
TASK_SECTIONS = ("models", "multi", "sequential")


@dataclass(frozen=True)
class MultiConfig:
    """``nav.multi``: the multi-object task (:mod:`nav_eval.tasks.evaluation`)."""

    enabled: bool = setting(True, "")
    n: tuple[int, ...] = setting((2, 3), "numbers of targets (each 1..3)", item={"min": 1, "max": 3}, min_len=1,
                                 unique=True)
    episodes_per_scene: int = setting(20, "per scene and n, the same for every agent and protocol", min=1,
                                      max=100_000)
    joint_score: str = setting("max", "joint sub-goal score over the remaining targets: max | softmax",
                               choices=JOINT_SCORES)
    temperature: float = setting(0.1, "softmax only: tau of tau * log sum exp(similarity / tau)", min=0.0,
                                 min_open=True)

    def __post_init__(self) -> None:
        if not self.n or any(not 1 <= int(k) <= 3 for k in self.n) or len(set(self.n)) != len(self.n):
            raise InputError(f"nav.multi.n must be distinct sizes in 1..3 (the tour is exact up to 3), got {self.n}")
        if self.episodes_per_scene < 1:
            raise InputError(f"nav.multi.episodes_per_scene must be at least 1, got {self.episodes_per_scene}")
        if self.joint_score not in JOINT_SCORES:
            raise InputError(f"nav.multi.joint_score must be one of {JOINT_SCORES}, got {self.joint_score!r}")
        if not self.temperature > 0:
            raise InputError(f"nav.multi.temperature must be positive, got {self.temperature!r}")


@dataclass(frozen=True)
class SequentialConfig:
    """``nav.sequential``: the sequential task (:mod:`nav_eval.tasks.evaluation`)."""

    enabled: bool = setting(True, "")
    k: int = setting(3, "legs per sequence", min=1, max=100)
    episodes_per_scene: int = setting(20, "sequences per scene", min=1, max=100_000)
    remembered_candidates: bool = setting(
        True, "memory agent: remembered objects (seen in earlier legs) are sub-goal candidates\n"
        "beside the current view (false: the current view only; a remembered target is\n"
        "walked to directly either way)")

    def __post_init__(self) -> None:
        if self.k < 1:
            raise InputError(f"nav.sequential.k must be at least 1, got {self.k}")
        if self.episodes_per_scene < 1:
            raise InputError(f"nav.sequential.episodes_per_scene must be at least 1, got {self.episodes_per_scene}")


@dataclass(frozen=True)
class TasksConfig:
    """The multi-object and sequential tasks, as their evaluation takes them."""

    multi: MultiConfig
    sequential: SequentialConfig

    @property
    def enabled(self) -> bool:
        return self.multi.enabled or self.sequential.enabled

    def as_dict(self) -> dict[str, Any]:
        return {"multi": {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.multi.__dict__.items()},
                "sequential": dict(self.sequential.__dict__)}


@dataclass(frozen=True)
class NavConfig:
    """The ``nav`` params section (``seed``: the global seed)."""

    visible_area_threshold: float = setting(0.01, "VISIBLE_AREA_THRESHOLD of the paper", min=0.0, max=1.0)
    step_multiple: int = setting(5, "STEP_MULTIPLE of the paper", min=1, max=100)
    move_mode: str = setting("fraction", "fraction (reference code, beta = 1/step_multiple) | cells",
                             choices=MOVE_MODES)
    accounting: str = setting("seed", "seed (diag weight 2, nodes) | metric (sqrt 2, metres)", choices=ACCOUNTINGS)
    protocols: tuple[str, ...] = setting(PROTOCOLS, "", item={"choices": PROTOCOLS}, min_len=1, unique=True)
    success_distance: float = setting(1.0, "objectnav: metres from a seen target instance", min=0.0, min_open=True)
    objectnav_auto_stop: bool = setting(
        True, "objectnav: stop as soon as the agent stands within success_distance of an instance\n"
        "it sees (>= 1 pixel) -- the analogue of the seed protocol's distance check. false:\n"
        "only a scan that detects the query above the threshold stops the search (small\n"
        "types, which never pass 1%, are then found only by luck).")
    seed_success_sq_distance: float = setting(5.0, "seed protocol: squared distance check of the reference code",
                                              min=0.0)
    max_path_factor: float = setting(10, "failure when p >= factor * l", min=1.0)
    episode_mode: str = setting("independent", "independent | chained", choices=EPISODE_MODES)
    starts_per_pair: int = setting(5, "start cells per (scene, query type)", min=1, max=1_000)
    split: str = setting("unseen", "unseen (val+test scenes) | all (all 30 per room type)",
                         choices=tuple(EVALUATED_SPLITS))
    baselines: tuple[str, ...] = setting(BASELINES, "", item={"choices": BASELINES}, unique=True)
    models: str | tuple[str, ...] = setting(
        "all", "all (every model in the store, latest version) or a list", choices=("all",), min_len=1, unique=True)
    bootstrap_samples: int = setting(1000, "95% percentile-bootstrap intervals (seeded with `seed`)", min=1,
                                     max=1_000_000)
    confidence: float = setting(0.95, "", min=0.0, min_open=True, max=0.999)
    hard_min_nodes: float = setting(
        10, "The benchmark (independent episode mode): strata, controls, prior_gain,\n"
        "scene-clustered statistics. An episode is `hard` when the start scan does not\n"
        "show the target and l >= hard_min_nodes (seed lengths, A* nodes) or\n"
        "hard_min_metres (objectnav, or seed under the metric accounting).", min=0.0, min_open=True)
    hard_min_metres: float = setting(2.5, "", min=0.0, min_open=True)
    hard_starts_per_pair: int = setting(
        3, "More start cells per (scene, query type), drawn among its hard cells only, per\n"
        "protocol (0 = none): the hard stratum then has >= 1,500 episodes on the unseen split.", min=0, max=1_000)
    cooccurrence_room_weight: float = setting(
        0.25, "cooccurrence-prior control: weight of \"in the same training scene\" against\n"
        "\"near / on / in each other in a training scene\".", min=0.0)
    permutation_samples: int = setting(10000, "sign-flip permutations of the scene-level paired tests", min=1,
                                       max=1_000_000)
    power: float = setting(0.8, "the power line: smallest difference detectable at this power", min=0.0,
                           min_open=True, max=0.999)
    floor_seeds: int = setting(
        5, "the floor of prior_gain: a fixed random score per (query type, candidate type), one table\n"
        "per seed, the same in every episode; this many seeds, pooled (each one an agent)", min=1, max=100)
    multi: MultiConfig = section(
        MultiConfig, "Multi-object search (the paper's future work (a)): n target types given at the start,\n"
        "success when every one is found; l = the exact shortest tour. Agents: every sub-goal\n"
        "prior (embeddings and controls) x greedy-sequential | joint, and the oracle tour.\n"
        "On by default: with both tasks nav_eval stays under a minute on the 120 scenes (README).")
    sequential: SequentialConfig = section(
        SequentialConfig, "Sequential search (future work (b)): k query types revealed one after another, each\n"
        "leg starting where the last ended. Agents: every prior x no-memory | memory, the oracle.")
    seed: int = derived(SEED)

    def __post_init__(self) -> None:
        """Every value checked here, so a typo fails before any episode is played."""
        for key, value, known in (("episode_mode", self.episode_mode, EPISODE_MODES),
                                  ("split", self.split, tuple(EVALUATED_SPLITS))):
            if value not in known:
                raise InputError(f"nav.{key} must be one of {known}, got {value!r}")
        unknown = [b for b in self.baselines if b not in BASELINES]
        if unknown:
            raise InputError(f"nav.baselines: unknown baseline(s) {unknown}; known: {BASELINES}")
        checks: tuple[tuple[str, float, bool], ...] = (
            ("hard_starts_per_pair", self.hard_starts_per_pair, self.hard_starts_per_pair >= 0),
            ("permutation_samples", self.permutation_samples, self.permutation_samples >= 1),
            ("power", self.power, 0.0 < self.power < 1.0),
            ("floor_seeds", self.floor_seeds, self.floor_seeds >= 1),
            ("cooccurrence_room_weight", self.cooccurrence_room_weight, self.cooccurrence_room_weight >= 0))
        for name, number, ok in checks:
            if not ok:
                raise InputError(f"nav.{name}: invalid value {number!r}")
        self.policy()
        self.strata()
        for protocol in self.protocols:
            self.task(protocol)

    @classmethod
    def from_params(cls, nav: Mapping[str, Any], seed: int) -> NavConfig:
        """From params.yaml's ``nav`` section and the top-level ``seed``."""
        return from_section(cls, nav, "nav", seed=int(seed))

    @property
    def tasks(self) -> TasksConfig:
        return TasksConfig(self.multi, self.sequential)

    def recorded(self) -> dict[str, Any]:
        """The single-object evaluation's settings and the seed, as the summary records them."""
        names = [f.name for f in param_fields(type(self)) if f.name not in TASK_SECTIONS] + ["seed"]
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in ((n, getattr(self, n)) for n in names)}

    def policy(self) -> PolicyConfig:
        from nav_eval.core.agents import PolicyConfig

        return PolicyConfig(int(self.step_multiple), self.move_mode, float(self.max_path_factor))

    def task(self, protocol: str) -> TaskConfig:
        from nav_eval.core.task import TaskConfig

        return TaskConfig(protocol, self.accounting, float(self.success_distance), float(self.seed_success_sq_distance),
                          bool(self.objectnav_auto_stop))

    def strata(self) -> StrataConfig:
        from nav_eval.benchmark.strata import StrataConfig

        return StrataConfig(float(self.hard_min_nodes), float(self.hard_min_metres))

    def benchmark(self) -> BenchmarkConfig:
        from nav_eval.benchmark.summary import BenchmarkConfig

        return BenchmarkConfig(int(self.bootstrap_samples), float(self.confidence), int(self.permutation_samples),
                               float(self.power), int(self.seed))

    def unit(self, protocol: str, cell_size: float) -> float:
        """Length of one node-step in the protocol's unit (for the l buckets) on a
        grid of ``cell_size`` metres."""
        from nav_eval.core.task import TASK_TYPES

        return TASK_TYPES[protocol].length_unit(self.accounting, cell_size)

    def unit_name(self, protocol: str) -> str:
        """What the protocol's lengths count: ``nodes`` or ``metres``."""
        from nav_eval.core.task import TASK_TYPES

        return TASK_TYPES[protocol].length_name(self.accounting)
