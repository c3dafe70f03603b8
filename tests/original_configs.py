"""The parameter files of the original codes, as tests write them."""

# The parameter values of the original codes' published files (method file, then dataset file), as
# ../shared/data/README.md lists them; semantic BKI's method file really has `free_thresh: free_thresh`.
SBKI_METHOD = """block_depth: 3
sf2: 10.0
ell: 0.3
prior: 0.001
var_thresh: 0.09
free_thresh: free_thresh
occupied_thresh: 0.7
"""
SBKI_DATASET = """resolution: 0.1
num_class: 4
free_resolution: 0.5
ds_resolution: 0.1
scan_num: 12
max_range: 8
"""
LA3DM_METHOD = """topic: /occupied_cells_vis_array
resolution: 0.1
block_depth: 3
sf2: 1.0
ell: 0.2
free_resolution: 0.5
ds_resolution: 0.1
free_thresh: 0.3
occupied_thresh: 0.7
var_thresh: 100.0
prior_A: 0.001
prior_B: 0.001
"""
LA3DM_DATASET = """scan_num: 12
max_range: 8
min_z: 0
max_z: 4.3
original_size: false
predict: false
"""
DBKI_DATASET = """resolution: 0.3
num_class: 20
ell: 0.6
free_resolution: 100
ds_resolution: 0.3
scan_num: 100
max_range: -1
input_data_prefix: velodyne/
spatiotemporal: true
free_sample: false
moving_classes: [0, 1, 3]
flow_ell: 2.5
flow_sf2: 100
sequence_no: 1
"""

# D-BKI's config/datasets/multi_tb3_home.yaml (katanachan/BKIDynamicSemanticMapping), loaded by the launch of
# its dynamic_node with semantic_bki.yaml: it has flow parameters, and no spatiotemporal key (the node's code
# turns the model on).
DBKI_TB3_HOME = """resolution: 0.05
num_class: 4
ell : 0.2
sf2 : 0.2
flow_ell: 0.2
flow_sf2: 0.5
free_resolution: 0.2
ds_resolution: 0.1
scan_num: 50
max_range: 6
"""


def write_config(folder, name, text):
    """Write one config file into folder; returns its path."""
    path = folder / name
    path.write_text(text)
    return path
