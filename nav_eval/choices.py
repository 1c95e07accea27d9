"""The names the ``nav`` params choose among, apart from the modules that act on them so
that the params schema (derived from nav_eval.config) imports nothing heavy."""
from __future__ import annotations

from kg.vocabulary import SCENE_SPLITS

#: the baseline agents of ``nav.baselines`` (nav_eval.core.agents)
BASELINES = ("random", "oracle")
#: how an agent moves towards a sub-goal (nav_eval.core.agents.MOVES)
MOVE_MODES = ("fraction", "cells")
#: path accountings of the grid (nav_eval.core.grid)
ACCOUNTINGS = ("seed", "metric")
#: the protocols, each a Task type (nav_eval.core.task.TASK_TYPES)
PROTOCOLS = ("seed", "objectnav")
EPISODE_MODES = ("independent", "chained")
#: ``nav.split`` -> the scene splits evaluated (``unseen``: the scenes no embedding was trained on).
EVALUATED_SPLITS: dict[str, tuple[str, ...]] = {"unseen": SCENE_SPLITS[1:], "all": SCENE_SPLITS}
#: the multi-object task's joint sub-goal scores (nav_eval.tasks.priors)
JOINT_SCORES = ("max", "softmax")
#: strata whose episodes count in SR/SPL denominators.
PLAYABLE_STRATA = ("trivial", "medium", "hard")
#: every stratum of a start cell (nav_eval.benchmark.strata)
STRATA = (*PLAYABLE_STRATA, "unreachable")
