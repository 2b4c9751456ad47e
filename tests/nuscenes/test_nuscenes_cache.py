"""The columnar table cache: the same reader with and without it, never stale, never torn, safe when broken."""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import shutil
import stat
import warnings
from pathlib import Path

import numpy as np
import pytest

from pointglip_data.errors import DatasetFormatError, PointglipWarning
from pointglip_data.io.schema import validate
from pointglip_data.nuscenes import cache as table_cache
from pointglip_data.nuscenes import open_dataset
from pointglip_data.nuscenes.reader import READER_INDEX_OWNERS, NuScenesReader, build_reader_indexes
from pointglip_data.nuscenes.tables import TokenLists

VERSION = "v1.0-synth"


@pytest.fixture
def synth_copy(synth_copy: Path) -> Path:
    """A private copy of the tiny dataset with no cache in it yet (other tests may have opened the original)."""
    shutil.rmtree(synth_copy / VERSION / table_cache.IN_PLACE_FOLDER, ignore_errors=True)
    return synth_copy


def _entries(table_root: Path) -> list[Path]:
    folder = table_root / table_cache.IN_PLACE_FOLDER
    return sorted(folder.iterdir()) if folder.is_dir() else []


def _assert_same_value(a, b, where: str) -> None:
    if isinstance(a, TokenLists):
        assert isinstance(b, TokenLists), where
        _assert_same_value(a.values, b.values, f"{where}.values")
        _assert_same_value(a.offsets, b.offsets, f"{where}.offsets")
    elif isinstance(a, list):
        assert a == b, where
    elif a is None:
        assert b is None, where
    else:
        assert a.dtype == b.dtype and a.shape == b.shape, (where, a.dtype, b.dtype, a.shape, b.shape)
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), where


