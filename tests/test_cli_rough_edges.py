"""Rough edges of the `tibki` command: each input here once gave a wrong map or a confusing message."""
import fcntl
import json
import os

import numpy as np
import pytest
from typer.testing import CliRunner

from dataset_writers import room_scans, write_carmen_log, write_pcd
from tibki import MapConfig
from tibki.run.cli import app

runner = CliRunner()
SMALL = ["--resolution", "0.4", "--ell", "0.8", "--max-range", "8", "--no-progress"]  # a few thousand voxels


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def write_scans(folder, scans, labels=None):
    """scan_1.pcd … of (points, origin) world-frame scans, as given (empty or all at the origin too)."""
    folder.mkdir(parents=True)
    for i, (points, origin) in enumerate(scans, 1):
        write_pcd(folder / f"scan_{i}.pcd", np.asarray(points, np.float32).reshape(-1, 3), (*origin, 1.0, 0, 0, 0),
                  None if labels is None else labels[i - 1])
    return folder


@pytest.fixture(scope="module")
def scans():
    return room_scans(2)


@pytest.fixture(scope="module")
def folder(scans, tmp_path_factory):
    return write_scans(tmp_path_factory.mktemp("rough") / "scans", scans)


def errors(result):
    return [line for line in result.output.splitlines() if line.startswith("error:")]


def test_negative_scan_indices_and_threads_are_refused(folder, tmp_path):
    out = tmp_path / "o"
    for scans, name, value in (("-10:50", "START", -10), ("0:-1", "STOP", -1)):
        result = invoke("fuse", folder, "-o", out, f"--scans={scans}")
        assert result.exit_code == 2
        assert errors(result) == [f"error: --scans {scans}: {name} {value} is negative; scans count from 0 (first) "
                                  f"to 1 (last) and negative indices are not taken"]
    result = invoke("fuse", folder, "-o", out, "--threads", "-3")
    assert result.exit_code == 2 and errors(result) == ["error: --threads must be ≥ 0 (0: all CPU threads), got -3"]
    result = invoke("export", tmp_path / "m.npz", "--to", "csv", "-o", tmp_path / "m.csv", "--threads", "-1")
    assert result.exit_code == 2 and "--threads must be ≥ 0" in result.output
    assert not out.exists()


