"""``POST /v1/rank`` with a ``context``: candidates ranked by the contextual prior.

The request names the scorer as its ``model`` (``context``, a version of the scorer
store :mod:`models.store.scorers`) and gives, per query, what the agent has seen: every
object of the episode so far (its type, the index of its parent receptacle among
them, its position and, when known, its box), which of them each candidate is, and
the sub-goal the agent is walking to (``current``, a candidate's position, or none).
The objects become a scene layout through the very code the stages use
(:func:`models.context.layout.scene_layout`), every one of them seen; the scores are
the scorer's (:class:`models.context.model.ContextModel`: minus the predicted walk,
metres), ranked by :func:`nav_eval.core.agents.score_ranks`, and ``choice`` is
:func:`nav_eval.evaluation.context_agent.choose_subgoal`'s: ``current`` while it scores within
the model's ``commit_margin`` of the best, else the best, ties in the order sent (send
them nearest first, then by objectId, as the policy breaks ties). A candidate whose
type the scorer does not know scores null and ranks last.
"""
from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from app.serve.errors import ServiceError, close_matches, printable
from app.serve.rank import Ranking
from app.serve.store_source import Stamp
from kg.vocabulary import FLOOR_TYPE
from models.context.layout import SceneLayout, scene_layout
from models.context.spec import MODEL_FILE
from models.store.errors import CorruptTableError, StoreError, UnknownModelError, UnknownVersionError
from models.store.scorers import NAMES, ScorerEntry, check_version, resolve_scorer
from nav_eval.core.agents import score_ranks
from nav_eval.evaluation.context_agent import choose_subgoal

if TYPE_CHECKING:
    from models.context.model import ContextModel

#: the scorers a rank request may name as its ``model``
SCORERS = NAMES
#: the id of the floor every object standing on the floor is placed on (no object is named so)
_FLOOR_ID = "floor"


@dataclass(frozen=True)
class SeenObject:
    """One object the agent has seen (the wire's ``context.objects`` item)."""

    type: str
    position: tuple[float, float, float]
    parent: int | None = None
    on_floor: bool = False
    #: the box's centre height and its sizes (x, y, z); None: not known
    box_center_y: float | None = None
    box_size: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class Context:
    objects: Sequence[SeenObject]
    #: per candidate, its index in ``objects``
    candidates: Sequence[int]
    #: the candidate (a position in the request's candidates) being walked to, or None
    current: int | None = None


def layout_of(context: Context, keep: Sequence[str]) -> tuple[SceneLayout, list[int]]:
    """The seen objects as a layout (objects of the ``keep`` types) and each candidate's
    row in it (-1: a type the scorer does not know)."""
    n = len(context.objects)
    ids = [f"{k:06d}" for k in range(n)]  # sorted as sent: the layout's order is the objects'
    nan = float("nan")
    rows: dict[str, list[Any]] = {c: [] for c in ("object_id", "object_type", "pos_x", "pos_z", "aabb_cy", "aabb_sx",
                                                  "aabb_sy", "aabb_sz", "parent_ids")}
    for k, o in enumerate(context.objects):
        if o.parent is not None and not 0 <= o.parent < n:
            raise ServiceError(422, "bad_context", f"context.objects[{k}].parent is {o.parent}: not an index of "
                                                   f"the {n} objects")
        if o.parent == k:
            raise ServiceError(422, "bad_context", f"context.objects[{k}] is its own parent")
        size = o.box_size if o.box_size is not None else (nan, nan, nan)
        rows["object_id"].append(ids[k])
        rows["object_type"].append(o.type)
        rows["pos_x"].append(o.position[0])
        rows["pos_z"].append(o.position[2])
        rows["aabb_cy"].append(o.box_center_y if o.box_center_y is not None else nan)
        rows["aabb_sx"].append(size[0])
        rows["aabb_sy"].append(size[1])
        rows["aabb_sz"].append(size[2])
        rows["parent_ids"].append(([ids[o.parent]] if o.parent is not None else []) + ([_FLOOR_ID] if o.on_floor
                                                                                       else []))
    # the floor, so that scene_layout marks what stands on it (the floor is no scorer type: not kept)
    for c, v in (("object_id", _FLOOR_ID), ("object_type", FLOOR_TYPE), ("pos_x", 0.0), ("pos_z", 0.0),
                 ("aabb_cy", 0.0), ("aabb_sx", 0.0), ("aabb_sy", 0.0), ("aabb_sz", 0.0), ("parent_ids", [])):
        rows[c].append(v)
    layout = scene_layout("request", "", "", rows, keep)
    row = {o: j for j, o in enumerate(layout.ids)}
    bad = [k for k, j in enumerate(context.candidates) if not 0 <= j < n]
    if bad:
        raise ServiceError(422, "bad_context", f"context.candidates[{bad[0]}] is {context.candidates[bad[0]]}: not "
                                               f"an index of the {n} objects")
    return layout, [row.get(ids[j], -1) for j in context.candidates]


