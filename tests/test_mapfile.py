"""Map files: round trip, atomic writes, clear errors for files that are not maps."""
import os

import numpy as np
import pytest

import tibki
from tibki import MapConfig, MapFileError
from tibki.io import fileio, mapfile


@pytest.fixture
def fused_map(make_map, rng):
    m = make_map(MapConfig(num_class=5, keep_training=True))
    points = (rng.random((400, 3)) * 2).astype(np.float32)
    m.insert_training(points, rng.integers(0, 5, 400))
    return m


def test_round_trip_keeps_every_voxel(fused_map, tmp_path, make_map):
    path = tmp_path / "map.npz"
    fused_map.save(path)
    loaded = tibki.BKIMap.load(path)
    try:
        a, b = fused_map.extract().sorted(), loaded.extract().sorted()
        assert loaded.config == fused_map.config
        np.testing.assert_array_equal(a.keys, b.keys)
        np.testing.assert_array_equal(a.counts, b.counts)
        np.testing.assert_array_equal(a.state, b.state)
        np.testing.assert_array_equal(loaded.training_points()[0], fused_map.training_points()[0])
    finally:
        loaded.destroy()


def test_failed_save_leaves_the_old_file_intact(fused_map, tmp_path, monkeypatch):
    path = tmp_path / "map.npz"
    fused_map.save(path)
    original = path.read_bytes()

    def broken_write(archive, name, *args):
        if name == "counts":  # part of the file is written when the disk fills
            raise OSError("disk full")
        write_member(archive, name, *args)

    write_member = mapfile._write_member
    monkeypatch.setattr(mapfile, "_write_member", broken_write)
    with pytest.raises(OSError, match="disk full"):
        fused_map.save(path)
    assert path.read_bytes() == original
    assert os.listdir(tmp_path) == ["map.npz"]  # no temporary file left behind


def test_truncated_file_is_named(fused_map, tmp_path):
    path = tmp_path / "map.npz"
    fused_map.save(path)
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(MapFileError, match="map.npz"):
        mapfile.read_map_file(path)


def test_not_a_map_and_other_versions(tmp_path):
    other = tmp_path / "other.npz"
    np.savez(other, x=np.arange(3))
    with pytest.raises(MapFileError, match="lacks"):
        mapfile.read_map_file(other)
    future = tmp_path / "future.npz"
    np.savez(future, format=np.array("tibki-map"), version=np.array(99), config=np.array("{}"),
             keys=np.zeros((0, 3), np.int32), counts=np.zeros((0, 2), np.float32))
    with pytest.raises(MapFileError, match="version 99"):
        mapfile.read_map_file(future)
    text = tmp_path / "notes.npz"
    text.write_text("hello")
    with pytest.raises(MapFileError, match="notes.npz"):
        mapfile.read_map_file(text)
    with pytest.raises(MapFileError, match="does not exist"):
        mapfile.read_map_file(tmp_path / "missing.npz")


def test_a_text_file_is_not_called_a_pickle(tmp_path):
    text = tmp_path / "notes.npz"
    text.write_text("hello")
    with pytest.raises(MapFileError, match="notes.npz.*not an .npz archive") as caught:
        mapfile.read_map_file(text)
    assert "pickle" not in str(caught.value)


def test_duplicate_voxel_keys_are_refused(tmp_path):
    path = tmp_path / "twice.npz"
    keys = np.array([[0, 0, 0], [4, 5, 6], [1, 2, 3], [4, 5, 6]], np.int32)
    mapfile.save_counts(path, MapConfig(), keys, np.ones((4, 2), np.float32))
    with pytest.raises(MapFileError, match=r"twice.npz.*1 voxel key\(s\) more than once, e.g. \[4, 5, 6\]"):
        mapfile.read_map_file(path)
    # BKIMap.load finds it from the built map (fewer voxels than rows with mass), then names it the same way
    with pytest.raises(MapFileError, match=r"twice.npz.*1 voxel key\(s\) more than once, e.g. \[4, 5, 6\]"):
        tibki.BKIMap.load(path)
    mapfile.save_counts(path, MapConfig(), keys[:3], np.ones((3, 2), np.float32))
    assert len(mapfile.read_map_file(path)["keys"]) == 3
    far = 1 << 22  # beyond what one int64 packs: the row-wise check
    for twice in ([[0, 0, 0], [1, 2, 3], [1, 2, 3], [1, 2, 4]], [[far, 0, 0], [0, 0, 0], [far, 0, 0]]):
        mapfile.save_counts(path, MapConfig(), np.array(twice, np.int32), np.ones((len(twice), 2), np.float32))
        with pytest.raises(MapFileError, match="1 voxel key"):
            mapfile.read_map_file(path)
    mapfile.save_counts(path, MapConfig(), np.array([[0, 0, 5], [0, 1, 0], [far, 0, 0]], np.int32),
                        np.ones((3, 2), np.float32))
    assert len(mapfile.read_map_file(path)["keys"]) == 3


