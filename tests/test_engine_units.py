"""Unit tests of the engine's pure parts: DAG validation, params, hashing, lock file."""
from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

import pipeline.hashing as hashing
from pipeline.dag import build_dag
from pipeline.errors import DagError, LockFileError, ParamsError
from pipeline.hashing import HashCache
from pipeline.lock import StageLock, read_lock, render_lock, write_lock
from pipeline.params import apply_overrides, diff_values, parse_override, stage_param_values
from pipeline.parsecache import ParseCache
from pipeline.stage import StageContext, StageSpec


def spec(name, deps=(), outs=(), **kw):
    return StageSpec(name=name, entry=f"m:{name}", deps=tuple(deps), outs=tuple(outs), **kw)


# --------------------------------------------------------------------------- DAG

def test_dag_edges_from_outs_to_deps_including_inside_and_around_folders():
    dag = build_dag([
        spec("c", deps=["data/a/x.txt", "out/"]),  # inside a's folder; a folder around b's file
        spec("a", outs=["data/a/"]),
        spec("b", deps=["data/a/"], outs=["out/b.txt"]),
        spec("d", deps=["raw/input.csv"], outs=["d.txt"]),
    ])
    assert dag.order == ("a", "b", "c", "d")  # topological, ties by registry order
    assert dag.upstream == {"a": (), "b": ("a",), "c": ("a", "b"), "d": ()}
    assert dag.downstream["a"] == ("b", "c")
    assert dag.ancestors(["c"]) == {"a", "b"} and dag.descendants(["a"]) == {"b", "c"}


def test_cycle_is_reported_with_its_path():
    cycles = r"(x -> y -> z -> x|y -> z -> x -> y|z -> x -> y -> z)"
    with pytest.raises(DagError, match=r"cycle in the stage graph: " + cycles):
        build_dag([
            spec("x", deps=["z.txt"], outs=["x.txt"]),
            spec("y", deps=["x.txt"], outs=["y.txt"]),
            spec("z", deps=["y.txt"], outs=["z.txt"]),
            spec("free", outs=["free.txt"]),
        ])


def test_self_dependency_is_a_cycle():
    with pytest.raises(DagError, match="depends on its own output"):
        build_dag([spec("s", deps=["data/s/part.txt"], outs=["data/s/"])])


@pytest.mark.parametrize("outs_a, outs_b, what", [
    (["data/x.txt"], ["data/x.txt"], "the same output"),
    (["data/k/"], ["data/k"], "the same output"),
    (["data/k/"], ["data/k/sub/file.txt"], "overlapping outputs"),
])
def test_two_stages_writing_one_output_is_an_error(outs_a, outs_b, what):
    with pytest.raises(DagError, match=f"stages 'a' and 'b' write {what}"):
        build_dag([spec("a", outs=outs_a), spec("b", outs=outs_b)])


@pytest.mark.parametrize("bad, match", [
    ([spec("a"), spec("a")], "two stages are named 'a'"),
    ([spec("all")], "'all' is reserved"),
    ([spec("bad name")], "must be an identifier"),
    ([spec("a", outs=["../escape.txt"])], "must be a relative path"),
    ([spec("a", outs=["/abs.txt"])], "must be a relative path"),
    ([StageSpec(name="a", entry="m:a", deps="data/x.txt")], "must be a tuple of paths"),
    ([spec("a", outs=["o/"], metrics=("elsewhere.json",))], "is not one of its outs"),
    ([spec("a", outs=["o/", "o/x.txt"])], "overlapping outputs"),
    ([StageSpec(name="a", entry="no_colon")], "must be 'module:function'"),
])
def test_malformed_stage_lists_are_clear_errors(bad, match):
    with pytest.raises(DagError, match=match):
        build_dag(bad)


# --------------------------------------------------------------------------- params

