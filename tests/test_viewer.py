"""tibki view: what is drawn (scene.py: layers, level of detail, trajectory) and a headless screenshot of a
known map (Polyscope on EGL, Mesa's llvmpipe) with the class colours where the voxels must be."""
import numpy as np
import pytest
from typer.testing import CliRunner

from tibki import BKIMap, MapConfig
from tibki.core.errors import TibkiError
from tibki.run.cli import app
from tibki.viewer import level_of_detail, map_layers, trajectory_near

runner = CliRunner()


def test_level_of_detail_merges_cells_of_two_voxels_keeping_the_highest():
    keys = np.array([[x, y, z] for x in range(4) for y in range(4) for z in (0, 1)])
    level, picked = level_of_detail(keys, 16)
    assert level == 1 and len(picked) == 4  # 4 × 4 × 2 voxels (32 > 16) → 2 × 2 × 1 cells
    assert np.all(keys[picked, 2] == 1)  # each cell shown by its highest voxel
    assert sorted(map(tuple, keys[picked] >> 1)) == sorted({tuple(k) for k in keys >> 1})
    assert level_of_detail(keys, 32)[0] == 0
    level, picked = level_of_detail(np.array([[-1, -1, -1], [-2, -2, -2], [0, 0, 0]]), 2)
    assert level == 1 and len(picked) == 2  # −1 and −2 share the cell −1 (floor), 0 is its own


@pytest.fixture
def two_plates(tmp_path):
    """A semantic map (3 classes) of two level plates seen from above: class 1 on x ∈ [0, 2), class 2 on
    x ∈ [3, 5), both y ∈ [0, 2), at z = 0."""
    grid = np.stack(np.meshgrid(np.arange(0.025, 2, 0.05), np.arange(0.025, 2, 0.05)), -1).reshape(-1, 2)
    points = np.vstack([np.c_[grid, np.zeros(len(grid))], np.c_[grid + [3.0, 0.0], np.zeros(len(grid))]])
    labels = np.repeat([1, 2], len(grid))
    m = BKIMap(MapConfig(num_class=3, resolution=0.1, ell=0.2, free_resolution=0.5))
    try:
        m.insert_scan(points, origin=np.array([2.5, 1.0, 3.0]), labels=labels)
        path = tmp_path / "plates.npz"
        m.save(path)
        table = m.extract()
    finally:
        m.destroy()
    return path, table


def test_layers_of_a_map(two_plates, tmp_path):
    path, table = two_plates
    layers = {layer.name: layer for layer in map_layers(table, "class", ["occupied"])}
    occupied = layers["occupied"]
    assert occupied.enabled and not layers["free"].enabled and occupied.level == 0
    assert len(occupied.centers) == int(np.sum(table.state == 1))
    left = occupied.centers[:, 0] < 2.5
    assert np.all(occupied.colors[left] == occupied.colors[left][0]) and not np.allclose(
        occupied.colors[left][0], occupied.colors[~left][0])
    with pytest.raises(TibkiError, match="--show takes"):
        map_layers(table, "class", ["walls"])
    with pytest.raises(TibkiError, match="--color-by"):
        map_layers(table, "rainbow")
    assert trajectory_near(path) is None
    np.savetxt(tmp_path / "poses.txt", np.tile(np.eye(4)[:3].reshape(-1), (3, 1)) + [0, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 3])
    assert np.allclose(trajectory_near(path), [[1, 2, 3]] * 3)


def test_screenshot_shows_each_class_colour_where_its_plate_is(two_plates, tmp_path):
    pytest.importorskip("polyscope")
    import matplotlib
    from PIL import Image

    path, _ = two_plates
    png = tmp_path / "plates.png"
    result = runner.invoke(app, ["view", str(path), "--screenshot", str(png), "--color-by", "class",
                                 "--shading", "flat"])
    if result.exit_code != 0 and "polyscope cannot start" in result.output:
        pytest.skip(f"no EGL here: {result.output.strip()}")
    assert result.exit_code == 0, result.output
    image = np.asarray(Image.open(png).convert("RGB")).astype(np.int32)
    rows, cols = np.indices(image.shape[:2])
    found = {}
    for label in (1, 2):
        colour = np.round(255 * np.array(matplotlib.colormaps["tab20"](label)[:3]))
        near = np.abs(image - colour).max(axis=2) <= 12  # flat shading: the colour as given
        assert near.mean() > 0.05, f"class {label}'s colour covers {near.mean():.3f} of the picture"
        found[label] = cols[near]
    assert np.percentile(found[1], 99) < np.percentile(found[2], 1)  # class 1's plate left of class 2's
    gap = (cols > np.percentile(found[1], 99) + 5) & (cols < np.percentile(found[2], 1) - 5)
    assert np.all(image[gap].min(axis=1) >= 240)  # between the plates: the white background


def test_view_refuses_a_2d_map_and_a_folder(tmp_path):
    m = BKIMap(MapConfig(dim=2, resolution=0.1))
    try:
        m.insert_scan(np.array([[1.0, 0.0]]), origin=np.zeros(2))
        m.save(tmp_path / "flat.npz")
    finally:
        m.destroy()
    pytest.importorskip("polyscope")
    result = runner.invoke(app, ["view", str(tmp_path / "flat.npz"), "--screenshot", str(tmp_path / "x.png")])
    assert result.exit_code == 2 and "draws 3-D maps" in result.output
    result = runner.invoke(app, ["view", str(tmp_path / "flat.npz"), "--screenshot", str(tmp_path)])
    assert result.exit_code == 2 and "is a folder" in result.output


def test_live_view_draws_the_map_as_a_run_fuses_it(tmp_path):
    """fuse --visualize's LiveView, headless: after a run of four scans its picture shows the map's voxels."""
    pytest.importorskip("polyscope")
    from PIL import Image

    from dataset_writers import room_scans, write_pcd_folder
    from tibki.run.fusion import FusionRun, RunHooks, plan_run
    from tibki.viewer import polyscope_view
    from tibki.viewer.live import LiveView

    class CountingView(LiveView):
        def scan(self, scan, bki_map):
            seen.append(len(bki_map.extract()))
            super().scan(scan, bki_map)

    seen = []
    folder = write_pcd_folder(tmp_path / "scans", room_scans(4))
    try:
        live = CountingView(map_every=2, headless=True, screenshot=tmp_path / "live.png")
    except TibkiError as exc:
        pytest.skip(str(exc))
    plan = plan_run(folder, outdir=tmp_path / "out", overrides={"resolution": 0.2, "ell": 0.4, "max_range": 25.0})
    FusionRun(plan, hooks=RunHooks(echo=lambda line: None, warn=lambda line: None, watcher=live)).run()
    assert len(seen) == 4 and seen == sorted(seen) and seen[0] > 0  # once a scan, the map growing
    image = np.asarray(Image.open(tmp_path / "live.png").convert("RGB"))
    assert (image.min(axis=2) < 200).mean() > 0.02  # the map's voxels cover the picture, not a blank window
    assert polyscope_view.start.started is True


def test_a_window_without_a_display_is_one_line_before_any_work(tmp_path, monkeypatch):
    pytest.importorskip("polyscope")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    result = runner.invoke(app, ["view", str(tmp_path / "absent.npz")])
    assert result.exit_code == 2 and "needs a display" in result.output and "--screenshot" in result.output
    result = runner.invoke(app, ["fuse", str(tmp_path / "absent"), "--visualize", "--no-progress"])
    assert result.exit_code == 2 and "needs a display" in result.output  # before the dataset is even looked at
