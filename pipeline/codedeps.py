"""A stage's code, derived from its imports rather than listed by hand.

The closure of a stage is found statically: its entry module is parsed with
:mod:`ast` (never imported), and every import in it -- at module level, inside
functions, under ``if`` -- and every ``importlib.import_module("literal")`` (or of a module-level string
constant) is followed into the project's own packages, transitively. The closure holds each
followed module's file and the ``__init__.py`` of every package on the way (they
run on import). Imports of other top-level modules are third-party or standard
library; the third-party ones are reported so that their versions can be recorded.

Own packages are the top-level packages found in the project root (a folder with
``__init__.py``, or a ``.py`` file), or, when ``[tool.pipeline] packages`` names
them, those (found in the root first, else where Python would import them from:
an installed project). The engine's own package is never part of a stage's code.

Trade-offs, stated:
- Static, so an import built from a non-literal string is not seen; a stage can
  name such files in ``StageSpec.code``.
- It over-approximates: an import under ``if TYPE_CHECKING:`` or in a function the
  stage never calls still counts (a needless rerun, never a missed one).
- Parsing is cached per file by (size, mtime_ns, inode) in ``.pipeline/codedeps.json``
  with the racy-timestamp rule of :mod:`pipeline.hashing`; the no-op path stats
  each file and parses nothing.
"""
from __future__ import annotations

import ast
import os
import sys
import time
from dataclasses import dataclass
from importlib import util as importlib_util
from pathlib import Path

from pipeline.hashing import RACY_NS, is_int, is_stat, is_strings, load_cache_file, save_cache_file

#: Bump when what the parser extracts changes: older caches are then ignored.
CACHE_VERSION = 3
ENGINE_PACKAGE = "pipeline"
_IMPORT_FUNCS = {"import_module", "__import__"}


@dataclass(frozen=True)
class Closure:
    #: own source files: lock key (``pkg/sub/mod.py``) -> absolute path, sorted by key.
    files: tuple[tuple[str, str], ...]
    #: third-party top-level modules imported anywhere in the closure, sorted.
    external: tuple[str, ...]


def module_imports(tree: ast.AST, module: str, is_package: bool) -> list[str]:
    """Absolute names of every module ``tree`` may import (``from a import b``
    yields ``a`` and the candidate submodule ``a.b``)."""
    found: list[str] = []
    package = module if is_package else module.rpartition(".")[0]
    # import_module(NAME) with NAME a module-level string constant counts as a literal.
    constants: dict[str, str] = {}
    for stmt in getattr(tree, "body", []):
        targets = stmt.targets if isinstance(stmt, ast.Assign) else [getattr(stmt, "target", None)]
        value = getattr(stmt, "value", None)
        if isinstance(value, ast.Constant) and isinstance(value.value, str):
            constants.update((t.id, value.value) for t in targets if isinstance(t, ast.Name))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.extend(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".") if package else []
                keep = len(parts) - (node.level - 1)
                if keep < 0:
                    continue
                base = ".".join(parts[:keep])
                target = f"{base}.{node.module}" if node.module and base else (node.module or base)
            else:
                target = node.module or ""
            if not target:
                continue
            found.append(target)
            found.extend(f"{target}.{alias.name}" for alias in node.names if alias.name != "*")
        elif isinstance(node, ast.Call) and node.args:
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""
            first = node.args[0]
            if name in _IMPORT_FUNCS and isinstance(first, ast.Constant) and isinstance(first.value, str):
                found.append(first.value)
            elif name in _IMPORT_FUNCS and isinstance(first, ast.Name) and first.id in constants:
                found.append(constants[first.id])
    return found


def _folder_mtime(folder: str) -> int:
    """A folder's mtime_ns, or -1 when there is none (a candidate package that does not exist)."""
    try:
        return os.stat(folder).st_mtime_ns
    except OSError:
        return -1


def _is_parse_entry(value: object) -> bool:
    """A cached parse: (size, mtime_ns, inode, imported modules)."""
    return isinstance(value, list) and len(value) == 4 and is_stat(value[:3]) and is_strings(value[3])


def _is_closure_entry(value: object) -> bool:
    """A remembered closure: the files it read with their stat, its external modules, its folders."""
    if not isinstance(value, dict) or not isinstance(value.get("root"), str) or not is_strings(value.get("external")):
        return False
    files, dirs = value.get("files"), value.get("dirs")
    return (isinstance(files, list) and isinstance(dirs, list)
            and all(isinstance(f, list) and len(f) == 5 and is_strings(f[:2]) and is_stat(f[2:]) for f in files)
            and all(isinstance(d, list) and len(d) == 2 and isinstance(d[0], str) and is_int(d[1]) for d in dirs))


def _is_provider(value: object) -> bool:
    """A module's distribution and version, or None (not installed as a distribution)."""
    return value is None or (is_strings(value) and len(value) == 2)


