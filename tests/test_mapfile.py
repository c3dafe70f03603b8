"""Map files: round trip, atomic writes, clear errors for files that are not maps."""
import os

import numpy as np
import pytest

import tibki
from tibki import MapConfig, MapFileError
from tibki import fileio, mapfile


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
