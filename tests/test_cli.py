"""The tibki command line through typer's test runner."""
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from conftest import CHILD_CWD, assert_counts_close
from dataset_writers import room_scans, write_pcd_folder
from tibki import BKIMap, MapConfig
from tibki.run.cli import app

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
    from tibki.io.fileio import temp_path

    # what a run killed during its exports leaves: temporaries and the summary of the run before
    stale = [tmp_path / ".map.npz.k2j4h8x1.tibki-tmp", temp_path(tmp_path / "map.ply", ".ply")]
    for path in stale:
        path.write_bytes(b"half a file")
    (tmp_path / "summary.json").write_text('{"scans_fused": 99}')
    fuse([pcd_folder, "-o", tmp_path, "--scans", "1:4", "--stride", "2"])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["scans_fused"] == 2
    assert summary["arch"] == "cpu" and summary["arch_requested"] == "cpu"  # the backend that ran
    assert not any(path.exists() for path in stale)


def test_a_selection_of_no_scan_is_refused(pcd_folder, tmp_path):
    result = runner.invoke(app, ["fuse", str(pcd_folder), "-o", str(tmp_path / "o"), "--scans", "10:20"])
    assert result.exit_code == 2
    assert result.output.strip() == f"error: --scans 10:20 selects no scan: '{pcd_folder}' has 4 scan(s), 0 … 3"
    assert not (tmp_path / "o").exists()  # refused before the output folder is made


def write_scans_with_points(folder, scans, replace):
    """The room scans as a PCD folder, with scan i's points replaced by replace[i]."""
    return write_pcd_folder(folder, [(replace.get(i, points), origin) for i, (points, origin) in enumerate(scans)])


@pytest.fixture(scope="module")
def two_scans():
    return room_scans(2)


def test_a_scan_with_no_usable_point_is_warned_about(two_scans, tmp_path):
    nan = np.full_like(two_scans[1][0], np.nan)
    folder = write_scans_with_points(tmp_path / "scans", two_scans, {1: nan})
    result = fuse([folder, "-o", tmp_path / "o"])
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1
    assert warnings[0].startswith(f"warning: scan 1 ({folder / 'scan_2.pcd'}): no usable point: {len(nan)} in, "
                                  f"{len(nan)} not finite, 0 outside the map extent, 0 beyond max_range")
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["scans_fused"] == 2


@pytest.mark.parametrize("case", ["all_nan", "out_of_extent", "all_skipped"])
def test_nothing_fused_is_an_error(two_scans, tmp_path, case):
    points = two_scans[0][0]
    replace = {"all_nan": {0: np.full_like(points, np.nan), 1: np.full_like(points, np.nan)},
               "out_of_extent": {0: points + [1e7, 0, 0], 1: points + [0, 0, -1e7]},
               "all_skipped": {}}[case]
    folder = write_scans_with_points(tmp_path / "scans", two_scans, replace)
    if case == "all_skipped":
        for pcd in folder.glob("*.pcd"):
            pcd.write_bytes(pcd.read_bytes()[:300])
    out = tmp_path / "o"
    result = runner.invoke(app, ["fuse", str(folder), "-o", str(out), "--no-progress", "--on-error", "skip"])
    assert result.exit_code == 2, result.output
    error = result.stderr.strip().splitlines()[-1]
    assert error.startswith("error: nothing was fused: 2 scan(s) selected, ") and error.endswith("no map written")
    expected = {"all_nan": f"{2 * len(points)} not finite", "out_of_extent": f"{2 * len(points)} outside the map extent",
                "all_skipped": "2 skipped as unreadable"}[case]
    assert expected in error
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning:")]
    # one per scan with no usable point, and for out_of_extent the count and share of dropped points
    assert len(warnings) == {"all_skipped": 0, "all_nan": 2, "out_of_extent": 3}[case]
    if case == "out_of_extent":
        assert f"{2 * len(points)} of {2 * len(points)} points (100.0%) lay outside the map extent" in warnings[-1]
    assert not (out / "map.npz").exists() and not (out / "summary.json").exists()


