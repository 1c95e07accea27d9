"""One interface over every scene source (param ``data.source``)."""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from kg.errors import InputError
from kg.scenes.mapping import MappingCheck
from kg.scenes.model import Scene
from kg.sources.config import SOURCES, SourceOptions


@dataclass(frozen=True)
class SourceResult:
    scenes: list[Scene]
    #: geometric check of the scene <-> layout pairing (iTHOR only).
    mapping: MappingCheck | None = None
    #: wheels used: filename -> sha256.
    wheels: dict[str, str] | None = None
    #: scene -> the file it was read from (for error messages).
    files: dict[str, str] = field(default_factory=dict)
    #: scene -> where its reachable cells come from (dump, alfworld layout, derived, ...).
    reachable_origin: dict[str, str] = field(default_factory=dict)
    #: scene -> why it was left out (its cells could not be derived).
    skipped: dict[str, str] = field(default_factory=dict)


class SourceError(InputError):
    """A source that cannot be used as the params name it (unknown source, missing
    path, a scene pairing that fails its check)."""


def load_source(opts: SourceOptions) -> SourceResult:
    """Scenes from the source named by ``opts.source``; with ``reachable=derive_all``
    every scene's cells are derived from its objects instead."""
    from kg.sources.metadata_dir import REACHABLE_MODES

    if opts.reachable not in REACHABLE_MODES:
        raise SourceError(f"unknown data.reachable {opts.reachable!r} (expected one of {', '.join(REACHABLE_MODES)})")
    result = _load(opts)
    if opts.reachable == "derive_all" and opts.source != "metadata_dir":
        result = _derive_all(result, opts.grid_size)
    return result


def _derive_all(result: SourceResult, grid_size: float) -> SourceResult:
    from kg.scenes.sanity import box_outliers
    from kg.scenes.validation import validate_scene
    from kg.sources.derived_cells import DERIVED_ORIGIN, all_skipped_error, derive_or_skip

    for s in result.scenes:
        validate_scene(s, file=result.files.get(s.name))
    ignore: dict[str, set[str]] = {}
    for b in box_outliers(result.scenes):
        ignore.setdefault(b.scene, set()).add(b.object_id)
    skipped: dict[str, str] = {}
    scenes = []
    for s in result.scenes:
        cells = derive_or_skip(s.objects, skipped, scene=s.name, ignore=ignore.get(s.name, set()),
                               grid_size=grid_size, file=result.files.get(s.name))
        if cells is not None:
            scenes.append(replace(s, reachable=cells, grid_size=grid_size))
    if not scenes and skipped:
        raise all_skipped_error(skipped)
    return replace(result, scenes=scenes, reachable_origin={s.name: DERIVED_ORIGIN for s in scenes},
                   skipped=skipped)


def _load(opts: SourceOptions) -> SourceResult:
    if opts.source == "ithor":
        from kg.sources.ithor import WHEELS, check_ithor_mapping, load_ithor
        from kg.sources.wheels import fetch_wheel

        paths = [fetch_wheel(w, cache_dir=opts.cache_dir, wheelhouse=opts.wheelhouse) for w in WHEELS]
        scenes = load_ithor(paths[0], paths[1])
        check = check_ithor_mapping(scenes)
        if not check.ok:
            raise SourceError(
                f"iTHOR scene mapping failed the geometric check: only {check.near}/{check.objects} "
                f"({check.fraction:.2%}) pickupable objects within {check.radius} m of a reachable cell "
                f"(need {check.min_fraction:.0%})"
            )
        from kg.sources.ithor import METADATA_MEMBER
        from kg.sources.layouts import LAYOUT_ORIGIN

        return SourceResult(
            scenes, check, {w.filename: w.sha256 for w in WHEELS},
            files={s.name: f"{paths[0].name}!{METADATA_MEMBER}" for s in scenes},
            reachable_origin={s.name: LAYOUT_ORIGIN for s in scenes},
        )
    if opts.source == "metadata_dir":
        from kg.sources.metadata_dir import complete_cells, load_metadata_dir
        from kg.sources.wheels import ALFWORLD, fetch_wheel

        if opts.path is None:
            raise SourceError("data.source=metadata_dir needs data.path (a folder of event.metadata JSON files)")
        dumps = load_metadata_dir(Path(opts.path))
        used: dict[str, str] = {}

        def alfworld() -> Path:
            used[ALFWORLD.filename] = ALFWORLD.sha256
            return fetch_wheel(ALFWORLD, cache_dir=opts.cache_dir, wheelhouse=opts.wheelhouse)

        scenes, origin, skipped = complete_cells(dumps, opts.reachable, alfworld, grid_size=opts.grid_size)
        return SourceResult(scenes, None, used or None, files={d.scene.name: str(d.file) for d in dumps},
                            reachable_origin=origin, skipped=skipped)
    if opts.source == "procthor":
        from kg.sources.procthor import load_procthor
        from kg.sources.wheels import PROCTHOR, fetch_wheel

        if opts.path is None:
            raise SourceError("data.source=procthor needs data.path (a house JSON/JSONL[.gz] file or folder)")
        wheel = fetch_wheel(PROCTHOR, cache_dir=opts.cache_dir, wheelhouse=opts.wheelhouse)
        scenes = load_procthor(Path(opts.path), wheel, max_houses=opts.max_houses, grid_size=opts.grid_size)
        return SourceResult(scenes, None, {PROCTHOR.filename: PROCTHOR.sha256},
                            files={s.name: str(opts.path) for s in scenes},
                            reachable_origin={s.name: "floor polygon" for s in scenes})
    raise SourceError(f"unknown data.source {opts.source!r} (expected one of {', '.join(SOURCES)})")