def context_ranking(model: ContextModel, query: str, candidates: Sequence[str], context: Context) -> Ranking:
    """The candidates ranked by the contextual scorer (the module docstring)."""
    if len(context.candidates) != len(candidates):
        raise ServiceError(422, "bad_context", f"context.candidates has {len(context.candidates)} entries for "
                                               f"{len(candidates)} candidates")
    for k, (name, j) in enumerate(zip(candidates, context.candidates)):
        if 0 <= j < len(context.objects) and context.objects[j].type != name:
            raise ServiceError(422, "bad_context", f"candidates[{k}] is {printable(name)!r} but "
                                                   f"context.objects[{j}] is a {printable(context.objects[j].type)!r}")
    if context.current is not None and not 0 <= context.current < len(candidates):
        raise ServiceError(422, "bad_context", f"context.current is {context.current}: not a position in the "
                                               f"{len(candidates)} candidates")
    layout, rows = layout_of(context, model.tables.types)
    known = np.asarray([j >= 0 for j in rows], dtype=bool)
    scores = np.full(len(candidates), np.nan)
    if known.any():
        features = model.features(layout)
        seen = np.ones(len(layout.ids), dtype=bool)
        scores[known] = -model.forest.predict(features.of(query, [j for j in rows if j >= 0], seen))
    ranks = score_ranks(scores)
    order = sorted(range(len(candidates)), key=ranks.__getitem__)
    if order:
        pickable = np.where(np.isnan(scores), -np.inf, scores).tolist()
        choice = choose_subgoal(range(len(candidates)), pickable, context.current,
                                float(model.config.commit_margin), lambda k: float(k))
        if choice != order[0]:  # the kept sub-goal first, the rest as ranked
            order = [choice] + [k for k in order if k != choice]
    return Ranking(query, bool(model.tables.index([query])[0] >= 0), scores, ranks, order)


class ScorerSource:
    """The scorer store as served: each version loaded once and verified again when its
    files change."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self._lock = threading.Lock()
        self._loaded: dict[str, tuple[Stamp | None, ContextModel]] = {}

    def get(self, name: str, version: str) -> tuple[ScorerEntry, ContextModel]:
        from models.context.model import read_model

        try:
            entry = resolve_scorer(name, version, self.root)
        except UnknownModelError as e:
            raise ServiceError(404, "unknown_model", str(e), close_matches(name, list(SCORERS))) from None
        except UnknownVersionError as e:
            raise ServiceError(404, "unknown_version", str(e)) from None
        except StoreError as e:
            raise ServiceError(503, "model_unavailable", self._relative(str(e))) from None
        path = self.root / entry.name / entry.version / MODEL_FILE
        stamp = Stamp.of(path)
        with self._lock:
            got = self._loaded.get(entry.version)
        if got is not None and got[0] == stamp and stamp is not None:
            return entry, got[1]
        problems = check_version(self.root, entry)
        if problems:
            raise ServiceError(503, "model_unavailable", f"scorer {entry.ref}: {problems[0]}; run `pipeline run "
                                                          "train_context -f` to store it again")
        try:
            model = read_model(path)
        except (StoreError, CorruptTableError, ValueError) as e:
            raise ServiceError(503, "model_unavailable", self._relative(str(e))) from None
        with self._lock:
            self._loaded[entry.version] = (stamp, model)
        return entry, model

    def _relative(self, message: str) -> str:
        return message.replace(str(self.root) + "/", "")