class CodeIndex:
    """Closures of modules of the project at ``root``; parse results cached by stat."""

    def __init__(self, root: Path, cache_file: Path | None = None, packages: tuple[str, ...] | None = None):
        self.root = root
        self.cache_file = cache_file
        self.declared = packages
        self._entries: dict[str, list[object]] = {}
        self._dirty = False
        self._bases: dict[str, Path | None] = {}
        self._resolved: dict[str, tuple[str, Path, bool] | None] = {}
        self._closures: dict[str, Closure] = {}
        self._parsed: dict[str, list[str]] = {}
        self._listings: dict[str, frozenset[str]] = {}
        #: the folders the current closure walk listed (its memo depends on them).
        self._walk_dirs: set[str] = set()
        #: file -> hash, once per process (code does not change while a command runs).
        self.file_hashes: dict[str, str | None] = {}
        cached = load_cache_file(cache_file, CACHE_VERSION, {"files": _is_parse_entry, "closures": _is_closure_entry})
        self._entries = cached.get("files", {})
        self._closure_memo: dict[str, object] = cached.get("closures", {})

    # -- locating modules ----------------------------------------------------------
    def _base(self, top: str) -> Path | None:
        """The folder holding top-level package ``top`` (or module ``top.py``), if it is ours."""
        if top in self._bases:
            return self._bases[top]
        base: Path | None = None
        if top != ENGINE_PACKAGE and (self.declared is None or top in self.declared):
            if (self.root / top / "__init__.py").is_file() or (self.root / f"{top}.py").is_file():
                base = self.root
            elif self.declared is not None:
                spec = importlib_util.find_spec(top)
                if spec is not None and spec.submodule_search_locations:
                    base = Path(next(iter(spec.submodule_search_locations))).parent
                elif spec is not None and spec.origin:
                    base = Path(spec.origin).parent
        self._bases[top] = base
        return base

    def resolve(self, module: str) -> tuple[str, Path, bool] | None:
        """(lock key, file, is_package) of an own module, or None when it is not ours."""
        if module in self._resolved:
            return self._resolved[module]
        parts = module.split(".")
        base = self._base(parts[0])
        found: tuple[str, Path, bool] | None = None
        if base is not None:
            parent = os.path.join(str(base), *parts[:-1])
            names = self._listing(parent)
            rel = "/".join(parts)
            if parts[-1] in names and "__init__.py" in self._listing(os.path.join(parent, parts[-1])):
                found = (rel + "/__init__.py", Path(parent, parts[-1], "__init__.py"), True)
            elif parts[-1] + ".py" in names:
                found = (rel + ".py", Path(parent, parts[-1] + ".py"), False)
        self._resolved[module] = found
        return found

    def _listing(self, folder: str) -> frozenset[str]:
        """The names in a folder, read once per process (one scandir instead of a stat
        per candidate module)."""
        self._walk_dirs.add(folder)
        names = self._listings.get(folder)
        if names is None:
            try:
                names = frozenset(os.listdir(folder))
            except OSError:
                names = frozenset()
            self._listings[folder] = names
        return names

    def data_file(self, rel: str) -> Path:
        """Where a declared data file (``kg/data/types.txt``) is: in the root or its installed package."""
        top = rel.split("/", 1)[0]
        base = self._base(top)
        return (base if base is not None else self.root) / rel

    def is_own(self, top: str) -> bool:
        return self._base(top) is not None

    # -- parsing -------------------------------------------------------------------
    def _imports_of(self, module: str, path: Path, is_package: bool) -> list[str]:
        key = str(path)
        if key in self._parsed:  # stat each file once per process, not once per stage
            return self._parsed[key]
        found = self._imports_from_disk(module, path, is_package)
        self._parsed[key] = found
        return found

    def _imports_from_disk(self, module: str, path: Path, is_package: bool) -> list[str]:
        key = str(path)
        st = path.stat()
        signature = [st.st_size, st.st_mtime_ns, st.st_ino]
        cached = self._entries.get(key)
        if cached is not None and cached[:3] == signature:
            return [str(m) for m in cached[3]]  # type: ignore[attr-defined]
        now = time.time_ns()
        try:
            tree = ast.parse(path.read_bytes(), filename=str(path))
        except SyntaxError:
            # The stage will fail on import with Python's own message; hash the file anyway.
            return []
        found = sorted(set(module_imports(tree, module, is_package)))
        if now - st.st_mtime_ns >= RACY_NS:
            self._entries[key] = [*signature, found]
            self._dirty = True
        return found

    def closure(self, module: str) -> Closure:
        """The own files and third-party modules that importing ``module`` can reach."""
        if module in self._closures:
            return self._closures[module]
        remembered = self._remembered(module)
        if remembered is not None:
            self._closures[module] = remembered
            return remembered
        self._walk_dirs = set()
        files: dict[str, str] = {}
        external: set[str] = set()
        seen: set[str] = set()
        stack = [module]
        while stack:
            name = stack.pop()
            if name in seen:
                continue
            seen.add(name)
            parts = name.split(".")
            # Importing a.b.c runs a/__init__.py and a/b/__init__.py first.
            for i in range(1, len(parts)):
                parent = ".".join(parts[:i])
                if parent not in seen:
                    stack.append(parent)
            hit = self.resolve(name)
            if hit is None:
                top = parts[0]
                if not self.is_own(top) and top != ENGINE_PACKAGE and top not in sys.stdlib_module_names \
                        and top != "__future__":
                    external.add(top)
                continue
            key, path, is_package = hit
            files[key] = str(path)
            stack.extend(self._imports_of(name, path, is_package))
        result = Closure(files=tuple(sorted(files.items())), external=tuple(sorted(external)))
        self._closures[module] = result
        self._remember(module, result, sorted(self._walk_dirs))
        return result

    # -- whole closures, remembered by the stat of every file and folder they read ----
    def _remembered(self, module: str) -> Closure | None:
        entry = self._closure_memo.get(module)
        # A state folder copied with its project must not vouch for the original's files.
        if not isinstance(entry, dict) or entry.get("root") != str(self.root):
            return None
        try:
            for _key, path, *signature in entry["files"]:
                st = os.stat(path)
                if [st.st_size, st.st_mtime_ns, st.st_ino] != signature:
                    return None
            for folder, mtime in entry["dirs"]:  # a module added or removed changes what resolves
                if _folder_mtime(folder) != mtime:
                    return None
            return Closure(files=tuple((k, p) for k, p, *_ in entry["files"]), external=tuple(entry["external"]))
        except (OSError, ValueError, TypeError, KeyError):
            return None

    def _remember(self, module: str, closure: Closure, folders: list[str]) -> None:
        now = time.time_ns()
        try:
            files = []
            for key, path in closure.files:
                st = os.stat(path)
                if now - st.st_mtime_ns < RACY_NS:
                    return  # just written: walk again next time
                files.append([key, path, st.st_size, st.st_mtime_ns, st.st_ino])
            dirs = [[folder, _folder_mtime(folder)] for folder in folders]
        except OSError:
            return
        self._closure_memo[module] = {"root": str(self.root), "files": files, "external": list(closure.external),
                                      "dirs": dirs}
        self._dirty = True

    def save(self) -> None:
        """Persist the parse cache; a read-only or full disk only costs the next run a re-parse."""
        if not self._dirty or self.cache_file is None:
            return
        self._dirty = False
        live = {k: v for k, v in self._entries.items() if os.path.exists(k)}
        save_cache_file(self.cache_file, {"version": CACHE_VERSION, "files": live, "closures": self._closure_memo})


