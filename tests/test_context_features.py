"""The compiled features of a decision (models.context.features) equal, to the bit,
the same columns computed with plain numpy, on real decisions of real iTHOR scenes."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pyarrow as pa
import pytest

from kg import vocabulary
from models.context.features import SceneFeatures
from models.context.layout import LAYOUT_COLUMNS, scene_layouts
from models.context.spec import ABLATION, ContextConfig
from models.context.tables import type_tables
from nav_eval.config import NavConfig
from nav_eval.core.env import nav_tables
from nav_eval.evaluation.context_agent import decision_points
from tests.test_context import EVAL_SCENES, TRAIN_SCENES, tables, vectors

__all__ = ["tables"]


def reference(f: SceneFeatures, query: str, candidates: Sequence[int], seen: np.ndarray) -> np.ndarray:
    """Every column with numpy array operations, in the spec's order."""
    lay, tables, spec = f.layout, f.tables, f.spec
    cand = np.asarray(candidates, dtype=np.int64)
    c = len(cand)
    cols: list[np.ndarray] = [np.full(c, float(c))]
    q = int(tables.index([query])[0])
    n_emb = len(spec.embeddings)
    qsims = f.obj_sims[:, q, :] if q >= 0 else np.full((n_emb, len(lay.ids)), np.nan)
    seen_idx = np.flatnonzero(seen)
    if "embedding" in spec.groups:
        own = qsims[:, cand]
        fin = np.isfinite(own)
        best = np.where(fin.any(axis=1), np.where(fin, own, -np.inf).max(axis=1), np.nan)
        for e in range(n_emb):
            cols += [own[e], own[e] - best[e]]
    if "object" in spec.groups:
        par = lay.parent[cand]
        par_seen = (par >= 0) & seen[np.maximum(par, 0)]
        held = lay.parent[seen_idx][None, :] == cand[:, None]
        cols += [par_seen.astype(float), lay.on_floor[cand].astype(float), held.sum(axis=1).astype(float)]
        for e in range(n_emb):
            s = qsims[e]
            hs = np.where(held, s[seen_idx][None, :], -np.inf).max(axis=1) if seen_idx.size else np.full(c, -np.inf)
            cols += [np.where(par_seen, s[np.maximum(par, 0)], np.nan), np.where(np.isfinite(hs), hs, np.nan)]
        cols += list(f.obj_static[cand].T)
    if "seen" in spec.groups:
        bag_of = f.obj_bag[seen_idx]
        bag = np.zeros(len(spec.types))
        bag[bag_of[bag_of >= 0]] = 1.0
        cols += [np.full(c, v) for v in bag]
        stix = f.tix[seen_idx]
        cols.append(np.full(c, float(len(np.unique(stix[stix >= 0])))))
        first = np.unique(stix, return_index=True)[1]
        rooms = tables.log_prior + f.obj_logp[seen_idx[first]].sum(axis=0)
        post = np.exp(rooms - rooms.max())
        post /= post.sum()
        cols += [np.full(c, v) for v in post]
        cols.append(np.full(c, float(post @ tables.presence[:, q]) if q >= 0 else np.nan))
    if "geometry" in spec.groups:
        related = tables.related[q, : spec.related_k] if q >= 0 else np.full(spec.related_k, -1)
        stix = f.tix[seen_idx]
        best_any = np.full(c, np.inf)
        for t in related:
            pick = seen_idx[stix == t] if t >= 0 else seen_idx[:0]
            if len(pick) == 0:
                cols.append(np.full(c, np.nan))
                continue
            d = np.sqrt(((lay.xz[cand][:, None, :] - lay.xz[pick][None, :, :]) ** 2).sum(-1))
            d = np.where(cand[:, None] == pick[None, :], np.inf, d).min(axis=1)
            cols.append(np.where(np.isfinite(d), d, np.nan))
            best_any = np.minimum(best_any, d)
        cols.append(np.where(np.isfinite(best_any), best_any, np.nan))
    return np.column_stack(cols)


@pytest.fixture(scope="module")
def decisions(tables: dict[str, pa.Table]):
    q = vocabulary.query_types()
    nav = NavConfig.from_params({}, 33)
    meta_tables = nav_tables(tables["scenes"], tables["objects"], tables["reachable"], tables["sight"], q, 0.01,
                             scene_names=TRAIN_SCENES + EVAL_SCENES)
    layouts = scene_layouts(meta_tables.scenes, {c: tables["objects"].column(c).to_pylist()
                                                 for c in ("scene", *LAYOUT_COLUMNS)}, q)
    universe = tuple(sorted(q))
    types = type_tables(universe, vectors(), ("spatial", "deepwalk"),
                        [(room, layouts[n].types) for n, room, _ in meta_tables.scenes], 3, 16)
    envs = [meta_tables.env(n) for n in EVAL_SCENES]
    points = [p for env in envs for p in decision_points(env, q, 1, 33, nav.task("objectnav"), nav.policy(), 6)]
    aligned = {env.scene: layouts[env.scene].aligned(env.objects.ids) for env in envs}
    return types, aligned, points


@pytest.mark.parametrize("groups", ABLATION)
def test_compiled_features_equal_numpy_bit_for_bit(decisions, groups: tuple[str, ...]) -> None:
    types, layouts, points = decisions
    config = ContextConfig.from_params({"groups": list(groups), "embeddings": ["spatial", "deepwalk"]}, 33)
    spec = config.spec([types.types[j] for j in types.bag], types.rooms)
    features = {n: SceneFeatures(lay, types, spec) for n, lay in layouts.items()}
    assert len(points) > 50
    for p in points:
        f = features[p.scene]
        seen = np.zeros(len(f.layout.ids), dtype=bool)
        seen[list(p.seen)] = True
        for query in (p.query, "NotAType"):
            got = f.of(query, p.candidates, seen)
            want = reference(f, query, p.candidates, seen)
            assert got.shape == (len(p.candidates), len(spec.columns()))
            assert got.tobytes() == want.tobytes(), (p.scene, query, p.candidates)
    # the same decision again (a cached room posterior) gives the same bytes
    p = points[-1]
    seen = np.zeros(len(features[p.scene].layout.ids), dtype=bool)
    seen[list(p.seen)] = True
    assert features[p.scene].of(p.query, p.candidates, seen).tobytes() == \
        reference(features[p.scene], p.query, p.candidates, seen).tobytes()
