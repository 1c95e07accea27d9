"""ctx.imap (results streamed in item order, a bounded window) and the visibility
table written scene by scene: the same bytes as writing the whole table at once."""
from __future__ import annotations

import threading
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from kg.errors import InputError
from nav_eval.sight.camera import CameraSpec
from nav_eval.sight.table import (
    SightParams,
    cast_scenes,
    summary_from_best,
    visibility_summary,
    visibility_table,
    write_visibility,
)
from pipeline.executor import ExecutorError
from pipeline.stage import StageContext
from tests.support.mapped import dies_on, fails_on, scaled

#: Items started by :func:`recorded`, in this process (threads of the local executor).
STARTED: list[int] = []
_lock = threading.Lock()


def recorded(item: int, *, factor: int) -> int:
    with _lock:
        STARTED.append(item)
    return scaled(item, factor=factor, delay=0.02)


def context(tmp_path: Path) -> StageContext:
    return StageContext(tmp_path, {}, {})


@pytest.mark.parametrize("workers,processes", [(1, False), (3, False), (2, True)])
def test_imap_streams_results_in_item_order(tmp_path, workers, processes):
    stream = context(tmp_path).imap(scaled, range(9), shared={"factor": 3, "delay": 0.05}, workers=workers,
                                    processes=processes)
    assert not isinstance(stream, list)
    assert list(stream) == [3 * i for i in range(9)]


def test_imap_keeps_at_most_window_items_ahead(tmp_path):
    STARTED.clear()
    stream = context(tmp_path).imap(recorded, range(20), shared={"factor": 2}, workers=2, window=3)
    for i, value in enumerate(stream):
        assert value == 2 * i
        with _lock:
            assert len(STARTED) <= i + 3  # never more than the window submitted past the one yielded
    assert sorted(STARTED) == list(range(20))


def test_dropping_the_stream_cancels_the_items_not_started(tmp_path):
    STARTED.clear()
    stream = context(tmp_path).imap(recorded, range(50), shared={"factor": 1}, workers=2, window=2)
    assert next(stream) == 0
    stream.close()  # type: ignore[attr-defined]
    assert len(STARTED) <= 3


def test_imap_raises_the_items_own_error_and_a_dead_process_as_executor_error(tmp_path):
    with pytest.raises(ValueError, match="item 2 is bad"):
        list(context(tmp_path).imap(fails_on, range(6), shared={"bad": 2}, workers=2))
    with pytest.raises(ExecutorError, match="a process of the local pool died"):
        list(context(tmp_path).imap(dies_on, range(6), shared={"bad": 3}, workers=2, processes=True))
    with pytest.raises(ExecutorError, match="window must be at least 1"):
        context(tmp_path).imap(scaled, [1], shared={"factor": 1}, window=0)
    with pytest.raises(ExecutorError, match="module-level function"):
        context(tmp_path).imap(lambda item: item, [1])


# --------------------------------------------------------------------------- the visibility file

#: Scenes of four room types, small render (a few seconds to cast on one core).
NAMES = ["FloorPlan1", "FloorPlan212", "FloorPlan305", "FloorPlan430"]
PARAMS = SightParams(camera=CameraSpec(), render_size=100)


@pytest.fixture(scope="module")
def scene_frames(ithor_scenes: Path) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    return (pd.read_parquet(ithor_scenes / "objects.parquet"), pd.read_parquet(ithor_scenes / "reachable.parquet"),
            pd.read_parquet(ithor_scenes / "scenes.parquet"))


@pytest.fixture(scope="module")
def whole(scene_frames) -> tuple[pa.Table, dict]:
    objects, reachable, _ = scene_frames
    return visibility_table(objects, reachable, PARAMS, scenes=NAMES)


def streamed(tmp_path: Path, scene_frames, name: str, row_group_rows: int, workers: int = 1,
             processes: bool = False):
    objects, reachable, _ = scene_frames
    ctx = context(tmp_path)

    def imap(*args, **kwargs):
        return ctx.imap(*args, processes=processes, workers=workers, **kwargs)

    run = cast_scenes(objects, reachable, PARAMS, scenes=NAMES, imapper=imap)
    path = tmp_path / name
    return path, write_visibility(path, run, row_group_rows=row_group_rows)


@pytest.mark.slow
def test_streamed_file_is_the_whole_table_written_at_once(tmp_path, scene_frames, whole):
    table, facts = whole
    group = 1000
    assert table.num_rows > 3 * group  # several row groups, cut inside scenes
    path, written = streamed(tmp_path, scene_frames, "one.parquet", group)
    reference = tmp_path / "reference.parquet"
    pq.write_table(table, reference, compression="zstd", row_group_size=group)
    assert path.read_bytes() == reference.read_bytes()
    assert not list(tmp_path.glob("*.partial"))
    meta = pq.ParquetFile(path).metadata
    sizes = [meta.row_group(i).num_rows for i in range(meta.num_row_groups)]
    assert sizes[:-1] == [group] * (len(sizes) - 1) and 0 < sizes[-1] <= group
    assert pq.read_table(path).equals(table)
    assert written.rows == table.num_rows and written.overflow_pixels == facts["overflow_pixels"]
    assert written.never_seen == facts["never_seen"]
    objects, _, scenes = scene_frames
    assert (summary_from_best(written.best, objects, scenes, 0.01, rendered=NAMES, never_seen_rows=written.never_seen)
            == visibility_summary(table.to_pandas(), objects, scenes, 0.01, rendered=NAMES,
                                  never_seen_rows=facts["never_seen"]))


@pytest.mark.slow
def test_streamed_bytes_do_not_depend_on_workers_or_processes(tmp_path, scene_frames):
    serial, _ = streamed(tmp_path, scene_frames, "serial.parquet", 777)
    threads, _ = streamed(tmp_path, scene_frames, "threads.parquet", 777, workers=3)
    procs, _ = streamed(tmp_path, scene_frames, "procs.parquet", 777, workers=2, processes=True)
    assert serial.read_bytes() == threads.read_bytes() == procs.read_bytes()


@pytest.mark.slow
def test_a_failed_cast_leaves_no_file(tmp_path, scene_frames):
    objects, reachable, _ = scene_frames
    broken = objects[(objects["scene"] != NAMES[2]) | (objects["object_type"] != "Floor")]  # no eye height there
    path = tmp_path / "visibility.parquet"
    path.write_bytes(b"the good output")
    run = cast_scenes(broken, reachable, PARAMS, scenes=NAMES, imapper=context(tmp_path).imap)
    with pytest.raises(InputError, match=f"scene {NAMES[2]}: no Floor"):
        write_visibility(path, run, row_group_rows=500)
    assert path.read_bytes() == b"the good output"
    assert not list(tmp_path.glob("*.partial"))
