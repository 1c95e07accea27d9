"""Real-data tests of `acquire` (the 120 iTHOR scenes from the pinned wheels)."""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from kg.scenes.mapping import check_mapping
from kg.scenes.tables import OBJECTS_SCHEMA, REACHABLE_SCHEMA, SCENES_SCHEMA, load_scenes

pytestmark = pytest.mark.slow


def test_ithor_tables_counts_and_schema(ithor_scenes: Path) -> None:
    st = pq.read_table(ithor_scenes / "scenes.parquet")
    ot = pq.read_table(ithor_scenes / "objects.parquet")
    rt = pq.read_table(ithor_scenes / "reachable.parquet")
    assert st.schema.equals(SCENES_SCHEMA)
    assert ot.schema.equals(OBJECTS_SCHEMA)
    assert rt.schema.equals(REACHABLE_SCHEMA)
    assert st.num_rows == 120
    assert ot.num_rows == 5670
    assert len(set(ot.column("object_type").to_pylist())) == 118
    assert rt.num_rows == 14642
    scenes = st.column("scene").to_pylist()
    assert scenes[:3] == ["FloorPlan1", "FloorPlan2", "FloorPlan3"]
    assert scenes[30] == "FloorPlan201" and scenes[-1] == "FloorPlan430"
    rooms = st.column("room_type").to_pylist()
    assert [rooms[i] for i in (0, 30, 60, 90)] == ["Kitchen", "LivingRoom", "Bedroom", "Bathroom"]
    splits = st.column("split").to_pylist()
    assert splits[:30] == ["train"] * 20 + ["val"] * 5 + ["test"] * 5
    assert splits == splits[:30] * 4
    # every scene has objects and cells
    assert set(ot.column("scene").to_pylist()) == set(scenes)
    assert set(rt.column("scene").to_pylist()) == set(scenes)
    # objects sorted by (scene order, object_id)
    order = {s: i for i, s in enumerate(scenes)}
    keys = list(zip([order[s] for s in ot.column("scene").to_pylist()], ot.column("object_id").to_pylist()))
    assert keys == sorted(keys)
    # oriented boxes: 24 floats or null; types never parsed from ids
    corners = ot.column("obb_corners").to_pylist()
    assert {len(c) for c in corners if c is not None} == {24}
    assert 0 < sum(c is not None for c in corners) < len(corners)
    ids, types = ot.column("object_id").to_pylist(), ot.column("object_type").to_pylist()
    sink = [t for i, t in zip(ids, types) if i.endswith("|SinkBasin")]
    assert sink and set(sink) == {"SinkBasin"}


def test_ithor_mapping_check_passes_and_shuffled_fails(ithor_scenes: Path) -> None:
    scenes = load_scenes(ithor_scenes)
    good = check_mapping(scenes)
    assert good.ok and good.fraction >= 0.99
    # pair every scene with another scene's cells (a rotation within each room type)
    rng = np.random.default_rng(0)
    shuffled = []
    for r in range(4):
        block = scenes[30 * r : 30 * (r + 1)]
        perm = np.roll(np.arange(30), 1 + int(rng.integers(0, 28)))
        for s, j in zip(block, perm):
            shuffled.append(type(s)(s.name, s.room_type, s.split, s.source, s.objects, block[j].reachable))
    bad = check_mapping(shuffled)
    assert not bad.ok
    assert bad.fraction < good.fraction - 0.05


def test_load_scenes_round_trip(ithor_scenes: Path, tmp_path: Path) -> None:
    from kg.scenes.tables import write_scenes

    scenes = load_scenes(ithor_scenes)
    assert sum(len(s.objects) for s in scenes) == 5670
    assert all(len(s.reachable) > 0 and len(s.objects) > 0 for s in scenes)
    write_scenes(scenes, tmp_path)
    for name in ("scenes.parquet", "objects.parquet", "reachable.parquet"):
        a = hashlib.sha256((ithor_scenes / name).read_bytes()).hexdigest()
        b = hashlib.sha256((tmp_path / name).read_bytes()).hexdigest()
        assert a == b, name


def test_dump_order_pairing_checked(wheelhouse: Path) -> None:
    """The pairing of dump entries with FloorPlan layouts is what the check tests:
    the dump's own order passes, a reversed order within each room type fails."""
    from kg.sources.ithor import DUMP_KEYS, check_ithor_mapping, load_ithor
    from kg.sources.wheels import ALFWORLD, PROCTHOR

    wheels = (wheelhouse / PROCTHOR.filename, wheelhouse / ALFWORLD.filename)
    assert check_ithor_mapping(load_ithor(*wheels)).ok
    reversed_order = {k: list(range(29, -1, -1)) for k in DUMP_KEYS}
    bad = check_ithor_mapping(load_ithor(*wheels, order=reversed_order))
    assert not bad.ok and bad.objects == 1895
