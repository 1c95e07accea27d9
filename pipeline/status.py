"""Which stages are stale, and why: the current state against pipeline.lock."""
from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass

from pipeline.hashing import HashCache
from pipeline.lock import StageLock
from pipeline.params import MISSING, diff_values, format_value, stage_param_values
from pipeline.project import Project
from pipeline.stage import StageSpec


@dataclass(frozen=True)
class StageStatus:
    name: str
    #: Why the stage must run; empty when it is fresh.
    reasons: tuple[str, ...]

    @property
    def fresh(self) -> bool:
        return not self.reasons


def _cache_key(project: Project, path: str) -> str:
    """A file's HashCache key: relative inside the root, absolute for installed code."""
    root = str(project.root) + os.sep
    return path[len(root):] if path.startswith(root) else path


def current_code(project: Project, spec: StageSpec, cache: HashCache) -> tuple[dict[str, str | None], dict[str, str]]:
    """The stage's code as it is now: file -> hash (its entry's import closure, the
    declared extra code and data files) and third-party distribution -> version."""
    closure = project.code.closure(spec.entry.partition(":")[0])
    hashes = project.code.file_hashes
    code: dict[str, str | None] = {}
    for key, path in closure.files:
        if path not in hashes:
            hashes[path] = cache.hash_file(_cache_key(project, path), path)
        code[key] = hashes[path]
    for path in spec.code:
        code.update(cache.hash_tree(path))
    for rel in spec.data:
        code[rel] = cache.hash_path(_cache_key(project, str(project.code.data_file(rel))))
    untracked = project.untracked_packages
    packages = {d: v for d, v in project.packages.versions(closure.external).items() if d.lower() not in untracked}
    return dict(sorted(code.items())), packages


def current_inputs(project: Project, spec: StageSpec, cache: HashCache) -> StageLock:
    """Code, packages, params and dep hashes as they are now (outs left empty)."""
    code, packages = current_code(project, spec, cache)
    deps = {dep: cache.hash_path(dep) for dep in spec.deps}
    for value in stage_param_values(project.params, spec.path_params, spec.name).values():
        if value not in (None, ""):
            # Keyed by the resolved path, so `status` says which file changed.
            path = os.path.normpath(os.path.join(project.root, os.path.expanduser(str(value))))
            deps[path] = cache.hash_path(path)
    return StageLock(
        code=code,
        packages=packages,
        params=stage_param_values(project.params, spec.params, spec.name),
        deps=deps,
        outs={},
    )


def current_outs(spec: StageSpec, cache: HashCache) -> dict[str, str | None]:
    return {out: cache.hash_path(out) for out in spec.outs}


def _map_changes(kind: str, old: Mapping[str, str | None], new: Mapping[str, str | None]) -> list[str]:
    reasons = []
    for key, value in new.items():
        if key not in old:
            reasons.append(f"{kind} {key} added" if value is not None else f"{kind} {key} missing")
        elif value is None:
            reasons.append(f"{kind} {key} missing")
        elif old[key] != value:
            reasons.append(f"{kind} {key} changed")
    reasons.extend(f"{kind} {key} removed" for key in old if key not in new)
    return reasons


def stale_reasons(inputs: StageLock, outs: Mapping[str, str | None], old: StageLock | None) -> list[str]:
    """Why the stage must run, judged on its own (without its upstream)."""
    if old is None:
        return ["never run"]
    reasons = _map_changes("code", old.code, inputs.code)
    for dist in sorted(set(old.packages) | set(inputs.packages)):
        before, after = old.packages.get(dist), inputs.packages.get(dist)
        if before != after:
            reasons.append(f"package {dist} {before or '<absent>'} -> {after or '<absent>'}")
    for key in list(inputs.params) + [k for k in old.params if k not in inputs.params]:
        for dotted, before, after in diff_values(old.params.get(key, MISSING), inputs.params.get(key, MISSING), key):
            reasons.append(f"param {dotted} changed ({format_value(before)} -> {format_value(after)})")
    reasons += _map_changes("dep", old.deps, inputs.deps)
    for out, value in outs.items():
        if value is None:
            reasons.append(f"out {out} missing")
        elif out not in old.outs:
            reasons.append(f"out {out} added to the stage")
        elif old.outs[out] != value:
            reasons.append(f"out {out} changed")
    reasons.extend(f"out {key} removed from the stage" for key in old.outs if key not in outs)
    return reasons


def stage_status(project: Project, spec: StageSpec, cache: HashCache, old: StageLock | None) -> StageStatus:
    inputs = current_inputs(project, spec, cache)
    return StageStatus(spec.name, tuple(stale_reasons(inputs, current_outs(spec, cache), old)))


def compute_status(
    project: Project, cache: HashCache, lock: Mapping[str, StageLock]
) -> dict[str, StageStatus]:
    """Every stage's status in DAG order; a stage below a stale one is stale too."""
    result: dict[str, StageStatus] = {}
    for spec in project.ordered:
        own = stage_status(project, spec, cache, lock.get(spec.name))
        stale_up = [u for u in project.dag.upstream[spec.name] if not result[u].fresh]
        reasons = own.reasons + tuple(f"upstream {u} is stale" for u in stale_up)
        result[spec.name] = StageStatus(spec.name, reasons)
    return result
