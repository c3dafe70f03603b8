"""The tibki command line through typer's test runner."""
import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from conftest import assert_counts_close
from dataset_writers import room_scans, write_pcd_folder
from tibki import BKIMap, MapConfig
from tibki.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def pcd_folder(tmp_path_factory):
    return write_pcd_folder(tmp_path_factory.mktemp("pcd") / "scans", room_scans(4))


def fuse(args):
    result = runner.invoke(app, ["fuse", *map(str, args), "--no-progress"])
    assert result.exit_code == 0, result.output
    return result


def test_fuse_writes_map_config_summary_and_exports(pcd_folder, tmp_path):
    out = tmp_path / "out"
    fuse([pcd_folder, "-o", out, "--resolution", "0.2", "--ell", "0.4", "--max-range", "25",
          "--export", "csv,png,ply,bt"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scans_fused"] == 4 and summary["points_in"] > 0
    assert set(summary["voxels_by_state"]) == {"free", "occupied", "unknown"}
    assert sum(summary["voxels_by_state"].values()) == summary["voxels"] > 0
    assert set(summary["points_dropped"]) >= {"nonfinite", "out_of_extent", "max_range", "skipped_scans"}
    assert 0 < summary["seconds_fuse"] <= summary["seconds_total"]
    config = yaml.safe_load((out / "config.yaml").read_text())
    assert config["resolution"] == 0.2 and config["ell"] == 0.4 and config["max_range"] == 25
    for name in ("map.npz", "map.csv", "map.png", "map.ply", "map.bt"):
        assert (out / name).stat().st_size > 0, name
    header = (out / "map.csv").read_text().splitlines()[0]
    assert header == "x,y,z,prob,var,state,class"
    loaded = BKIMap.load(out / "map.npz")
    try:
        assert loaded.num_observed() == summary["voxels"]
    finally:
        loaded.destroy()


def test_scans_range_and_stride(pcd_folder, tmp_path):
    fuse([pcd_folder, "-o", tmp_path, "--scans", "1:4", "--stride", "2"])
    assert json.loads((tmp_path / "summary.json").read_text())["scans_fused"] == 2


def test_config_yaml_and_overrides(pcd_folder, tmp_path):
    cfg = tmp_path / "c.yaml"
    MapConfig(resolution=0.3, ell=0.6).save_yaml(cfg)
    fuse([pcd_folder, "-o", tmp_path / "o", "--config", cfg, "--ell", "0.5"])
    used = yaml.safe_load((tmp_path / "o" / "config.yaml").read_text())
    assert used["resolution"] == 0.3 and used["ell"] == 0.5


def test_bad_options_give_clear_errors(pcd_folder, tmp_path):
    result = runner.invoke(app, ["fuse", str(pcd_folder), "-o", str(tmp_path), "--resolution", "-1"])
    assert result.exit_code == 2 and "resolution" in result.output
    result = runner.invoke(app, ["fuse", str(tmp_path / "nothing"), "-o", str(tmp_path)])
    assert result.exit_code == 2 and "does not exist" in result.output
    result = runner.invoke(app, ["fuse", str(pcd_folder), "-o", str(tmp_path), "--export", "xyz"])
    assert result.exit_code == 2 and "xyz" in result.output


def test_corrupt_scan_raises_or_is_skipped(pcd_folder, tmp_path):
    import shutil

    folder = tmp_path / "scans"
    shutil.copytree(pcd_folder, folder)
    (folder / "scan_2.pcd").write_bytes((folder / "scan_2.pcd").read_bytes()[:300])
    result = runner.invoke(app, ["fuse", str(folder), "-o", str(tmp_path / "a"), "--no-progress"])
    assert result.exit_code == 2 and "scan_2.pcd" in result.output
    fuse([folder, "-o", tmp_path / "b", "--on-error", "skip"])
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["scans_fused"] == 3 and summary["points_dropped"]["skipped_scans"] == 1
    assert "scan_2.pcd" in summary["skipped_scans"][0]["source"]


def test_resume_ends_with_the_uninterrupted_map(pcd_folder, tmp_path):
    import shutil

    whole = tmp_path / "whole"
    fuse([pcd_folder, "-o", whole])
    folder = tmp_path / "scans"
    shutil.copytree(pcd_folder, folder)
    original = (folder / "scan_3.pcd").read_bytes()
    (folder / "scan_3.pcd").write_bytes(original[:300])  # the run dies at the third scan
    out = tmp_path / "resumed"
    result = runner.invoke(app, ["fuse", str(folder), "-o", str(out), "--checkpoint-every", "1", "--no-progress"])
    assert result.exit_code == 2
    assert json.loads((out / "checkpoint.json").read_text())["done"] == 2
    (folder / "scan_3.pcd").write_bytes(original)
    fuse([folder, "-o", out, "--checkpoint-every", "1", "--resume"])
    assert not (out / "checkpoint.json").exists()
    a, b = BKIMap.load(whole / "map.npz"), BKIMap.load(out / "map.npz")
    try:
        ta, tb = a.extract(), b.extract()
        assert len(ta) == len(tb) and b.scans_inserted == 4
        assert_counts_close(ta.keys, ta.counts, tb.keys, tb.counts, rtol=1e-5, atol=1e-5)
    finally:
        a.destroy()
        b.destroy()


def test_info_config_and_export(pcd_folder, tmp_path):
    fuse([pcd_folder, "-o", tmp_path])
    result = runner.invoke(app, ["info", str(tmp_path / "map.npz")])
    assert result.exit_code == 0 and "observed voxels" in result.output
    result = runner.invoke(app, ["config"])
    assert result.exit_code == 0 and MapConfig.from_dict(yaml.safe_load(result.output)) == MapConfig()
    result = runner.invoke(app, ["config", "--preset", "la3dm_sim_structured"])
    assert "max_range: 8.0" in result.output
    result = runner.invoke(app, ["export", str(tmp_path / "map.npz"), "--to", "csv", "-o", str(tmp_path / "m.csv")])
    assert result.exit_code == 0
    rows = (tmp_path / "m.csv").read_text().splitlines()
    assert len(rows) - 1 == json.loads((tmp_path / "summary.json").read_text())["voxels"]
    result = runner.invoke(app, ["info", str(tmp_path / "summary.json")])
    assert result.exit_code == 2 and "summary.json" in result.output


def test_fuse_a_carmen_log_into_a_2d_map(tmp_path):
    from dataset_writers import write_carmen_log

    ranges = np.full(90, 3.0)
    ranges[::10] = 81.83
    log = write_carmen_log(tmp_path / "log.txt", [(ranges, (0.0, 0.0, 0.0), 1.0), (ranges, (0.5, 0.0, 0.1), 2.0)])
    fuse([log, "-o", tmp_path / "o", "--max-range", "20", "--export", "png"])
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["voxels_by_state"]["occupied"] > 0
    assert yaml.safe_load((tmp_path / "o" / "config.yaml").read_text())["dim"] == 2