def readonly_folder(tmp_path):
    """A folder this process cannot write: a chmod 555 folder, or /sys where root writes anyway."""
    folder = tmp_path / "readonly"
    folder.mkdir()
    folder.chmod(0o555)
    for candidate in (folder, Path("/sys")):
        try:
            (candidate / "tibki-probe").write_text("")
        except OSError:
            return candidate
        (candidate / "tibki-probe").unlink()
    pytest.skip("no folder here is read-only to this process")


def test_bad_output_folders_and_exports_are_refused_before_fusing(pcd_folder, tmp_path):
    from dataset_writers import write_carmen_log

    readonly = readonly_folder(tmp_path)
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    log = write_carmen_log(tmp_path / "log.txt", [(np.full(90, 3.0), (0.0, 0.0, 0.0), 1.0)])
    cases = [([pcd_folder, "-o", readonly], f"error: output folder '{readonly}' is not writable"),
             ([pcd_folder, "-o", readonly / "sub"], f"error: cannot create output folder '{readonly / 'sub'}'"),
             ([pcd_folder, "-o", a_file], f"error: output folder '{a_file}' is a file, not a folder"),
             ([log, "-o", tmp_path / "c", "--export", "png,bt"],
              "error: bt export (an OctoMap tree) needs a 3-D map; this map is 2-D (use csv, ply or png)")]
    for args, message in cases:
        result = runner.invoke(app, ["fuse", *map(str, args), "--no-progress"])
        assert result.exit_code == 2 and result.output.startswith(message), result.output
        assert len(result.output.strip().splitlines()) == 1, result.output  # no fusion ran: no bar, no Taichi
    assert not (tmp_path / "c").exists()


def test_export_and_query_write_errors_are_one_line(tmp_path, make_map):
    from tibki.io.mapfile import save_counts

    save_counts(tmp_path / "m.npz", MapConfig(resolution=0.1), np.array([[-53, 0, 0], [10, 2, 3]], np.int32),
                np.array([[0, 9], [9, 0]], np.float32))
    result = runner.invoke(app, ["export", str(tmp_path / "m.npz"), "--to", "csv", "-o", str(tmp_path)])
    assert result.exit_code == 2 and result.output.startswith(f"error: -o '{tmp_path}' is a folder"), result.output
    np.save(tmp_path / "q.npy", np.zeros((2, 3)))
    missing = tmp_path / "no" / "q.csv"
    result = runner.invoke(app, ["query", str(tmp_path / "m.npz"), "--points", str(tmp_path / "q.npy"),
                                 "-o", str(missing)])
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [f"error: No such file or directory: '{missing}'"]


def test_info_bounds_are_rounded_to_the_resolution(tmp_path):
    from tibki.io.mapfile import save_counts

    save_counts(tmp_path / "m.npz", MapConfig(resolution=0.1), np.array([[-53, 0, 0], [10, 2, 3]], np.int32),
                np.array([[0, 9], [9, 0]], np.float32))
    result = runner.invoke(app, ["info", str(tmp_path / "m.npz")])
    assert result.exit_code == 0
    assert "bounds: [-5.3, 0.0, 0.0] … [1.1, 0.3, 0.4] m" in result.output  # -53 × 0.1 = -5.300000000000001


