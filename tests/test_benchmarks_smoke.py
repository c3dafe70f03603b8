"""The benchmark scripts run end to end at a tiny size (a smoke test: no timing is asserted)."""
import pytest

from conftest import DATA, load_script

pytestmark = pytest.mark.slow  # (3 min in all: `pytest -m slow`, which CI runs)


def load(name):
    return load_script("benchmarks", name)


def test_bench_insert_tiny(tmp_path):
    # its own process: the K = 20 workload builds a tree of its own (see run_script)
    report = run_script("bench_insert", tmp_path)
    results = {r["workload"]: r for r in report["results"]}
    for name in ("lidar_tiny", "lidar_tiny_k20"):
        assert results[name]["training_points"] > 0 and results[name]["voxel_updates_per_point"] > 10
        assert results[name]["tibki_update_training_points_per_s"] > 0 and results[name]["ratio_update_vs_numpy"] > 0
    if DATA.is_dir():
        assert {"sim_structured_12", "intel_2d_20"} <= set(results)
        assert 5 < results["intel_2d_20"]["voxel_updates_per_point"] < 40  # a disc of radius ℓ / 0.135 m cells
    drive = report["octomap_drive"]
    assert drive is None or (drive["scans"] == 3 and drive["ratio_vs_octomap_min"] > 0)


def test_bench_suite_tiny(tmp_path):
    result = load("bench_suite").main(["--tiny", "--out", str(tmp_path)])
    assert (tmp_path / "suite_tiny.json").is_file()
    assert {v["figure"] for v in result["targets"]} >= {"update_training_points_per_s", "lidar_scans_per_s"}
    assert all(v["measured"] > 0 for v in result["targets"] if v["figure"] != "first_scan_overhead_s")