class PackageVersions:
    """Installed versions of the distributions providing top-level modules.

    Looking up which distribution provides a module costs ~0.4 s (every installed
    distribution's file list is read), so the answer is cached in
    ``.pipeline/packages.json`` keyed by the (path, mtime_ns) of every site-packages
    folder on ``sys.path``: installing, upgrading or removing a package adds or
    removes a ``*.dist-info`` entry there, which changes the folder's mtime.
    """

    def __init__(self, cache_file: Path | None = None):
        self.cache_file = cache_file
        self._key = self._environment_key()
        self._modules: dict[str, list[str] | None] = {}
        self._dirty = False
        self._modules = load_cache_file(cache_file, CACHE_VERSION, {"modules": _is_provider}, key=self._key
                                        ).get("modules", {})

    @staticmethod
    def _environment_key() -> list[list[object]]:
        key: list[list[object]] = []
        for entry in sys.path:
            if not entry.endswith(("site-packages", "dist-packages")):
                continue
            try:
                key.append([entry, os.stat(entry or ".").st_mtime_ns])
            except OSError:
                continue
        return key

    def versions(self, modules: tuple[str, ...]) -> dict[str, str]:
        """distribution name -> version for the modules installed as distributions."""
        missing = [m for m in modules if m not in self._modules]
        if missing:
            from importlib import metadata

            providers = metadata.packages_distributions()
            for module in missing:
                dists = providers.get(module) or []
                entry: list[str] | None = None
                if dists:
                    try:
                        entry = [dists[0], metadata.version(dists[0])]
                    except metadata.PackageNotFoundError:
                        entry = None
                self._modules[module] = entry
            self._dirty = True
        out: dict[str, str] = {}
        for module in modules:
            found = self._modules.get(module)
            if found:
                out[found[0]] = found[1]
        return dict(sorted(out.items()))

    def save(self) -> None:
        if not self._dirty or self.cache_file is None:
            return
        self._dirty = False
        save_cache_file(self.cache_file, {"version": CACHE_VERSION, "key": self._key, "modules": self._modules})