def _assert_same_record(a, b, where: str) -> None:
    """Frozen records (dataclasses holding arrays, dicts, tuples) equal field by field."""
    if dataclasses.is_dataclass(a):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            _assert_same_record(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _assert_same_record(a[k], b[k], f"{where}[{k}]")
    elif isinstance(a, np.ndarray):
        _assert_same_value(a, b, where)
    else:
        assert a == b, where


def assert_same_reader(a: NuScenesReader, b: NuScenesReader) -> None:
    """Every column, token index, reverse index and finding of two readers is equal, dtypes included."""
    assert a.tables.keys() == b.tables.keys()
    for name, ta in a.tables.items():
        tb = b.tables[name]
        assert len(ta) == len(tb) and ta.columns.keys() == tb.columns.keys() and ta.path == tb.path, name
        for field in ta.columns:
            _assert_same_value(ta.columns[field], tb.columns[field], f"{name}.{field}")
        for i, (x, y) in enumerate(zip(ta._index, tb._index, strict=True)):
            _assert_same_value(x, y, f"{name} token index {i}")
    arrays = [k for k, v in vars(a).items() if k.startswith("_") and isinstance(v, np.ndarray)]
    assert len(arrays) >= 10
    for k in arrays:
        _assert_same_value(getattr(a, k), getattr(b, k), k)
    assert [(p.level, p.message) for p in a.problems] == [(p.level, p.message) for p in b.problems]


def test_cached_open_equals_parsed_open(synth_copy):
    parsed = open_dataset(synth_copy, VERSION, cache=False)
    assert parsed.cache.state == "off" and _entries(synth_copy / VERSION) == []
    built = open_dataset(synth_copy, VERSION)
    assert built.cache.state == "built" and built.cache.bytes > 0
    assert built.cache.path is not None and built.cache.path.parent == synth_copy / VERSION / ".pointglip-cache"
    hit = open_dataset(synth_copy, VERSION)
    assert hit.cache.state == "hit" and hit.cache.path == built.cache.path
    assert_same_reader(parsed, built)
    assert_same_reader(parsed, hit)
    validate(json.loads((hit.cache.path / "manifest.json").read_text()), "table_cache_manifest")
    # the records a stage reads are the same too
    for token in parsed.sample_tokens:
        a, b = parsed.keyframe(token), hit.keyframe(token)
        _assert_same_record(a, b, token)
    assert parsed.summary() == hit.summary()


def test_real_fixture_is_cached_outside_its_read_only_folder(real_fixture, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    before = sorted(p.name for p in (real_fixture / "v1.0-mini").iterdir())
    parsed = open_dataset(real_fixture, "v1.0-mini", cache=False)
    built = open_dataset(real_fixture, "v1.0-mini")
    hit = open_dataset(real_fixture, "v1.0-mini")
    assert (built.cache.state, hit.cache.state) == ("built", "hit")
    assert hit.cache.path is not None and hit.cache.path.is_relative_to(tmp_path / "xdg" / "pointglip-data")
    assert sorted(p.name for p in (real_fixture / "v1.0-mini").iterdir()) == before
    assert_same_reader(parsed, hit)


def test_an_edited_table_is_rebuilt_never_served_stale(synth_copy):
    table_root = synth_copy / VERSION
    first = open_dataset(synth_copy, VERSION)
    path = table_root / "sample_annotation.json"
    records = json.loads(path.read_text())
    token = records[7]["token"]
    records[7]["translation"] = [records[7]["translation"][0] + 0.25, *records[7]["translation"][1:]]
    st = path.stat()
    path.write_text(json.dumps(records, indent=0))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # the same mtime: the content hash still tells
    again = open_dataset(synth_copy, VERSION)
    assert again.cache.state == "built" and again.cache.path != first.cache.path
    ann = again.tables["sample_annotation"]
    assert ann["translation"][ann.row(token)][0] == pytest.approx(records[7]["translation"][0])
    assert [p.name for p in _entries(table_root)] == [again.cache.path.name]  # the stale entry is gone
    assert_same_reader(open_dataset(synth_copy, VERSION, cache=False), open_dataset(synth_copy, VERSION))


def test_toolkit_version_is_part_of_the_key(synth_copy, monkeypatch):
    key = table_cache.table_key(synth_copy / VERSION)
    monkeypatch.setattr(table_cache, "__version__", "99.0")
    assert table_cache.table_key(synth_copy / VERSION) != key


def _open_in_process(args: tuple[str, object]) -> tuple[str, int]:
    root, barrier = args
    barrier.wait()  # both processes start the cold open together
    reader = open_dataset(root, VERSION)
    return reader.cache.state, len(reader.tables["sample_annotation"])


def _cold_open_worker(root: str, barrier, queue) -> None:
    queue.put(_open_in_process((root, barrier)))


def test_two_processes_opening_a_cold_folder_both_get_a_whole_cache(synth_copy):
    ctx = multiprocessing.get_context("spawn")
    barrier, queue = ctx.Barrier(2), ctx.Queue()
    procs = [ctx.Process(target=_cold_open_worker, args=(str(synth_copy), barrier, queue)) for _ in range(2)]
    for p in procs:
        p.start()
    results = [queue.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    n = len(open_dataset(synth_copy, VERSION, cache=False).tables["sample_annotation"])
    assert all(count == n for _, count in results)
    assert {state for state, _ in results} <= {"built", "hit"}
    entries = _entries(synth_copy / VERSION)
    assert len(entries) == 1 and entries[0].name.startswith(table_cache.ENTRY_PREFIX)  # no torn or temporary folder
    assert_same_reader(open_dataset(synth_copy, VERSION, cache=False), open_dataset(synth_copy, VERSION))


def test_a_second_builder_of_the_same_entry_keeps_the_first(synth_copy):
    reader = open_dataset(synth_copy, VERSION)
    table_root, entry = synth_copy / VERSION, reader.cache.path
    key = entry.name[len(table_cache.ENTRY_PREFIX) :]
    owned = {k: (READER_INDEX_OWNERS[k], v) for k, v in build_reader_indexes(reader.tables).items()}
    # what a process that lost the race does: build its own copy, find the entry in place, keep that one
    builder = table_cache.EntryBuilder.start([table_root / ".pointglip-cache"], key)
    assert isinstance(builder, table_cache.EntryBuilder)
    for table in reader.tables.values():
        builder.add_table(table)
    info = builder.finish(reader.tables, owned, [])
    assert info.state == "built" and info.path == entry and _entries(table_root) == [entry]
    assert_same_reader(open_dataset(synth_copy, VERSION, cache=False), open_dataset(synth_copy, VERSION))


def test_a_failed_parse_leaves_no_entry_and_no_temporary_folder(synth_copy):
    path = synth_copy / VERSION / "sample_annotation.json"  # late in the order: earlier tables are being written
    path.write_text(path.read_text()[:-200])
    with pytest.raises(DatasetFormatError, match="sample_annotation.json"):
        open_dataset(synth_copy, VERSION)
    assert _entries(synth_copy / VERSION) == []


@pytest.mark.parametrize(
    "damage",
    ["truncate", "random bytes", "manifest missing", "manifest garbage", "file missing", "zeroed middle"],
)
def test_a_broken_cache_is_rebuilt_with_a_warning(synth_copy, damage):
    parsed = open_dataset(synth_copy, VERSION, cache=False)
    entry = open_dataset(synth_copy, VERSION).cache.path
    target = entry / "sample_data.arrow"
    data = target.read_bytes()
    if damage == "truncate":
        target.write_bytes(data[: len(data) // 2])
    elif damage == "random bytes":
        target.write_bytes(np.random.default_rng(0).integers(0, 256, len(data), dtype=np.uint8).tobytes())
    elif damage == "manifest missing":
        (entry / "manifest.json").unlink()
    elif damage == "manifest garbage":
        (entry / "manifest.json").write_text("{not json")
    elif damage == "file missing":
        target.unlink()
    else:  # the footer survives: the edges' hash notices
        target.write_bytes(data[:64] + bytes(len(data) - 128) + data[-64:])
    with pytest.warns(PointglipWarning, match="table cache unreadable.*rebuilding"):
        again = open_dataset(synth_copy, VERSION)
    assert again.cache.state == "rebuilt" and again.cache.path == entry
    assert_same_reader(parsed, again)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert open_dataset(synth_copy, VERSION).cache.state == "hit"


def test_read_only_dataroot_uses_the_user_cache_and_stays_unchanged(synth_copy, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    table_root = synth_copy / VERSION
    mode = table_root.stat().st_mode
    table_root.chmod(stat.S_IMODE(mode) & ~0o222)
    try:
        reader = open_dataset(synth_copy, VERSION)
        assert reader.cache.state == "built"
        assert reader.cache.path is not None and reader.cache.path.is_relative_to(tmp_path / "xdg")
        assert not (table_root / ".pointglip-cache").exists()
        assert open_dataset(synth_copy, VERSION).cache.state == "hit"
    finally:
        table_root.chmod(stat.S_IMODE(mode))


def test_no_writable_place_means_no_cache_but_the_same_reader(synth_copy, tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("POINTGLIP_CACHE_DIR", str(blocker / "cache"))
    with pytest.warns(PointglipWarning, match="table cache not written: no folder to write it in"):
        reader = open_dataset(synth_copy, VERSION)
    assert reader.cache.state == "unavailable" and "a-file" in reader.cache.reason
    assert_same_reader(open_dataset(synth_copy, VERSION, cache=False), reader)


def test_cache_dir_and_no_cache_from_the_environment(synth_copy, tmp_path, monkeypatch):
    monkeypatch.setenv("POINTGLIP_NO_CACHE", "1")
    assert open_dataset(synth_copy, VERSION).cache.state == "off"
    assert _entries(synth_copy / VERSION) == []
    monkeypatch.delenv("POINTGLIP_NO_CACHE")
    monkeypatch.setenv("POINTGLIP_CACHE_DIR", str(tmp_path / "mine"))
    reader = open_dataset(synth_copy, VERSION)
    assert reader.cache.state == "built" and reader.cache.path.is_relative_to(tmp_path / "mine")
    assert _entries(synth_copy / VERSION) == []
    # the argument wins over the environment
    assert open_dataset(synth_copy, VERSION, cache_dir=tmp_path / "other").cache.path.is_relative_to(tmp_path / "other")


def test_repairs_are_replayed_from_the_cache_and_broken_tables_are_not_cached(synth_copy):
    path = synth_copy / VERSION / "ego_pose.json"
    records = json.loads(path.read_text())
    records[0]["rotation"] = [v * 1.001 for v in records[0]["rotation"]]  # repaired (normalised) with a warning
    path.write_text(json.dumps(records))
    with pytest.warns(PointglipWarning, match="normalised|normalized|unit") as first:
        built = open_dataset(synth_copy, VERSION)
    with pytest.warns(PointglipWarning) as second:
        hit = open_dataset(synth_copy, VERSION)
    assert (built.cache.state, hit.cache.state) == ("built", "hit")
    assert [str(w.message) for w in first] == [str(w.message) for w in second]
    validate(json.loads((hit.cache.path / "manifest.json").read_text()), "table_cache_manifest")
    assert hit.tables["ego_pose"]["rotation"][0] == pytest.approx(built.tables["ego_pose"]["rotation"][0])
    # an error-level problem: refused every time, and nothing cached for it
    records[0]["rotation"] = [2.0, 0.0, 0.0, 0.0]
    path.write_text(json.dumps(records))
    shutil.rmtree(synth_copy / VERSION / ".pointglip-cache")
    for _ in range(2):
        with pytest.raises(DatasetFormatError):
            open_dataset(synth_copy, VERSION)
    assert not open_dataset(synth_copy, VERSION, strict=False).cache.path
    assert _entries(synth_copy / VERSION) == []


def test_info_reports_the_cache_and_no_cache_writes_none(cli, synth_copy):
    res = cli("info", synth_copy, "--no-cache", "--json", "--no-check-files")
    assert res.code == 0 and json.loads(res.out)["cache"]["state"] == "off"
    assert _entries(synth_copy / VERSION) == []
    res = cli("info", synth_copy, "--json", "--no-check-files")
    assert json.loads(res.out)["cache"]["state"] == "built"
    res = cli("info", synth_copy, "--no-check-files")
    assert res.code == 0 and "table cache: hit" in res.out


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_every_command_writes_the_same_bytes_with_and_without_the_cache(cli, tmp_path):
    data, runs = tmp_path / "data", {}
    flags = ("--scenes", "2", "--samples-per-scene", "3", "--no-sweeps", "--no-camera-images", "-q")
    assert cli("synth", "--out", data, *flags).code == 0
    for mode in ("parsed", "built", "hit"):
        flags = ["--no-cache"] if mode == "parsed" else []
        out = tmp_path / "work"  # the same paths each time: outputs record them
        assert (
            cli("convert", data, "--out", out / "conv", "--scale", "0.25", "--classes", "detection", "-q", *flags).code
            == 0
        )
        coco = json.loads((out / "conv" / "coco_val.json").read_text())
        dets = [{**{k: a[k] for k in ("image_id", "category_id", "bbox")}, "score": 1.0} for a in coco["annotations"]]
        (out / "dets.json").write_text(json.dumps(dets))
        lift = cli(
            "lift",
            data,
            "--convert",
            out / "conv",
            "--detections",
            out / "dets.json",
            "--out",
            out / "b.json",
            "-q",
            *flags,
        )
        assert lift.code == 0, lift.err
        ev = cli(
            "evaluate3d",
            data,
            "--results",
            out / "b.json",
            "--out",
            out / "report",
            "--no-plots",
            "-q",
            *flags,
        )
        assert ev.code == 0, ev.err
        summary = json.loads((out / "report" / "metrics_summary.json").read_text())
        summary.pop("eval_time")  # wall time of the evaluation, different on every run
        (out / "report" / "metrics_summary.json").write_text(json.dumps(summary))
        runs[mode] = _tree(out)
        out.rename(tmp_path / mode)
        state = json.loads(cli("info", data, "--json", "--no-check-files", *flags).out)["cache"]["state"]
        assert state == ("off" if mode == "parsed" else "hit")
    assert runs["parsed"].keys() == runs["built"].keys() == runs["hit"].keys()
    for name in runs["parsed"]:
        assert runs["parsed"][name] == runs["built"][name] == runs["hit"][name], name


def test_empty_tables_round_trip(synth_copy):
    # an unlabelled log (Argoverse 2's test split, KITTI's testing/): no instances, no annotations
    for name in ("sample_annotation", "instance"):
        (synth_copy / VERSION / f"{name}.json").write_text("[]")
    parsed = open_dataset(synth_copy, VERSION, cache=False)
    built, hit = open_dataset(synth_copy, VERSION), open_dataset(synth_copy, VERSION)
    assert (built.cache.state, hit.cache.state) == ("built", "hit") and len(hit.tables["sample_annotation"]) == 0
    assert_same_reader(parsed, hit)


def test_a_cache_that_cannot_be_written_never_fails_the_open(synth_copy, monkeypatch):
    def broken(*args, **kwargs):
        raise ValueError("an Arrow conversion that fails")

    monkeypatch.setattr(table_cache, "_write_batch", broken)
    with pytest.warns(PointglipWarning, match="table cache not written .an Arrow conversion that fails"):
        reader = open_dataset(synth_copy, VERSION)
    assert reader.cache.state == "unavailable" and _entries(synth_copy / VERSION) == []
    monkeypatch.undo()
    assert_same_reader(open_dataset(synth_copy, VERSION, cache=False), reader)