def run_script(name: str, tmp_path, *args) -> dict:
    """benchmarks/NAME.py --tiny --json … in a process of its own (scripts that build maps of other leaf
    sizes build trees of their own, and a test process has few to spare: see TIBKI_MAX_TREES); its JSON."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    run = subprocess.run([sys.executable, str(script), "--tiny", "--json", str(tmp_path / "r.json"), *args],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    return json.loads((tmp_path / "r.json").read_text())


def test_bench_layout_tiny(tmp_path, taichi_runtime):
    from tibki.core.runtime import pointer_snodes_supported

    result = run_script("bench_layout", tmp_path, "--arch", taichi_runtime)
    sparse = pointer_snodes_supported()  # the leaf study and the pointer layout need pointer SNodes
    assert [r["leaf"] for r in result["leaf"]] == ([4, 8] if sparse else [])
    assert all(r["training_points_per_s"] > 0 for r in result["leaf"])
    layouts = {r["layout"]: r for r in result["layouts"]}
    assert set(layouts) == {"hashed", "dense"} | ({"pointer"} if sparse else set())
    assert len({r["observed_voxels"] for r in layouts.values()}) == 1  # the same map in every layout


def test_study_defaults_tiny(tmp_path):
    report = load("study_defaults").main(["--tiny", "-o", str(tmp_path)])
    assert (tmp_path / "defaults_study_tiny.md").is_file()
    assert set(report["mean"]) == {"original", "ell=0.3", "ell=0.5"}
    assert all(0.5 <= v["auc"] <= 1 for v in report["mean"].values())


def test_bench_dask_tiny(tmp_path):
    import pytest

    pytest.importorskip("distributed")
    result = load("bench_dask").main(["--tiny", "--max-workers", "2", "--json", str(tmp_path / "d.json")])
    assert [(c["workers"], c["chunk_size"]) for c in result["clusters"]] == [(1, 4), (2, 2)]  # one chunk per worker
    assert [c["chunk_size"] for c in result["chunk_sweep_2_workers"]] == [1]
    runs = result["clusters"] + result["chunk_sweep_2_workers"]
    assert {c["voxels"] for c in runs} == {result["merge"]["voxels_out"]}


def test_bench_memory_tiny(tmp_path):
    """In a process of its own: its eight candidate maps are trees of their own (see TIBKI_MAX_TREES)."""
    result = run_script("bench_memory", tmp_path)
    rows = {r["candidate"]: r for r in result["memory"]}
    # counts, not times: 2³ blocks hold fewer empty voxels than 4³; f16 about half the bytes of f32
    # (a little more: it drops voxels of tiny mass)
    assert rows["2³ f32"]["bytes_per_observed_voxel"] < rows["4³ f32"]["bytes_per_observed_voxel"]
    assert rows["2³ f16"]["bytes_per_observed_voxel"] < 0.55 * rows["2³ f32"]["bytes_per_observed_voxel"]
    exact = {r["candidate"]: r for r in result["exactness"]}
    assert exact["2³ f32"]["max_rel_error"] < 1e-4 and exact["2³ f32"]["voxels_missing"] == 0


def test_bench_mapfile_tiny(tmp_path):
    runs = load("bench_mapfile").main(["--tiny", "--json", str(tmp_path / "m.json")])["runs"]
    assert (tmp_path / "m.json").is_file() and [r["num_class"] for r in runs] == [2, 5]
    result = runs[0]
    assert result["voxels"] > 0 and result["load_same_voxels"]
    assert result["file_MB"] > 0 and result["save_MB_per_s"] > 0 and result["load_MB_per_s"] > 0
    assert result["old_file_MB"] < result["file_MB"]  # the old save deflated; the new one stores
    assert {c["codec"] for c in result["codecs"]} >= {"zlib-1", "zlib-6"}


def test_bench_dynamics_tiny(tmp_path):
    result = run_script("bench_dynamics", tmp_path, "--rounds", "1")
    rows = {row["map"]: row for row in result["rows"]}
    assert set(rows) == {"static", "dbki", "forgetting", "clamping"} and 0 < result["moving_share"] < 1
    # the same scans make the same training points whatever the model
    assert len({row["training_points"] for row in rows.values()}) == 1
    assert rows["static"]["cost_per_point_vs_static"] == 1.0 and all(r["min_s"] > 0 for r in rows.values())


def test_bench_startup_tiny(tmp_path):
    report = run_script("bench_startup", tmp_path)
    phases = report["phases_s"]
    assert report["scans"] == 3 and phases["total"] > 0
    assert phases["total"] >= sum(v for k, v in phases.items() if k != "total") - 1e-6  # the phases add up


def test_study_dynamic_tiny(tmp_path):
    """The dynamic study tunes on one small world and reports on another, with estimated flow too; its ghost
    causes add up."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "study_dynamic.py"
    run = subprocess.run([sys.executable, str(script), "--tiny", "--candidates", "default,reach=0.5", "--flow",
                          "estimate", "-o", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    out = json.loads((tmp_path / "dynamic_study_tiny.json").read_text())
    assert out["chosen"] in ("default", "reach=0.5") and len(out["tuning"]) == len(out["held_out"]) == 1
    for row in out["tuning"] + out["held_out"]:
        bki = row["maps"]["bki"]
        assert bki["ghosts"] > 0 and bki["ghosts_removed"] == 0.0 and bki["static_auc_change"] == 0.0
        assert row["maps"]["default"]["ghosts_removed"] > 0.5  # the scene-flow model removes most of them
        for name, metrics in row["maps"].items():
            causes = metrics.get("causes")
            if causes and causes["ghosts"]:
                assert causes["ghosts"] == metrics["ghosts"]
                assert sum(causes.get(k, 0) for k in ("car fast", "car slow", "pedestrian fast", "pedestrian slow")) \
                    == causes["ghosts"]
                assert causes["seen free since"] + causes["unseen since"] == causes["ghosts"]
                assert sum(causes[k] for k in ("within ell of a mover now", "within ell of the static scene",
                                               "stood still there", "other")) == causes["ghosts"]
    held = out["held_out"][0]
    assert held["maps"]["estimated"]["ghosts_removed"] > 0.5  # with estimated flow too
    error = held["flow_error"]
    assert error["moving"] > 0 and 0 <= error["epe_median"] < error["speed_mean"]
    assert (tmp_path / "dynamic_study_tiny.md").read_text().count("| street:") == 6  # 4 tables, and 2 of estimated flow
