"""Layered YAML configs: tibki's own and the original codes' (BGKOctoMap, semantic BKI, D-BKI)."""
import pytest

from tibki import ConfigError, MapConfig
from tibki.io.config_files import layer_configs

from original_configs import DBKI_DATASET, DBKI_TB3_HOME, LA3DM_DATASET, LA3DM_METHOD, SBKI_DATASET, SBKI_METHOD, write_config


def test_semantic_bki_files_as_the_authors_ran_them(tmp_path):
    layered = layer_configs([write_config(tmp_path, "semantic_bki.yaml", SBKI_METHOD),
                             write_config(tmp_path, "sim_unstructured_annotated.yaml", SBKI_DATASET)])
    cfg = layered.config
    assert (cfg.num_class, cfg.resolution, cfg.sf2, cfg.ell, cfg.max_range) == (4, 0.1, 10.0, 0.3, 8)
    assert cfg.priors == [0.001] * 4 and cfg.class_priors == [0.001] * 4  # `prior`: every class
    assert cfg.free_margin == 0.0  # the original recipe, not tibki's default
    assert cfg.resolved_state_rule == "largest_alpha"
    assert cfg.var_thresh == MapConfig().var_thresh  # read, not applied: the original's rule uses none
    lines = layered.messages()
    assert sum("not used" in line for line in lines) == 1
    assert "block_depth" in lines[0] and "scan_num" in lines[0]
    assert any("var_thresh" in line and "largest" in line for line in lines[1:])


def test_bgkoctomap_files_keep_their_thresholds(tmp_path):
    layered = layer_configs([write_config(tmp_path, "bgkoctomap.yaml", LA3DM_METHOD),
                             write_config(tmp_path, "sim_structured.yaml", LA3DM_DATASET)])
    cfg = layered.config
    assert (cfg.var_thresh, cfg.max_range, cfg.ell, cfg.free_margin) == (100.0, 8, 0.2, 0.0)
    assert cfg.resolved_state_rule == "thresholds"
    assert set(layered.not_used) == {"topic", "block_depth", "scan_num", "min_z", "max_z", "original_size",
                                     "predict"}


def test_dynamic_semantic_bki_file_sets_the_scene_flow_model(tmp_path):
    layered = layer_configs([write_config(tmp_path, "semantic_bki.yaml", SBKI_METHOD),
                             write_config(tmp_path, "semantickitti.yaml", DBKI_DATASET)])
    cfg = layered.config
    # D-BKI's Semantics() gives free space a prior of 0.1 whatever `prior` says
    assert cfg.num_class == 20 and cfg.priors == [0.1] + [0.001] * 19
    assert cfg.spatiotemporal is True and cfg.free_sample is False
    assert cfg.moving_classes == [0, 1, 3] and (cfg.flow_ell, cfg.flow_sf2) == (2.5, 100)
    assert "input_data_prefix" in layered.not_used
    assert not {"moving_classes", "flow_ell", "flow_sf2", "spatiotemporal"} & set(layered.not_used)
    assert any("flow_sf2 100" in line and "D-BKI's scale" in line for line in layered.messages())
    assert any("D-BKI's parameters" in line and "the map is spatiotemporal" in line for line in layered.messages())


def test_dbki_files_without_spatiotemporal_make_a_static_map_and_say_so(tmp_path):
    """D-BKI's launch of its dynamic_node layers semantic_bki.yaml and multi_tb3_home.yaml, which has flow
    parameters but no spatiotemporal key (the node turns the model on in its code): tibki's map is static,
    with D-BKI's free-space prior, and a note says both and how to get the scene-flow model."""
    layered = layer_configs([write_config(tmp_path, "semantic_bki.yaml", SBKI_METHOD),
                             write_config(tmp_path, "multi_tb3_home.yaml", DBKI_TB3_HOME)])
    cfg = layered.config
    assert cfg.spatiotemporal is False and cfg.priors == [0.1, 0.001, 0.001, 0.001]
    (note,) = [line for line in layered.messages() if "D-BKI's parameters" in line]
    assert "flow_ell, flow_sf2 in multi_tb3_home.yaml" in note and "the map is static" in note
    assert "--spatiotemporal" in note
    # without semantic BKI's `prior`, free space still gets D-BKI's 0.1; the other classes tibki's prior
    only_dataset = layer_configs([write_config(tmp_path, "multi_tb3_home.yaml", DBKI_TB3_HOME)]).config
    assert only_dataset.priors[0] == 0.1 and only_dataset.priors[1:] == MapConfig(num_class=4).class_priors[1:]


def test_later_files_win_and_own_files_keep_tibki_defaults(tmp_path):
    own = write_config(tmp_path, "own.yaml", MapConfig(ell=0.5).to_yaml())
    override = write_config(tmp_path, "override.yaml", "resolution: 0.2\nell: 0.6\n")
    layered = layer_configs([own, override])
    assert (layered.config.resolution, layered.config.ell) == (0.2, 0.6)
    assert layered.config.free_margin == MapConfig().free_margin and layered.messages() == []


@pytest.mark.parametrize("text, match", [
    ("resolutoin: 0.1\n", r"resolutoin.*known"),
    ("block_depth: 3\nvar_thresh: high\n", r"var_thresh.*finite number"),
    ("prior: lots\nnum_class: 4\n", r"'prior' must be a number"),
    ("prior: 0.001\nnum_class: 1\n", r"num_class"),
    ("- a\n- b\n", "mapping"),
    ("a: [\n", "not valid YAML"),
])
def test_bad_config_files_name_the_file_and_field(tmp_path, text, match):
    path = write_config(tmp_path, "bad.yaml", text)
    with pytest.raises(ConfigError, match=match) as info:
        layer_configs([path])
    assert "bad.yaml" in str(info.value) and "\n" not in str(info.value)


def test_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        layer_configs([tmp_path / "nope.yaml"])
