"""The benchmark scripts run end to end at a tiny size (a smoke test: no timing is asserted)."""
from conftest import load_script


def load(name):
    return load_script("benchmarks", name)


def test_bench_insert_tiny(tmp_path):
    results = load("bench_insert").main(["--tiny", "--json", str(tmp_path / "r.json")])
    assert (tmp_path / "r.json").is_file()
    first = results[0]
    assert first["training_points"] > 0 and first["voxel_updates_per_point"] > 10
    assert first["tibki_update_training_points_per_s"] > 0 and first["ratio_update_vs_numpy"] > 0


def test_bench_suite_tiny(tmp_path):
    result = load("bench_suite").main(["--tiny", "--out", str(tmp_path)])
    assert (tmp_path / "suite_tiny.json").is_file()
    assert {v["figure"] for v in result["targets"]} >= {"update_training_points_per_s", "lidar_scans_per_s"}
    assert all(v["measured"] > 0 for v in result["targets"] if v["figure"] != "first_scan_overhead_s")


def test_bench_layout_tiny():
    from tibki.runtime import pointer_snodes_supported

    result = load("bench_layout").main(["--tiny"])
    sparse = pointer_snodes_supported()  # the leaf study and the sparse layout need pointer SNodes
    assert [r["leaf"] for r in result["leaf"]] == ([4, 8] if sparse else [])
    assert all(r["training_points_per_s"] > 0 for r in result["leaf"])
    layouts = {r["layout"]: r for r in result["layouts"]}
    assert set(layouts) == {"hashed", "dense"} | ({"sparse"} if sparse else set())
    assert len({r["observed_voxels"] for r in layouts.values()}) == 1  # the same map in every layout


def test_study_defaults_tiny(tmp_path):
    report = load("study_defaults").main(["--tiny", "-o", str(tmp_path)])
    assert (tmp_path / "defaults_study_tiny.md").is_file()
    assert set(report["mean"]) == {"original", "ell=0.3", "ell=0.5"}
    assert all(0.5 <= v["auc"] <= 1 for v in report["mean"].values())


def test_bench_dask_tiny(tmp_path):
    import pytest

    pytest.importorskip("distributed")
    result = load("bench_dask").main(["--tiny", "--json", str(tmp_path / "d.json")])
    assert [c["workers"] for c in result["clusters"]] == [1, 2]
    assert result["clusters"][0]["voxels"] == result["clusters"][1]["voxels"] == result["merge"]["voxels_out"]


def test_bench_mapfile_tiny(tmp_path):
    runs = load("bench_mapfile").main(["--tiny", "--json", str(tmp_path / "m.json")])["runs"]
    assert (tmp_path / "m.json").is_file() and [r["num_class"] for r in runs] == [2, 5]
    result = runs[0]
    assert result["voxels"] > 0 and result["load_same_voxels"]
    assert result["file_MB"] > 0 and result["save_MB_per_s"] > 0 and result["load_MB_per_s"] > 0
    assert result["old_file_MB"] < result["file_MB"]  # the old save deflated; the new one stores
    assert {c["codec"] for c in result["codecs"]} >= {"zlib-1", "zlib-6"}