def test_empty_and_all_zero_scans_warn_and_the_run_goes_on(scans, tmp_path):
    (points, origin), (points_b, origin_b) = scans
    at_origin = np.tile(np.asarray(origin_b, np.float32), (len(points_b), 1))  # every return at the sensor
    folder = write_scans(tmp_path / "scans", [(points, origin), (np.zeros((0, 3)), origin_b), (at_origin, origin_b),
                                              (points_b, origin_b)])
    out = tmp_path / "o"
    result = invoke("fuse", folder, "-o", out, *SMALL)
    assert result.exit_code == 0, result.output
    warnings = [line for line in result.output.splitlines() if line.startswith("warning:")]
    assert warnings == [f"warning: scan 1 ({folder / 'scan_2.pcd'}): no usable point: the scan holds no point",
                        f"warning: scan 2 ({folder / 'scan_3.pcd'}): no usable point: {len(at_origin)} in, 0 not "
                        f"finite, 0 outside the map extent, 0 beyond max_range, {len(at_origin)} at the sensor origin"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scans_fused"] == 4 and summary["points_dropped"]["skipped_scans"] == 0  # counted as all-NaN is
    assert summary["points_in"] == len(points) + 2 * len(points_b)
    assert summary["points_dropped"]["sensor_origin"] == len(at_origin)


def test_resume_with_another_no_return_policy_is_refused(tmp_path, monkeypatch):
    from tibki.core.errors import ScanError
    from tibki.readers.carmen import CarmenLog

    ranges = np.full(90, 3.0)
    ranges[::3] = 81.83  # the no-return code: the policy changes the map
    log = write_carmen_log(tmp_path / "log.txt", [(ranges, (0.1 * i, 0.0, 0.0), float(i)) for i in range(4)])
    out = tmp_path / "o"
    read = CarmenLog.__getitem__

    def dies_at_the_third(self, index):
        if index == 2:
            raise ScanError("killed")
        return read(self, index)

    monkeypatch.setattr(CarmenLog, "__getitem__", dies_at_the_third)
    args = [log, "-o", out, "--checkpoint-every", "1", *SMALL]
    assert invoke("fuse", *args, "--no-return", "free").exit_code == 2
    assert json.loads((out / "checkpoint.json").read_text())["source"]["options"] == {"no_return": "free"}
    monkeypatch.setattr(CarmenLog, "__getitem__", read)
    result = invoke("fuse", *args, "--resume")  # the default policy, skip
    assert result.exit_code == 2
    assert errors(result) == [f"error: the checkpoint in {out} was made from another --no-return: free (checkpoint) "
                              f"vs skip (this run); remove {out / 'checkpoint.json'} to start afresh"]
    result = invoke("fuse", *args, "--resume", "--no-return", "free")
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["no_return"]["policy"] == "free" and summary["source"]["options"] == {"no_return": "free"}


def test_a_finished_map_of_another_configuration_is_kept_without_force(folder, tmp_path):
    out = tmp_path / "o"
    assert invoke("fuse", folder, "-o", out, *SMALL).exit_code == 0
    before = (out / "map.npz").read_bytes()
    result = invoke("fuse", folder, "-o", out, *SMALL, "--num-class", "5", "--resume")
    assert result.exit_code == 2
    assert errors(result) == [f"error: {out} holds a finished map made with another configuration: num_class 2 vs 5; "
                              f"pass --force to overwrite it, or choose another -o"]
    result = invoke("fuse", folder, "-o", out, *SMALL, "--scans", "0:1", "--resume")
    assert errors(result) == [f"error: {out} holds a finished map made from another scan selection: 0:2:1 (finished "
                              f"map) vs 0:1:1 (this run); pass --force to overwrite it, or choose another -o"]
    assert (out / "map.npz").read_bytes() == before and (out / "summary.json").is_file()
    assert invoke("fuse", folder, "-o", out, *SMALL, "--resume").exit_code == 0  # the same run may fuse it again
    result = invoke("fuse", folder, "-o", out, *SMALL, "--ell", "0.9", "--resume", "--force")
    assert result.exit_code == 0, result.output
    assert json.loads((out / "summary.json").read_text())["scans_fused"] == 2
    assert invoke("fuse", folder, "-o", out, *SMALL, "--scans", "0:1").exit_code == 0  # no --resume: a new map


def test_an_output_folder_in_use_by_another_run_is_refused(folder, tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    with open(out / ".tibki.lock", "w") as lock:  # what a running `tibki fuse -o out` holds
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        lock.write(f"{os.getpid()}\n")
        lock.flush()
        result = invoke("fuse", folder, "-o", out, *SMALL)
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [f"error: {out} is in use by another tibki run (pid {os.getpid()})"]
    assert not (out / "map.npz").exists()
    assert invoke("fuse", folder, "-o", out, *SMALL).exit_code == 0  # released: the folder is free again
    assert not (out / ".tibki.lock").exists()


def test_info_refuses_counts_that_are_not_finite(tmp_path):
    from tibki.io.mapfile import save_counts

    path = tmp_path / "m.npz"
    save_counts(path, MapConfig(resolution=0.1), np.array([[0, 0, 0], [1, 2, 3]], np.int32),
                np.array([[np.nan, 1], [1, 0]], np.float32))
    result = invoke("info", path)
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [f"error: map file '{path}': field 'counts' holds 1 value(s) that "
                                                  f"are negative or not finite; counts must be finite and non-negative"]


def test_labels_fused_as_occupancy_are_noted(scans, tmp_path):
    rng = np.random.default_rng(0)
    labels = [rng.integers(0, 4, len(points)) for points, _ in scans]
    labels[0][:4] = [0, 1, 2, 3]
    folder = write_scans(tmp_path / "scans", scans, labels)
    result = invoke("fuse", folder, "-o", tmp_path / "o", *SMALL)
    assert result.exit_code == 0, result.output
    notes = [line for line in result.output.splitlines() if line.startswith("note: the scans carry")]
    assert notes == ["note: the scans carry labels 0…3 (4 classes); without --num-class they are fused as occupancy"]
    result = invoke("fuse", folder, "-o", tmp_path / "p", *SMALL, "--num-class", "2")  # chosen: nothing to say
    assert result.exit_code == 0 and "note: the scans carry" not in result.output


def test_the_terminal_summary_hook_survives_a_tibki_without_kernels(monkeypatch):
    import sys

    import conftest

    lines = []

    class Reporter:
        write_line = staticmethod(lines.append)

    monkeypatch.setitem(sys.modules, "tibki.kernels.grid", None)  # importing it raises ModuleNotFoundError
    conftest.pytest_terminal_summary(Reporter())
    assert lines == []
    monkeypatch.undo()
    conftest.pytest_terminal_summary(Reporter())
    assert len(lines) == 1 and lines[0].startswith("tibki pointer trees built")
