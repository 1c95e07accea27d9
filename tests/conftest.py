"""Shared fixtures. Real data lives in ../shared/data beside the checkout (CI lays a
copy there too); set SPATIAL_SHARED_DATA to point elsewhere."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("SPATIAL_SHARED_DATA", ROOT.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder {SHARED_DATA} not found (set SPATIAL_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def wheelhouse(shared_data: Path) -> Path:
    """The two pinned data wheels (procthor, alfworld), for offline acquire."""
    return shared_data / "wheels"