def test_overrides_parse_yaml_values_and_reject_unknown_keys():
    params = {"a": {"b": 1, "c": [1, 2]}, "seed": 3}
    assert parse_override("a.b=2.5") == ("a.b", 2.5)
    assert parse_override("a.c=[3, 4]") == ("a.c", [3, 4])
    assert parse_override("x=") == ("x", None)
    out = apply_overrides(params, ["a.b=7", "seed=null", "a.c=[x]"])
    assert out == {"a": {"b": 7, "c": ["x"]}, "seed": None}
    assert params == {"a": {"b": 1, "c": [1, 2]}, "seed": 3}  # not mutated
    with pytest.raises(ParamsError, match="has no key 'a.z'"):
        apply_overrides(params, ["a.z=1"])
    with pytest.raises(ParamsError, match=r"has no key 'a\.cc' \(did you mean 'a\.c'\?\)"):
        apply_overrides(params, ["a.cc=1"])
    # An override keeps the kind of what it replaces: no scalar for a section or list, no text for a number.
    for bad, kind in (("a=5", "a section"), ("a.c=x", "a list"), ("a.b=abc", "a number"), ("a.b=true", "a number")):
        with pytest.raises(ParamsError, match=f"same kind \\({kind}\\)"):
            apply_overrides(params, [bad])
    with pytest.raises(ParamsError, match="has no section 'seed'"):
        apply_overrides(params, ["seed.x=1"])
    with pytest.raises(ParamsError, match="invalid YAML"):
        apply_overrides(params, ["a.b=[1"])


def test_stage_param_values_and_leaf_diffs():
    params = {"nav": {"step": 5, "modes": ["a"]}, "seed": 33}
    assert stage_param_values(params, ("nav", "seed"), "s") == {"nav": {"step": 5, "modes": ["a"]}, "seed": 33}
    assert stage_param_values(params, ("nav.step",), "s") == {"nav.step": 5}
    with pytest.raises(ParamsError, match="stage 's' declares param 'nav.nope'"):
        stage_param_values(params, ("nav.nope",), "s")
    changes = diff_values({"step": 5, "gone": 1}, {"step": 6, "new": 2}, "nav")
    assert [(k, str(o), str(n)) for k, o, n in changes] == [
        ("nav.step", "5", "6"), ("nav.gone", "1", "<absent>"), ("nav.new", "<absent>", "2")]
    assert diff_values(1, 1.0, "x") != []  # 1 -> 1.0 is a change of type
    assert diff_values([1, 2], [1, 2], "x") == []


# --------------------------------------------------------------------------- hashing

def _age(path: Path, seconds: float = 10) -> None:
    t = time.time() - seconds
    os.utime(path, (t, t))


def test_folder_hash_is_content_based_and_ignores_bytecode(tmp_path: Path):
    (tmp_path / "d" / "sub").mkdir(parents=True)
    (tmp_path / "d" / "a.txt").write_text("a")
    (tmp_path / "d" / "sub" / "b.txt").write_text("b")
    h1 = HashCache(tmp_path).hash_path("d/")
    assert h1.endswith(".dir")
    (tmp_path / "d" / "__pycache__").mkdir()
    (tmp_path / "d" / "__pycache__" / "x.pyc").write_bytes(b"\0")
    assert HashCache(tmp_path).hash_path("d/") == h1
    (tmp_path / "d" / "sub" / "b.txt").rename(tmp_path / "d" / "sub" / "c.txt")
    assert HashCache(tmp_path).hash_path("d/") != h1  # a rename changes the folder hash
    assert HashCache(tmp_path).hash_path("missing/") is None
    assert HashCache(tmp_path).hash_path("d/a.txt/") is None  # declared a folder, is a file
    assert HashCache(tmp_path).hash_tree("d/") == {
        "d/a.txt": hashing.md5_file(tmp_path / "d/a.txt"),
        "d/sub/c.txt": hashing.md5_file(tmp_path / "d/sub/c.txt"),
    }
    assert HashCache(tmp_path).hash_tree("nope.py") == {"nope.py": None}


