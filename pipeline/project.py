"""Finding and loading a project: root folder, stage list, DAG and effective params.

The root is the nearest folder (from the working directory up) holding both
``params.yaml`` and ``pyproject.toml``. The stage list is named by
``[tool.pipeline] stages = "module:attribute"`` in that pyproject.toml and imported
with the root first on ``sys.path``.
"""
from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.dag import Dag, build_dag
from pipeline.errors import ProjectError
from pipeline.params import apply_overrides, load_params, stage_param_values
from pipeline.parsecache import NO_CACHE, ParseCache
from pipeline.stage import StageSpec

PARAMS_FILE = "params.yaml"
LOCK_FILE = "pipeline.lock"
STATE_DIR = ".pipeline"


@dataclass(frozen=True)
class Project:
    root: Path
    stages: tuple[StageSpec, ...]
    dag: Dag
    #: params.yaml with the -P overrides applied.
    params: dict[str, Any]
    #: The overrides as given ("key=value"), for messages.
    overrides: tuple[str, ...] = ()
    #: Parsed params.yaml / pipeline.lock / pyproject.toml by stat (NO_CACHE: parse every time).
    parse_cache: ParseCache = field(default=NO_CACHE, compare=False, repr=False)

    @property
    def lock_path(self) -> Path:
        return self.root / LOCK_FILE

    @property
    def state_dir(self) -> Path:
        return self.root / STATE_DIR

    @property
    def params_path(self) -> Path:
        return self.root / PARAMS_FILE

    def stage(self, name: str) -> StageSpec:
        for spec in self.stages:
            if spec.name == name:
                return spec
        raise ProjectError(f"no stage named {name!r}; the stages are: {', '.join(self.dag.order)}")

    @property
    def ordered(self) -> list[StageSpec]:
        by_name = {s.name: s for s in self.stages}
        return [by_name[n] for n in self.dag.order]


def find_root(start: Path | None = None) -> Path:
    here = (start or Path.cwd()).resolve()
    for folder in (here, *here.parents):
        if (folder / PARAMS_FILE).is_file() and (folder / "pyproject.toml").is_file():
            return folder
    raise ProjectError(
        f"no project found: neither {here} nor a folder above it holds both {PARAMS_FILE} and "
        "pyproject.toml (use --project DIR)"
    )


def _parse_toml(path: Path, text: str) -> dict[str, Any]:
    import tomllib

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProjectError(f"{path}: invalid TOML: {exc}") from exc
    # Only the engine's own table is kept (and cached).
    return {"tool": {"pipeline": data.get("tool", {}).get("pipeline", {})}}


def stage_list_ref(root: Path, cache: ParseCache = NO_CACHE) -> str:
    path = root / "pyproject.toml"
    data = cache.load(path, lambda text: _parse_toml(path, text))
    ref = data.get("tool", {}).get("pipeline", {}).get("stages")
    if not isinstance(ref, str) or ":" not in ref:
        raise ProjectError(f'{path}: [tool.pipeline] stages = "module:attribute" is missing or malformed (got {ref!r})')
    return ref


def _purge_foreign_modules(top: str, root: Path) -> None:
    """Forget an already imported package ``top`` that lives outside ``root``.

    Lets one process load several projects whose stage packages share a name
    (tests do), and makes the project's own copy win over an installed one.
    """
    mod = sys.modules.get(top)
    if mod is None:
        return
    files = [getattr(mod, "__file__", None)] + list(getattr(mod, "__path__", []) or [])
    if any(f and Path(f).resolve().is_relative_to(root) for f in files):
        return
    for name in [m for m in sys.modules if m == top or m.startswith(top + ".")]:
        del sys.modules[name]


def import_ref(ref: str, root: Path, what: str) -> Any:
    module_name, _, attr = ref.partition(":")
    root_str = str(root)
    if root_str not in sys.path:
        sys.path.insert(0, root_str)
    _purge_foreign_modules(module_name.split(".")[0], root)
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        raise ProjectError(f"{what}: cannot import module {module_name!r} ({exc})") from exc
    try:
        return getattr(module, attr)
    except AttributeError:
        raise ProjectError(f"{what}: module {module_name!r} has no attribute {attr!r}") from None


def load_project(
    root: Path | str | None = None, overrides: Sequence[str] = (), use_parse_cache: bool = False
) -> Project:
    """Load the project at ``root`` (default: found from the working directory).

    ``use_parse_cache`` keeps parsed YAML/TOML in ``.pipeline/parsed.json`` (the CLI's
    fast no-op path); saved by :meth:`Project.save_caches`.
    """
    root = find_root() if root is None else Path(root).resolve()
    if not (root / PARAMS_FILE).is_file() or not (root / "pyproject.toml").is_file():
        raise ProjectError(f"{root} is not a project: it needs {PARAMS_FILE} and pyproject.toml")
    cache = ParseCache(root / STATE_DIR / "parsed.json") if use_parse_cache else NO_CACHE
    ref = stage_list_ref(root, cache)
    stages = import_ref(ref, root, f"{root / 'pyproject.toml'} [tool.pipeline] stages")
    try:
        stages = tuple(stages)
    except TypeError:
        raise ProjectError(f"{ref} must be a list of StageSpec, got {type(stages).__name__}") from None
    dag = build_dag(stages)
    params = apply_overrides(load_params(root / PARAMS_FILE, cache), overrides, source=str(root / PARAMS_FILE))
    for spec in stages:  # a declared param missing from params.yaml is a load-time error
        stage_param_values(params, spec.params, spec.name, source=str(root / PARAMS_FILE))
    return Project(root=root, stages=stages, dag=dag, params=params, overrides=tuple(overrides), parse_cache=cache)
