"""Finding and loading a project: root folder, stage list, DAG and effective params.

The root is the nearest folder (from the working directory up) holding both
``params.yaml`` and ``pyproject.toml``. The engine's table in that pyproject.toml::

    [tool.pipeline]
    stages = "stages.registry:STAGES"          # the stage list (module:attribute), required
    packages = ["stages", "kg"]                # the project's own code (default: packages in the root)
    commands = ["kg.cli:inspect"]              # click commands added to `pipeline` (module:attribute)
    untracked-packages = ["tqdm"]              # third-party imports whose version never changes a result
    params-schema = "stages.params_schema:SCHEMA"   # a pipeline.schema.Section checked before any stage runs

The stage list is imported with the root first on ``sys.path``.
"""
from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.codedeps import CodeIndex, PackageVersions
from pipeline.dag import Dag, build_dag
from pipeline.errors import ProjectError
from pipeline.params import apply_overrides, check_params, load_params, stage_param_values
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
    #: The engine's [tool.pipeline] table.
    config: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
    #: Derives each stage's code from its imports (None: built on first use, uncached).
    code_index: CodeIndex | None = field(default=None, compare=False, repr=False)
    #: Installed versions of the third-party packages stage code imports.
    package_versions: PackageVersions | None = field(default=None, compare=False, repr=False)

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
        import difflib

        close = difflib.get_close_matches(name, self.dag.order, n=2, cutoff=0.6)
        hint = f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""
        raise ProjectError(f"no stage named {name!r}{hint}; the stages are: {', '.join(self.dag.order)}")

    @property
    def code(self) -> CodeIndex:
        if self.code_index is None:
            object.__setattr__(self, "code_index", CodeIndex(self.root, None, own_packages(self.config)))
        assert self.code_index is not None
        return self.code_index

    @property
    def packages(self) -> PackageVersions:
        if self.package_versions is None:
            object.__setattr__(self, "package_versions", PackageVersions(None))
        assert self.package_versions is not None
        return self.package_versions

    @property
    def untracked_packages(self) -> frozenset[str]:
        return frozenset(str(p).lower() for p in self.config.get("untracked-packages", ()))

    def save_caches(self) -> None:
        """Persist the stat-keyed caches (an optimisation: a read-only disk skips it)."""
        self.parse_cache.save()
        self.code.save()
        self.packages.save()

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


def engine_config(root: Path, cache: ParseCache = NO_CACHE) -> dict[str, Any]:
    """The [tool.pipeline] table of the project's pyproject.toml, checked."""
    path = root / "pyproject.toml"
    try:
        data = cache.load(path, lambda text: _parse_toml(path, text))
    except UnicodeDecodeError as exc:
        raise ProjectError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    config = data.get("tool", {}).get("pipeline", {})
    ref = config.get("stages")
    if not isinstance(ref, str) or ":" not in ref:
        raise ProjectError(f'{path}: [tool.pipeline] stages = "module:attribute" is missing or malformed (got {ref!r})')
    schema_ref = config.get("params-schema")
    if schema_ref is not None and (not isinstance(schema_ref, str) or ":" not in schema_ref):
        raise ProjectError(f'{path}: [tool.pipeline] params-schema must be "module:attribute" (got {schema_ref!r})')
    for key in ("packages", "commands", "untracked-packages"):
        value = config.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
            raise ProjectError(f"{path}: [tool.pipeline] {key} must be a list of strings (got {value!r})")
    for ref in config.get("commands", []):
        if ":" not in ref:
            raise ProjectError(f'{path}: [tool.pipeline] commands entry {ref!r} must be "module:attribute"')
    return dict(config)


def _schema_files(root: Path, config: dict[str, Any], code: CodeIndex) -> list[Path]:
    """params.yaml, the schema's module with the project files it imports (a schema may
    be derived from the project's config classes) and the schema language: what a
    schema check depends on (empty when the module is not a file in the root: always
    checked)."""
    module = str(config["params-schema"]).partition(":")[0]
    path = root.joinpath(*module.split("."))
    source = path.with_suffix(".py") if path.with_suffix(".py").is_file() else path / "__init__.py"
    if not source.is_file():
        return []
    imported = [Path(p) for _, p in code.closure(module).files]
    return [root / PARAMS_FILE, source, *imported, Path(__file__).with_name("schema.py")]


def own_packages(config: dict[str, Any]) -> tuple[str, ...] | None:
    packages = config.get("packages")
    return tuple(packages) if packages else None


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
    return _attribute(module, module_name, attr, what)


def _attribute(module: Any, module_name: str, attr: str, what: str) -> Any:
    try:
        return getattr(module, attr)
    except AttributeError:
        raise ProjectError(f"{what}: module {module_name!r} has no attribute {attr!r}") from None


def import_installed(ref: str, what: str) -> Any:
    """The object ``module:attribute`` names, imported from the installed packages."""
    module_name, _, attr = ref.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ProjectError(f"{what}: cannot import module {module_name!r} ({exc})") from exc
    return _attribute(module, module_name, attr, what)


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
    config = engine_config(root, cache)
    ref = str(config["stages"])
    stages = import_ref(ref, root, f"{root / 'pyproject.toml'} [tool.pipeline] stages")
    try:
        stages = tuple(stages)
    except TypeError:
        raise ProjectError(f"{ref} must be a list of StageSpec, got {type(stages).__name__}") from None
    dag = build_dag(stages)
    params = apply_overrides(load_params(root / PARAMS_FILE, cache), overrides, source=str(root / PARAMS_FILE),
                             check_kinds=not config.get("params-schema"))
    state = root / STATE_DIR
    code_index = CodeIndex(root, state / "codedeps.json", own_packages(config))
    schema_files = _schema_files(root, config, code_index) if config.get("params-schema") else []
    if schema_files and not overrides and cache.checked("params-schema", schema_files):
        pass  # this params.yaml was checked against this schema before: nothing to import
    elif config.get("params-schema"):
        ref = str(config["params-schema"])
        schema = import_ref(ref, root, f"{root / 'pyproject.toml'} [tool.pipeline] params-schema")
        from pipeline.schema import Section

        if not isinstance(schema, Section):
            raise ProjectError(f"{ref} must be a pipeline.schema.Section, got {type(schema).__name__}")
        check_params(params, schema, overrides, source=str(root / PARAMS_FILE))
        if schema_files and not overrides:
            cache.record_check("params-schema", schema_files)
    for spec in stages:  # a declared param missing from params.yaml is a load-time error
        stage_param_values(params, spec.params, spec.name, source=str(root / PARAMS_FILE))
    from pipeline.logs import SHOWN_LOGGERS

    SHOWN_LOGGERS.update(own_packages(config) or ())
    # The code caches are read even on a dry run; only the commands that may write call save_caches().
    return Project(
        root=root, stages=stages, dag=dag, params=params, overrides=tuple(overrides), parse_cache=cache,
        config=config,
        code_index=code_index,
        package_versions=PackageVersions(state / "packages.json"),
    )