def test_stat_cache_skips_rereading_unchanged_files(tmp_path: Path, monkeypatch):
    f = tmp_path / "f.bin"
    f.write_bytes(b"x" * 100)
    _age(f)
    state = tmp_path / "state.json"
    cache = HashCache(tmp_path, state)
    first = cache.hash_path("f.bin")
    cache.save()
    reads = []
    real = hashing.md5_file
    monkeypatch.setattr(hashing, "md5_file", lambda p: reads.append(p) or real(p))
    assert HashCache(tmp_path, state).hash_path("f.bin") == first
    assert reads == []  # served from the state file
    f.write_bytes(b"y" * 100)  # same size, new mtime
    assert HashCache(tmp_path, state).hash_path("f.bin") != first
    assert len(reads) == 1


def test_recently_written_files_are_never_trusted_from_the_cache(tmp_path: Path):
    """Racy writes: same size and same mtime tick as when hashed must still be seen."""
    f = tmp_path / "f.txt"
    f.write_text("aaaa")
    state = tmp_path / "state.json"
    cache = HashCache(tmp_path, state)
    first = cache.hash_path("f.txt")
    cache.save()
    st = f.stat()
    f.write_text("bbbb")
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))  # forge the identical stat
    assert HashCache(tmp_path, state).hash_path("f.txt") != first


def test_state_file_forgets_deleted_files(tmp_path: Path):
    import json

    for name in ("a", "b"):
        (tmp_path / name).write_text(name)
        _age(tmp_path / name)
    state = tmp_path / "state.json"
    cache = HashCache(tmp_path, state)
    cache.hash_path("a")
    cache.save()
    (tmp_path / "a").unlink()
    cache = HashCache(tmp_path, state)
    cache.hash_path("b")
    cache.save()
    assert list(json.loads(state.read_text())["files"]) == ["b"]


def test_corrupt_state_file_is_only_slower(tmp_path: Path):
    (tmp_path / "f").write_text("x")
    (tmp_path / "state.json").write_text("{not json")
    assert HashCache(tmp_path, tmp_path / "state.json").hash_path("f") == hashing.md5_file(tmp_path / "f")


# --------------------------------------------------------------------------- lock file

def test_lock_round_trip_is_deterministic_and_ordered(tmp_path: Path):
    entries = {
        "b": StageLock(code={"b.py": "1"}, params={"x": {"y": [1, 2]}}, deps={"d/": "h.dir"}, outs={"o": "2"}),
        "a": StageLock(code={"a.py": None}, params={}, deps={}, outs={"p/": "3.dir"}),
    }
    path = tmp_path / "pipeline.lock"
    write_lock(path, entries, order=["a", "b"])
    assert list(read_lock(path)) == ["a", "b"]
    assert read_lock(path) == entries
    assert render_lock(entries, ["a", "b"]) == path.read_text()
    assert not [p for p in tmp_path.iterdir() if p.name != "pipeline.lock"]  # no temp file left


@pytest.mark.parametrize("text, match", [
    ("stages: [1, 2]", "'stages' mapping"),
    ("stages:\n  a: 3\n", "stages.a must be a mapping"),
    ("stages:\n  a:\n    deps: [x]\n", "stages.a.deps must be a mapping"),
    ("schema: 9\nstages: {}\n", "schema 9"),
    ("stages: {a: [", "invalid YAML"),
])
def test_bad_lock_file_names_the_field(tmp_path: Path, text, match):
    path = tmp_path / "pipeline.lock"
    path.write_text(text)
    with pytest.raises(LockFileError, match=match):
        read_lock(path)


# --------------------------------------------------------------------------- StageContext

def test_context_out_maps_files_inside_folder_outs_to_the_temporary_copy(tmp_path: Path):
    ctx = StageContext(tmp_path, {"a": {"b": 1}}, {"data/kg/": tmp_path / "tmp/kg", "x.txt": tmp_path / "tmp/x.txt"})
    assert ctx.out("data/kg/") == tmp_path / "tmp/kg" and (tmp_path / "tmp/kg").is_dir()
    assert ctx.out("data/kg/sub/metrics.json") == tmp_path / "tmp/kg/sub/metrics.json"
    assert (tmp_path / "tmp/kg/sub").is_dir()
    assert ctx.out("x.txt") == tmp_path / "tmp/x.txt"
    hand_built = StageContext(tmp_path, {})
    assert hand_built.out("data/kg/m.json") == tmp_path / "data/kg/m.json"  # no engine: final path
    assert ctx.param("a.b") == 1
    with pytest.raises(KeyError, match="no key .a.c."):  # no default: params.yaml holds every key
        ctx.param("a.c")
    with pytest.raises(KeyError, match="no key 'a.c'"):
        ctx.param("a.c")