@pytest.mark.parametrize("interrupt", [KeyboardInterrupt, SystemExit])
def test_an_interrupted_write_removes_its_temporary_file(tmp_path, interrupt):
    # SystemExit is what the CLI's SIGTERM handler raises
    def write(handle):
        handle.write(b"half a map")
        raise interrupt()

    with pytest.raises(interrupt):
        fileio.atomic_write(tmp_path / "map.npz", write)
    assert os.listdir(tmp_path) == []


def test_stale_temporaries_are_recognised_and_removed(tmp_path):
    seen = []
    fileio.atomic_write(tmp_path / "map.npz", lambda handle: seen.extend(os.listdir(tmp_path)))
    assert len(seen) == 1 and seen[0].startswith(".map.npz.") and fileio.TEMP_MARK in seen[0]
    (tmp_path / "tiles").mkdir()
    stale = [tmp_path / seen[0], fileio.temp_path(tmp_path / "map.ply", ".ply"),
             fileio.temp_path(tmp_path / "tiles" / "t.npz")]
    for path in stale:
        path.write_bytes(b"left by kill -9")
    (tmp_path / "keep.tmp").write_text("not ours")
    assert sorted(fileio.remove_stale_temps(tmp_path)) == sorted(stale)
    assert sorted(os.listdir(tmp_path)) == ["keep.tmp", "map.npz", "tiles"]


def test_a_write_into_a_missing_folder_names_the_target(tmp_path):
    target = tmp_path / "no" / "such" / "map.npz"
    with pytest.raises(FileNotFoundError) as caught:
        fileio.atomic_write(target, lambda handle: handle.write(b"x"))
    assert caught.value.filename == str(target)


def _same_voxels(a, b):
    a, b = a.extract().sorted(), b.extract().sorted()
    np.testing.assert_array_equal(a.keys, b.keys)
    np.testing.assert_array_equal(a.counts, b.counts)


def test_a_version_1_file_written_compressed_still_loads(fused_map, tmp_path):
    # how tibki wrote map files before they were stored uncompressed
    table = fused_map.extract().sorted()
    points, labels = fused_map.training_points()
    path = tmp_path / "v1.npz"
    np.savez_compressed(path, format=np.array("tibki-map"), version=np.array(1),
                        config=np.array(fused_map.config.to_yaml()), keys=table.keys.astype(np.int32),
                        counts=table.counts.astype(np.float32), scans_inserted=np.array(7),
                        training_points=points, training_labels=labels)
    loaded = tibki.BKIMap.load(path)
    try:
        _same_voxels(loaded, fused_map)
        assert loaded.scans_inserted == 7
        np.testing.assert_array_equal(loaded.training_points()[1], labels)
    finally:
        loaded.destroy()


def test_a_saved_file_is_a_plain_npz_of_stored_members_in_block_major_order(fused_map, tmp_path, monkeypatch):
    import zipfile

    monkeypatch.setattr(mapfile, "CHUNK_BYTES", 1000)  # many chunks
    path = tmp_path / "map.npz"
    fused_map.save(path)
    with zipfile.ZipFile(path) as archive:
        assert {i.compress_type for i in archive.infolist()} == {zipfile.ZIP_STORED}
    table = fused_map.extract()  # extraction is in block-major order: the file keeps it, unsorted
    leaf, offset = fused_map.storage.leaf, fused_map.field_key_lo
    blocks = (table.keys - offset) // leaf
    assert not mapfile._strictly_increasing_rows(table.keys)
    assert mapfile._strictly_increasing_rows(np.unique(blocks, axis=0))
    with np.load(path) as data:  # numpy alone reads it
        np.testing.assert_array_equal(data["keys"], table.keys)
        np.testing.assert_array_equal(data["counts"], table.counts)
        assert data["row_blocks"].tolist() == [leaf, *offset.tolist()]
        assert str(data["format"]) == "tibki-map" and int(data["version"]) == 1


