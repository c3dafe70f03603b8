import pytest

from tibki import ConfigError, MapConfig, preset


def test_defaults_use_the_original_parameter_names():
    cfg = MapConfig()
    assert (cfg.resolution, cfg.sf2, cfg.ell, cfg.free_resolution, cfg.ds_resolution) == (0.1, 1.0, 0.3, 0.5, 0.1)
    assert cfg.free_margin == 0.1  # chosen by benchmarks/study_defaults.py; the original recipe is preset "original"
    original = preset("original")
    assert (original.ell, original.free_margin, original.var_thresh) == (0.2, 0.0, 1.0)
    assert (cfg.max_range, cfg.free_thresh, cfg.occupied_thresh) == (-1.0, 0.3, 0.7)
    assert cfg.num_class == 2 and cfg.dim == 3 and cfg.kernel == "sparse"
    assert cfg.class_priors == [0.001, 0.001]


def test_yaml_round_trip(tmp_path):
    cfg = MapConfig(resolution=0.2, ell=0.5, num_class=4, priors=[1.0, 0.1, 0.1, 0.2], dim=2, kernel="counting")
    path = tmp_path / "c.yaml"
    cfg.save_yaml(path)
    assert MapConfig.from_yaml(path) == cfg


def test_extent_scales_with_resolution():
    assert MapConfig().extent_m == (1024.0, 1024.0, 64.0)
    assert MapConfig(resolution=0.2).extent_m == (2048.0, 2048.0, 128.0)


@pytest.mark.parametrize("field, value", [
    ("resolution", 0.0), ("resolution", -0.1), ("ell", 0.0), ("sf2", -1.0), ("free_resolution", 0.0),
    ("free_thresh", 0.0), ("free_thresh", 1.0), ("occupied_thresh", 1.5), ("num_class", 1),
    ("num_class", 2.5), ("dim", 4), ("kernel", "gaussian"), ("prior_A", 0.0), ("var_thresh", 0.0),
    ("max_range", 0.0), ("resolution", float("nan")), ("priors", [1.0, 1.0, 1.0]), ("pool_blocks", -1),
    ("pool_blocks", 2.5), ("layout", "octree"), ("state_rule", "majority"), ("extent", 64.0), ("map_center", "0,0,0"),
    ("extent", [64.0, 64.0]),
])
def test_out_of_range_values_name_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        MapConfig(**{field: value})


def test_thresholds_in_wrong_order():
    with pytest.raises(ConfigError, match="wrong order"):
        MapConfig(free_thresh=0.8, occupied_thresh=0.6)


def test_unknown_yaml_key_is_named(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("resolution: 0.1\nell_scale: 0.3\n")
    with pytest.raises(ConfigError, match="ell_scale"):
        MapConfig.from_yaml(path)


def test_bad_yaml_and_missing_file_name_the_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("resolution: [0.1\n")
    with pytest.raises(ConfigError, match="bad.yaml"):
        MapConfig.from_yaml(path)
    with pytest.raises(ConfigError, match="nope.yaml"):
        MapConfig.from_yaml(tmp_path / "nope.yaml")


def test_preset_of_the_original_data_set():
    cfg = preset("la3dm_sim_structured")
    assert cfg.max_range == 8.0 and cfg.var_thresh == 100.0
    with pytest.raises(ConfigError, match="unknown preset"):
        preset("nope")


def test_ell_below_the_resolution_is_refused_with_the_reason():
    """ℓ < resolution leaves most training points no voxel centre to reach: 901 voxels for 218,907."""
    with pytest.raises(ConfigError, match=r"'ell' \(0.05\) is below 'resolution' \(0.1\).*nearly empty"):
        MapConfig(resolution=0.1, ell=0.05)
    assert MapConfig(resolution=0.1, ell=0.05, kernel="counting").ell == 0.05  # the counting model has no ℓ


def test_layout_names_are_the_storage_types_and_the_former_name_is_read():
    """MapConfig's layouts are kernels/storage.py's registry (and "auto"); "sparse", the pointer layout's
    former name (also a kernel's), is read as "pointer"."""
    from tibki.kernels.storage import LAYOUTS, PointerGrid

    from tibki.core.config import LAYOUTS as CONFIG_LAYOUTS
    assert set(CONFIG_LAYOUTS) == set(LAYOUTS) | {"auto"}
    assert all(grid_type.layout == name for name, grid_type in LAYOUTS.items())
    assert MapConfig(layout="sparse").layout == "pointer" and LAYOUTS["pointer"] is PointerGrid
    with pytest.raises(ConfigError, match="layout"):
        MapConfig(layout="octree")