# --------------------------------------------------------------------------- parse cache

def test_parse_cache_serves_unchanged_files_and_reparses_changed_ones(tmp_path: Path):
    f = tmp_path / "p.yaml"
    f.write_text("a: 1")
    _age(f)
    calls = []

    def parse(text):
        calls.append(text)
        return {"a": int(text.split(":")[1])}

    cache_file = tmp_path / "parsed.json"
    cache = ParseCache(cache_file)
    assert cache.load(f, parse) == {"a": 1}
    cache.save()
    assert ParseCache(cache_file).load(f, parse) == {"a": 1} and len(calls) == 1
    f.write_text("a: 2")
    assert ParseCache(cache_file).load(f, parse) == {"a": 2} and len(calls) == 2


@pytest.mark.parametrize("value", [{1: "int key"}, {"d": __import__("datetime").date(2020, 1, 2)}, {"t": (1, 2)}])
def test_parse_cache_never_stores_what_json_would_change(tmp_path: Path, value):
    f = tmp_path / "p.yaml"
    f.write_text("x")
    _age(f)
    cache = ParseCache(tmp_path / "parsed.json")
    assert cache.load(f, lambda _text: value) == value
    cache.save()
    assert not (tmp_path / "parsed.json").exists()


def test_parse_cache_skips_racy_files(tmp_path: Path):
    f = tmp_path / "p.yaml"
    f.write_text("x")  # just written: inside the racy window
    cache = ParseCache(tmp_path / "parsed.json")
    cache.load(f, lambda text: {"v": text})
    cache.save()
    assert not (tmp_path / "parsed.json").exists()


def test_big_folder_rehash_with_progress_bar_gives_the_same_hash(tmp_path: Path, monkeypatch):
    (tmp_path / "d").mkdir()
    for i in range(3):
        (tmp_path / "d" / f"{i}.bin").write_bytes(bytes([i]) * 1000)
    plain = HashCache(tmp_path).hash_path("d/")
    monkeypatch.setattr(hashing, "PROGRESS_BYTES", 10)
    assert HashCache(tmp_path).hash_path("d/") == plain


def test_engine_context_accepts_a_folder_out_without_its_slash(tmp_path: Path):
    from pipeline.engine import EngineContext

    spec = StageSpec(name="s", entry="m:f", outs=("data/kg/",), params=("kg",))
    ctx = EngineContext(tmp_path, {"kg": {"a": 1}, "seed": 3}, {"data/kg/": tmp_path / "t/kg"}, stage=spec)
    assert ctx.out("data/kg") == tmp_path / "t/kg" and (tmp_path / "t/kg").is_dir()
    assert ctx.out("data/kg/x.json") == tmp_path / "t/kg/x.json"
    with pytest.raises(KeyError, match="not among its declared outs"):
        ctx.out("data/kgx.json")
    assert ctx.param("kg.a") == 1
    with pytest.raises(KeyError, match="does not declare"):
        ctx.param("seed")


@pytest.mark.parametrize("name", ["train\n", "train\nx", "\ntrain", "all"])
def test_a_stage_name_is_matched_whole(name: str) -> None:
    spec = StageSpec(name=name, entry="m:run", outs=("out/",))
    with pytest.raises(DagError):
        build_dag([spec])


def test_floorplan_numbers_are_read_from_the_whole_name() -> None:
    from kg.vocabulary import floorplan_number

    assert floorplan_number("FloorPlan201") == 201
    assert floorplan_number("FloorPlan201_physics") == 201
    assert floorplan_number("FloorPlan201\n") is None