def test_rows_out_of_block_major_order_are_sorted_and_a_repeated_key_is_caught(fused_map, tmp_path):
    keys, counts = fused_map.extract_counts()
    leaf, offset = fused_map.storage.leaf, fused_map.field_key_lo
    shuffled = np.random.default_rng(0).permutation(len(keys))
    path = tmp_path / "shuffled.npz"
    mapfile.save_counts(path, fused_map.config, keys[shuffled], counts[shuffled], row_blocks=(leaf, offset))
    with np.load(path) as data:  # the order check failed: lexicographic rows, no row_blocks claim
        assert "row_blocks" not in data.files and mapfile._strictly_increasing_rows(data["keys"])
    arrays = {name: np.asarray(value) for name, value in np.load(tmp_path / "shuffled.npz").items()}
    twice = keys.copy()
    twice[1] = twice[0]  # a repeated key in a file that claims block-major order
    bad = tmp_path / "twice.npz"
    np.savez(bad, **{**arrays, "keys": twice, "counts": counts, "row_blocks": np.array([leaf, *offset])})
    with pytest.raises(MapFileError, match="more than once"):
        mapfile.read_map_file(bad)


@pytest.mark.parametrize("layout", ["pointer", "hashed", "dense"])
def test_every_layout_extracts_in_block_major_order_and_files_keep_it(make_map, rng, layout, tmp_path):
    from tibki.core.runtime import pointer_snodes_supported

    if layout == "pointer" and not pointer_snodes_supported():
        pytest.skip("no pointer SNodes on this arch")
    m = make_map(MapConfig(num_class=3, layout=layout, extent=[4.0, 4.0, 4.0], map_center=[1.0, 1.0, 1.0]))
    m.insert_training((rng.random((300, 3)) * 2).astype(np.float32), rng.integers(0, 3, 300))
    keys, _ = m.extract_counts()
    assert mapfile._block_major(keys, m.storage.leaf, m.field_key_lo)
    np.testing.assert_array_equal(m.extract().keys, keys)  # the same order every time
    m.save(tmp_path / "m.npz")
    with np.load(tmp_path / "m.npz") as data:
        assert "row_blocks" in data.files
        np.testing.assert_array_equal(data["keys"], keys)


@pytest.mark.parametrize("layout", ["pointer", "hashed", "dense"])
def test_extract_counts_is_extract_without_the_posterior(make_map, rng, layout):
    from tibki.core.runtime import pointer_snodes_supported

    if layout == "pointer" and not pointer_snodes_supported():
        pytest.skip("no pointer SNodes on this arch")
    m = make_map(MapConfig(num_class=3, layout=layout, extent=[4.0, 4.0, 4.0], map_center=[1.0, 1.0, 1.0]))
    m.insert_training((rng.random((300, 3)) * 2).astype(np.float32), rng.integers(0, 3, 300))
    keys, counts = m.extract_counts()
    table = m.extract()
    assert len(keys) == len(table) > 0
    order, expected = np.lexsort(keys.T[::-1]), table.sorted()
    np.testing.assert_array_equal(keys[order], expected.keys)
    np.testing.assert_array_equal(counts[order], expected.counts)


def test_kept_training_points_of_a_far_away_map_round_trip(make_map, rng, tmp_path):
    centre = np.array([5.0e5, 4.0e6, 10.0])  # float32 cannot hold these to a voxel
    m = make_map(MapConfig(keep_training=True, map_center=centre.tolist()))
    points = centre + rng.random((200, 3)) * 2
    m.insert_training(points, rng.integers(0, 2, 200))
    m.save(tmp_path / "far.npz")
    loaded = tibki.BKIMap.load(tmp_path / "far.npz")
    try:
        np.testing.assert_allclose(loaded.training_points()[0], m.training_points()[0], atol=1e-3)
        probe = centre + [[1.0, 1.0, 1.0], [0.5, 1.5, 1.2]]
        np.testing.assert_array_equal(loaded.query_continuous(probe).prob, m.query_continuous(probe).prob)
    finally:
        loaded.destroy()