def test_bad_yaml_is_one_line(pcd_folder, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("resolution: 0.2\nell: a: b\n")
    result = runner.invoke(app, ["fuse", str(pcd_folder), "-o", str(tmp_path / "o"), "--config", str(bad)])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: config file '{bad}' is not valid YAML")


def test_an_arch_that_does_not_start_is_refused(pcd_folder, tmp_path):
    """Taichi falls back to the CPU without an error where CUDA is missing; the CLI must not."""
    import subprocess
    import sys

    def tibki_fuse(out, arch):
        code = "import sys; from tibki.run.cli import main; sys.argv[0] = 'tibki'; main()"
        return subprocess.run([sys.executable, "-c", code, "fuse", str(pcd_folder), "-o", str(out), "--arch", arch,
                               "--no-progress", "--threads", "1", "--scans", "0:1"],
                              capture_output=True, text=True, timeout=300, cwd=CHILD_CWD)

    out = tmp_path / "o"
    run = tibki_fuse(out, "cuda")
    if run.returncode == 0:  # a machine with CUDA: it must have run there, and say so
        assert json.loads((out / "summary.json").read_text())["arch"] == "cuda"
        return
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip().splitlines()[-1] == ("error: --arch cuda: Taichi could not start cuda here and fell "
                                                   "back to cpu; pass --arch auto to accept that, or --arch cpu")
    assert not (out / "map.npz").exists()
    run = tibki_fuse(tmp_path / "auto", "auto")  # no GPU here: auto accepts the CPU, says so, and records it
    assert run.returncode == 0, run.stderr
    assert "warning: --arch auto: CUDA did not start here; running on the CPU" in run.stderr
    summary = json.loads((tmp_path / "auto" / "summary.json").read_text())
    assert summary["arch"] == "cpu" and summary["arch_requested"] == "auto"
    result = runner.invoke(app, ["fuse", str(pcd_folder), "-o", str(out), "--arch", "tpu"])
    assert result.exit_code == 2 and "--arch must be one of cpu, cuda" in result.output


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
    (folder / "scan_3.pcd").write_bytes(original)  # a scan not yet fused may be fixed before resuming
    other = tmp_path / "other"
    shutil.copytree(folder, other)
    (other / "scan_1.pcd").write_bytes((other / "scan_1.pcd").read_bytes() + b"\n")
    refusals = [([other], f"another dataset: {folder.resolve()} (checkpoint) vs {other.resolve()} (this run)"),
                ([folder, "--scans", "0:3"], "another scan selection: 0:4:1 (checkpoint) vs 0:3:1 (this run)"),
                ([folder, "--stride", "2"], "another scan selection: 0:4:1 (checkpoint) vs 0:3:2 (this run)"),
                ([folder, "--ell", "0.7"], "another configuration: ell")]
    for args, reason in refusals:
        result = runner.invoke(app, ["fuse", *map(str, args), "-o", str(out), "--resume", "--no-progress"])
        assert result.exit_code == 2 and f"error: the checkpoint in {out} was made " in result.output, result.output
        assert reason in result.output and f"remove {out / 'checkpoint.json'}" in result.output
    held = (folder / "scan_1.pcd").read_bytes()
    (folder / "scan_1.pcd").write_bytes(held + b"\n")  # a scan the checkpoint holds has changed
    result = runner.invoke(app, ["fuse", str(folder), "-o", str(out), "--resume", "--no-progress"])
    assert result.exit_code == 2 and "other files: the names or sizes of the 2 scans it holds changed" in result.output
    (folder / "scan_1.pcd").write_bytes(held)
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


def test_the_scan_fingerprint_covers_the_held_scans_and_the_dataset_files(tmp_path):
    import shutil

    from tibki.run.checkpoints import scan_fingerprint
    from tibki.readers.scan import ScanReader

    class Files(ScanReader):
        def __init__(self, folder):
            self.files = sorted(folder.glob("*.bin"))

    folder = tmp_path / "seq"
    folder.mkdir()
    for i in range(3):
        (folder / f"{i}.bin").write_bytes(b"x" * (10 + i))
    (folder / "poses.txt").write_text("1 0 0 0\n")
    held = scan_fingerprint(folder, Files(folder), [0, 1])
    shutil.copytree(folder, tmp_path / "copy")
    assert scan_fingerprint(tmp_path / "copy", Files(tmp_path / "copy"), [0, 1]) == held  # names relative
    (folder / "2.bin").write_bytes(b"fixed later")  # not held: may change
    assert scan_fingerprint(folder, Files(folder), [0, 1]) == held
    assert scan_fingerprint(folder, Files(folder), [0, 2]) != held
    (folder / "poses.txt").write_text("1 0 0 0.5\n")
    assert scan_fingerprint(folder, Files(folder), [0, 1]) != held
    (folder / "poses.txt").write_text("1 0 0 0\n")
    (folder / "1.bin").write_bytes(b"y" * 12)
    assert scan_fingerprint(folder, Files(folder), [0, 1]) != held


def test_far_away_scans_fuse_to_the_map_of_the_same_scans_at_the_origin(tmp_path):
    """Scans 5·10⁶ m out (UTM-like, float64 in their PCDs): the map centres itself on them and keeps
    the near map's voxels; its config records the centre."""
    from test_far_away import write_float64_pcd

    shift = np.array([5.0e5, 5.0e6, 0.0])  # whole voxels, so that voxels compare one to one
    near, far = tmp_path / "near", tmp_path / "far"
    near.mkdir()
    far.mkdir()
    for i, (points, origin) in enumerate(room_scans(2), 1):
        write_float64_pcd(near / f"s_{i}.pcd", points.astype(np.float64), origin)
        write_float64_pcd(far / f"s_{i}.pcd", points.astype(np.float64) + shift, np.asarray(origin) + shift)
    fuse([near, "-o", tmp_path / "n"])
    fuse([far, "-o", tmp_path / "f"])
    config = yaml.safe_load((tmp_path / "f" / "config.yaml").read_text())
    assert config["map_center"][1] == pytest.approx(5.0e6, abs=100)
    a, b = BKIMap.load(tmp_path / "n" / "map.npz"), BKIMap.load(tmp_path / "f" / "map.npz")
    try:
        ta, tb = a.extract(), b.extract()
        shift_keys = np.round(shift / 0.1).astype(np.int64)
        near_states = {tuple(k): s for k, s in zip(ta.keys.tolist(), ta.state.tolist())}
        agree = [near_states.get(tuple(k)) == s for k, s in zip((tb.keys - shift_keys).tolist(), tb.state.tolist())]
        assert len(tb) == pytest.approx(len(ta), rel=1e-3) and np.mean(agree) >= 0.9999
    finally:
        a.destroy()
        b.destroy()


def test_original_config_files_layer_on_the_command_line(pcd_folder, tmp_path):
    from original_configs import LA3DM_DATASET, LA3DM_METHOD, write_config

    method = write_config(tmp_path, "bgkoctomap.yaml", LA3DM_METHOD)
    dataset = write_config(tmp_path, "sim_structured.yaml", LA3DM_DATASET + "max_range: 20\n")
    result = fuse([pcd_folder, "-o", tmp_path / "o", "--config", method, "--config", dataset,
                   "--state-rule", "largest_alpha"])
    config = yaml.safe_load((tmp_path / "o" / "config.yaml").read_text())
    assert (config["ell"], config["var_thresh"], config["max_range"], config["free_margin"]) == (0.2, 100.0, 20, 0.0)
    assert config["state_rule"] == "largest_alpha"
    not_used = [line for line in result.stderr.splitlines() if "not used by tibki" in line]
    assert len(not_used) == 1 and "block_depth" in not_used[0] and "topic" in not_used[0]


@pytest.mark.parametrize("args, match", [
    (["--map-center", "1,x,3"], "--map-center must be comma-separated numbers"),
    (["--extent", "100,100"], "'extent' needs 3 finite numbers"),
    (["--state-rule", "majority"], "'state_rule' must be one of"),
])
def test_bad_map_placement_and_state_rule_options(pcd_folder, tmp_path, args, match):
    result = runner.invoke(app, ["fuse", str(pcd_folder), "-o", str(tmp_path / "o"), "--no-progress", *args])
    assert result.exit_code == 2 and match in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_every_config_field_is_an_option_with_its_description(pcd_folder, tmp_path):
    """The parameter options come from MapConfig's fields: none is missing, each says what it is."""
    import dataclasses

    from tibki.run.cli_options import config_parameters, field_help, option_name

    parameters = {p.name for p in config_parameters()}
    assert parameters == {f.name for f in dataclasses.fields(MapConfig)} - {"dim"}
    helps = field_help()
    assert all(helps.get(name) for name in parameters), [n for n in parameters if not helps.get(n)]
    assert option_name("prior_A") == "--prior-a"
    fuse([pcd_folder, "-o", tmp_path / "o", "--free-margin", "0.2", "--free-span", "3", "--max-range-free",
          "--priors", "0.01,0.002", "--max-range", "20"])
    config = yaml.safe_load((tmp_path / "o" / "config.yaml").read_text())
    assert (config["free_margin"], config["free_span"], config["max_range_free"]) == (0.2, 3, True)
    assert config["priors"] == [0.01, 0.002] and config["dim"] == 3


def test_a_run_from_a_script_through_the_plan(pcd_folder, tmp_path):
    """The run object that `tibki fuse` uses, without the command line: plan, then run."""
    from tibki.run.fusion import FusionRun, RunHooks, plan_run

    lines = []
    plan = plan_run(pcd_folder, overrides={"resolution": 0.2, "ell": 0.4}, scans="1:3", outdir=tmp_path / "run",
                    exports=["csv"])
    assert plan.fmt == "pcd" and plan.indices == [1, 2] and plan.config.map_center is not None
    summary = FusionRun(plan, hooks=RunHooks(echo=lines.append, warn=lines.append)).run()
    assert summary["scans_fused"] == 2 and (tmp_path / "run" / "map.csv").is_file()
    assert len(lines) == 1 and lines[0].startswith("2 scans")


def test_python_dash_m_tibki_is_the_command(tmp_path):
    import subprocess
    import sys

    # (from another folder: in the repository's root `-m tibki` would find the source folder tibki/,
    # which lacks tibki.kernels, before an installed, non-editable tibki)
    run = subprocess.run([sys.executable, "-m", "tibki", "fuse", "--help"], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path)
    assert run.returncode == 0 and "--chunk-size" in run.stdout


def test_query_reads_the_exports_own_csv_and_plain_text(tmp_path, make_map, rng):
    """tibki query takes what tibki export --to csv writes (a header, commas, text columns), comma- or
    whitespace-separated numbers, and the .npy of the same points, with the same answers; a row that is
    not numbers is named in one line (not numpy's advice)."""
    m = make_map(MapConfig(resolution=0.2, ell=0.4))
    m.insert_scan(rng.uniform(-2, 2, (400, 3)).astype(np.float32), origin=[0, 0, 0])
    m.save(tmp_path / "m.npz")
    assert runner.invoke(app, ["export", str(tmp_path / "m.npz"), "--to", "csv", "-o",
                               str(tmp_path / "m.csv")]).exit_code == 0
    centers = np.loadtxt(tmp_path / "m.csv", delimiter=",", skiprows=1, usecols=(0, 1, 2), ndmin=2)
    np.save(tmp_path / "q.npy", centers)
    np.savetxt(tmp_path / "q.txt", centers, header="query points")  # '# query points', then x y z
    np.savetxt(tmp_path / "q_commas.txt", centers, delimiter=",")
    answers = {}
    for name in ("m.csv", "q.npy", "q.txt", "q_commas.txt"):
        result = runner.invoke(app, ["query", str(tmp_path / "m.npz"), "--points", str(tmp_path / name)])
        assert result.exit_code == 0, (name, result.output)
        answers[name] = result.output.strip().splitlines()
    assert len(answers["m.csv"]) == len(centers) + 1
    assert answers["m.csv"] == answers["q.npy"] == answers["q.txt"] == answers["q_commas.txt"]
    exported = (tmp_path / "m.csv").read_text().strip().splitlines()[1:]  # x,y,z,prob,var,state,class
    assert [a.rsplit(",", 1)[0] for a in answers["m.csv"][1:]] == exported  # the same posterior, and observed
    (tmp_path / "bad.csv").write_text("x,y,z\n1,2,3\n4,five,6\n")
    result = runner.invoke(app, ["query", str(tmp_path / "m.npz"), "--points", str(tmp_path / "bad.csv")])
    assert result.exit_code == 2 and len(result.output.strip().splitlines()) == 1, result.output
    assert "row 3" in result.output and "usecols" not in result.output
    (tmp_path / "named.csv").write_text("a,b\n1,2\n")
    result = runner.invoke(app, ["query", str(tmp_path / "m.npz"), "--points", str(tmp_path / "named.csv")])
    assert result.exit_code == 2 and "no column 'x'" in result.output, result.output
