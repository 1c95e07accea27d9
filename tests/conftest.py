"""Shared fixtures. Real data lives in ../shared/data beside the checkout (CI lays a
copy there too); set SPATIAL_SHARED_DATA to point elsewhere."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from stages.params_schema import default_params

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("SPATIAL_SHARED_DATA", ROOT.parent / "shared" / "data"))


@pytest.fixture
def toy(tmp_path: Path) -> Path:
    """A fresh copy of the engine's 6-stage toy project (pipeline.testing)."""
    from pipeline.testing import write_toy_project

    return write_toy_project(tmp_path / "toy")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder {SHARED_DATA} not found (set SPATIAL_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def wheelhouse(shared_data: Path) -> Path:
    """The two pinned data wheels (procthor, alfworld), for offline acquire."""
    return shared_data / "wheels"


@pytest.fixture(scope="session")
def ithor_scenes(tmp_path_factory, wheelhouse: Path) -> Path:
    """A data/scenes/ folder of the 120 real iTHOR scenes: the real `acquire` stage,
    run once per session, offline from the `wheelhouse` fixture into a fresh cache."""
    from pipeline.stage import StageContext
    from stages.acquire import run

    root = tmp_path_factory.mktemp("ithor")
    params = {"data": {"source": "ithor", "path": None, "wheelhouse": str(wheelhouse),
                       "cache_dir": str(root / "wheel-cache"), "max_houses": None}}
    run(StageContext(root=root, params=params))
    return root / "data" / "scenes"


@pytest.fixture(scope="session")
def ithor_relations(ithor_scenes: Path) -> Path:
    """A data/relations/ folder made from `ithor_scenes` by the real `extract` stage
    (params.yaml's extract section)."""

    from pipeline.stage import StageContext
    from stages.extract import run

    root = ithor_scenes.parent.parent
    params = default_params()
    run(StageContext(root=root, params={"extract": params["extract"]}))
    return root / "data" / "relations"


@pytest.fixture(scope="session")
def e2e_warm(tmp_path_factory, wheelhouse: Path):
    """The small end-to-end project (tests/support/e2e.py) after one `pipeline run all`,
    built once per session and shared by every xdist worker: copy it, never change it."""
    from tests.support.e2e import session_root, warm_run

    return warm_run(session_root(tmp_path_factory.getbasetemp()), wheelhouse)