def test_save_and_load_report_progress(fused_map, tmp_path, monkeypatch):
    monkeypatch.setattr(mapfile, "CHUNK_BYTES", 1000)
    calls = []
    fused_map.save(tmp_path / "map.npz", progress=lambda *call: calls.append(call))
    done = [d for d, _, _ in calls]
    assert {s for _, _, s in calls} == {"writing"} and done == sorted(done) and len(calls) > 2
    assert done[-1] == calls[-1][1]  # ends at the total
    calls.clear()
    tibki.BKIMap.load(tmp_path / "map.npz", progress=lambda *call: calls.append(call)).destroy()
    stages = [s for _, _, s in calls]
    assert stages[0] == "reading" and stages[-1] == "inserting"
    assert calls[-1][0] == calls[-1][1] == len(fused_map.extract())


def test_progress_line_waits_a_second_then_prints_one_line(capsys):
    import io

    quiet = io.StringIO()
    fileio.ProgressLine("saving m.npz", stream=quiet)(5, 10, "writing")  # under a second: nothing
    assert quiet.getvalue() == ""
    stream = io.StringIO()
    line = fileio.ProgressLine("saving m.npz", stream=stream, after_s=0.0, every_s=0.0)
    line(5, 10, "writing")
    line(10, 10, "writing")
    line.close()
    printed = stream.getvalue().splitlines()
    assert printed[0].startswith("saving m.npz: writing 50% (") and printed[1].startswith("saving m.npz: writing 100%")


def test_from_counts_builds_the_map_its_counts_describe(make_map, tmp_path):
    cfg = MapConfig(num_class=3, keep_training=True)
    keys = np.array([[0, 0, 0], [3, -2, 1]], np.int32)
    counts = np.array([[1.0, 2.0, 0.0], [0.0, 0.5, 4.0]], np.float32)
    m = tibki.BKIMap.from_counts(cfg, keys, counts, scans_inserted=3,
                                 training=(np.array([[0.05, 0.05, 0.05]]), np.array([2])), training_inserted=9)
    try:
        table = m.extract().sorted()
        np.testing.assert_array_equal(table.keys, keys)
        np.testing.assert_array_equal(table.counts, counts)
        assert (m.scans_inserted, m.training_inserted) == (3, 9)
        np.testing.assert_allclose(m.training_points()[0], [[0.05, 0.05, 0.05]], atol=1e-6)
    finally:
        m.destroy()
    with pytest.raises(tibki.ScanError, match="non-negative"):
        tibki.BKIMap.from_counts(cfg, keys, -counts)
    for bad in (np.nan, np.inf):  # the kernel checks what it adds on load: each bad value is refused
        with pytest.raises(tibki.ScanError, match="1 count.*not finite"):
            tibki.BKIMap.from_counts(cfg, keys, np.where(counts == 4.0, bad, counts).astype(np.float32))
    with pytest.raises(tibki.ExtentError, match="outside this map's key range"):
        tibki.BKIMap.from_counts(cfg, keys + np.array([10 ** 6, 0, 0], np.int32), counts)
    with pytest.raises(tibki.ScanError, match=r"keys \(M, 3\) and counts \(M, 3\) expected"):
        tibki.BKIMap.from_counts(cfg, np.zeros((0, 2), np.int32), np.zeros((0, 3), np.float32))


def test_a_map_and_a_tiled_map_are_readable_maps(make_map, tmp_path):
    import json

    from tibki.distributed.tiled import MANIFEST, TILED_FORMAT, TILED_VERSION, TiledMap
    from tibki.io.readable import ReadableMap

    assert isinstance(make_map(MapConfig()), ReadableMap)
    (tmp_path / MANIFEST).write_text(json.dumps({"format": TILED_FORMAT, "version": TILED_VERSION,
                                                 "config": MapConfig().to_yaml(), "tile_voxels": [64] * 3,
                                                 "tiles": []}))
    assert isinstance(TiledMap(tmp_path), ReadableMap)
    assert not isinstance(mapfile, ReadableMap)
