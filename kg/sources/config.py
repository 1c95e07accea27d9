"""The ``data`` params section: where the scenes come from."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from kg.params import setting

SOURCES = ("ithor", "metadata_dir", "procthor")
#: AI2-THOR's default ``gridSize`` (the alfworld layouts' spacing, GetReachablePositions'
#: default): the spacing of a scene whose cells cannot tell it (a lone cell).
THOR_GRID_SIZE = 0.25


@dataclass(frozen=True)
class SourceOptions:
    """What the scene sources take (:meth:`DataConfig.options`: the defaults are the ``data`` section's)."""

    source: str
    #: metadata_dir / procthor: the file or folder to read.
    path: Path | None
    #: local wheel folder tried before the package registry.
    wheelhouse: Path | None
    max_houses: int | None
    grid_size: float
    cache_dir: Path | None
    #: ``data.reachable``: given | derive | derive_all (``kg.sources.metadata_dir.complete_cells``).
    reachable: str


@dataclass(frozen=True)
class DataConfig:
    """The ``data`` section (``options()``: what the scene sources take)."""

    source: str = setting(
        "ithor", "Where scenes come from: ithor (the 120 real iTHOR scenes from the procthor +\n"
        "alfworld wheels), metadata_dir (a folder of AI2-THOR event.metadata JSON\n"
        "dumps), procthor (ProcTHOR house JSON/JSONL).", choices=SOURCES)
    path: str | None = setting(None, "For metadata_dir / procthor: the file or folder to read.", nullable=True)
    wheelhouse: str | None = setting(
        None, "Local folder of wheels to use before the package registry (offline runs).\n"
        "Also honoured: the PIP_FIND_LINKS environment variable.", nullable=True)
    max_houses: int | None = setting(None, "For procthor: at most this many houses (null = all).",
                                     min=1, max=100_000, nullable=True)
    scenes: tuple[str, ...] | None = setting(
        None, "Only these scenes (a list of names, e.g. [FloorPlan1, FloorPlan26]); null = all.\n"
        "Small subsets make quick end-to-end runs (the e2e tests use one).", min_len=1, unique=True, nullable=True)
    grid_size: float = setting(THOR_GRID_SIZE, "Reachable-cell grid size in metres (procthor rasterisation, "
                               "derived cells).", min=0.0, min_open=True, max=5.0)
    reachable: str = setting(
        "given", "Reachable cells of metadata_dir scenes: given (the dump's reachablePositions, else the\n"
        "pinned alfworld layout of an iTHOR FloorPlan, else acquire fails naming the file) |\n"
        "derive (the same, but an approximation from the object boxes instead of failing) |\n"
        "derive_all (every scene, any source, derived: to measure the approximation).\n"
        "README, \"Supported AI2-THOR metadata\".", choices=("given", "derive", "derive_all"))
    cache_dir: str | None = setting(
        None, "Wheel cache folder (null = $SPATIAL_EMBEDDINGS_CACHE, $XDG_CACHE_HOME/spatial-embeddings/wheels\n"
        "or ~/.cache/spatial-embeddings/wheels).", nullable=True)

    def options(self, root: Path) -> SourceOptions:
        """The scene source's options; a relative ``path`` is relative to the project ``root``."""
        path = _opt_path(self.path)
        if path is not None and not path.is_absolute():
            path = root / path
        return SourceOptions(source=self.source, path=path, wheelhouse=_opt_path(self.wheelhouse),
                             max_houses=self.max_houses, grid_size=float(self.grid_size),
                             cache_dir=_opt_path(self.cache_dir), reachable=self.reachable)


def _opt_path(value: str | None) -> Path | None:
    return None if value in (None, "") else Path(str(value)).expanduser()
