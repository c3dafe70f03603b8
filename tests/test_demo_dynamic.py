"""`tibki demo --world dynamic` end to end at the tiny size, in a child process without open3d."""
import json

import pytest
from typer.testing import CliRunner

from tibki.run.cli import app
from tibki.evaluation.experiment import octomap_available
from without_open3d import run_cli_without_open3d

pytestmark = pytest.mark.slow  # the dynamic demo end to end (~35 s)


@pytest.fixture(scope="module")
def dynamic_demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("dynamic-demo")
    result = run_cli_without_open3d(["demo", "--world", "dynamic", "--size", "tiny", "--threads", "2", "-o", out])
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Traceback" not in result.stderr and "fused bki" in result.stdout
    return out, result.stdout, json.loads((out / "metrics.json").read_text())


def test_dynamic_demo_writes_its_files_and_static_bki_leaves_a_trail(dynamic_demo):
    out, _, summary = dynamic_demo
    for name in ("metrics.json", "world.json", "topdown.png"):
        assert (out / name).stat().st_size > 0, name
    results = summary["results"]
    assert summary["moving_points"] > 500 and results["voxels"]["moving_now"] > 100
    bki = results["bki"]
    # the static map keeps where the cars and pedestrians were, yet has the moving objects where they are now
    assert bki["ghosts"] > 1000 and bki["ghosts_removed"] == 0.0
    assert bki["moving_tp"] > 0.5 * results["voxels"]["moving_now"]
    assert 0.85 < bki["static_auc"] <= 1.0 and bki["static_iou"] > 0.3 and bki["static_miou"] > 0.2
    if octomap_available():   # OctoMap's ray clearing removes much of the trail, on a poorer static scene
        assert results["octomap"]["ghosts"] < bki["ghosts"] and results["octomap"]["static_auc"] < bki["static_auc"]


def test_dbki_and_forgetting_remove_the_trail_and_keep_the_static_scene(dynamic_demo):
    results = dynamic_demo[2]["results"]
    bki, dbki, forgetting = results["bki"], results["d-bki"], results["forgetting"]
    assert dbki["ghosts"] < 0.2 * bki["ghosts"] and dbki["ghosts_removed"] > 0.8   # tiny: 705 of 8,324; 92 %
    assert dbki["moving_iou"] > bki["moving_iou"]
    assert dbki["static_auc"] > bki["static_auc"] - 0.005   # issue 16: the static scene must not get worse
    assert forgetting["ghosts"] < bki["ghosts"]


def test_unknown_world_lists_dynamic(tmp_path):
    result = CliRunner().invoke(app, ["demo", "--size", "tiny", "--world", "moon", "-o", str(tmp_path)])
    assert result.exit_code == 2 and "unknown world 'moon'" in result.output and "'dynamic'" in result.output
