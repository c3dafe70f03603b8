"""Layered YAML configs: tibki's own, and those of the original codes (BGKOctoMap / la3dm,
semantic BKI and its dynamic successor D-BKI), as roslaunch layers a method file and a dataset file.

Later files win. A file of an original code keeps its meaning:
- the parameters tibki shares with it (resolution, sf2, ell, …) are read as they are;
- `prior` is the Dirichlet prior of every class (semantic BKI's `prior: 0.001 # each class`);
- semantic BKI's state rule reads no threshold (`Semantics::update` takes the class of largest α),
  so with more than two classes its free_thresh, occupied_thresh and var_thresh are read and not
  applied (its published semantic_bki.yaml even has `free_thresh: free_thresh`); pass
  `--var-thresh` to make uncertain voxels unknown;
- parameters that only steer the original's ROS node, octree or dataset loop (topic, block_depth,
  scan_num, …) are accepted and listed once as not used;
- D-BKI's keys (spatiotemporal, moving_classes, flow_ell, flow_sf2, free_sample) are tibki's fields of
  the same names; with any of them the files are D-BKI's: free space's prior is 0.1 as in its code
  (whatever `prior` says, and without one), and the map is spatiotemporal only where a file says so
  (D-BKI's dynamic_node turns its model on in code): a note says which;
- the start is the original recipe (`preset('original')`: free samples up to the hit, ℓ 0.2 m, …),
  not tibki's measured defaults, so that a run with the authors' files is the authors' run.
Any other unknown name is still an error that lists the known ones.
"""
from dataclasses import dataclass, field
from pathlib import Path

from ..core.config import ORIGINAL, MapConfig, read_yaml_mapping
from ..core.errors import ConfigError

# Keys of the original codes that steer their ROS nodes, octrees or dataset loops, with why tibki needs none.
NOT_USED = {
    "block_depth": "tibki sums the kernel exactly instead of over a block and its face neighbours",
    "topic": "ROS", "topic_free": "ROS", "frame_id": "ROS", "map_topic": "ROS", "visualize": "ROS",
    "dir": "the dataset is the fuse argument", "prefix": "the dataset is the fuse argument",
    "scan_num": "use --scans", "sequence_no": "the dataset is the fuse argument",
    "min_z": "rviz colouring", "max_z": "rviz colouring", "original_size": "rviz", "predict": "la3dm's test-data query",
    "query": "use tibki eval", "reproject": "use tibki eval", "show_spatial": "rviz",
    "input_data_prefix": "SemanticKITTI layout (velodyne/)", "input_label_prefix": "use --labels",
    "lidar_pose_file": "SemanticKITTI layout (poses.txt)", "gt_label_prefix": "use tibki eval --truth",
    "evaluation_result_prefix": "use tibki eval -o", "evaluation_list_file": "KITTI stereo images",
    "left_img_prefix": "KITTI stereo images", "depth_img_prefix": "KITTI stereo images",
    "label_bin_prefix": "KITTI stereo images", "camera_pose_file": "KITTI stereo images",
    "reproj_img_prefix": "KITTI stereo images", "image_width": "KITTI stereo images",
    "image_height": "KITTI stereo images", "focal_x": "KITTI stereo images", "focal_y": "KITTI stereo images",
    "center_x": "KITTI stereo images", "center_y": "KITTI stereo images", "depth_scaling": "KITTI stereo images",
}
# D-BKI's own parameters (tibki's fields of the same names); a file of an original code that has them is D-BKI's.
DBKI_KEYS = ("spatiotemporal", "moving_classes", "flow_ell", "flow_sf2", "free_sample")
DBKI_FREE_PRIOR = 0.1  # D-BKI's Semantics() sets ms[0] = 0.1 whatever `prior` says
# Keys only an original code's file has: their presence makes a file one of the originals'.
ORIGINAL_MARKERS = set(NOT_USED) | {"prior"}
SEMANTIC_THRESHOLDS = ("free_thresh", "occupied_thresh", "var_thresh")


@dataclass
class LayeredConfig:
    """A config built from YAML files: the MapConfig, the original keys not used, and notes to print."""

    config: MapConfig
    not_used: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    def messages(self) -> list:
        """One line for the keys not used (if any), then each note."""
        lines = []
        if self.not_used:
            lines.append("config: not used by tibki (settings of the original codes' ROS nodes, octrees or "
                         "dataset loops): " + ", ".join(self.not_used))
        return lines + self.notes


def layer_configs(paths, base: MapConfig = None) -> LayeredConfig:
    """A MapConfig from YAML files layered in order (later files win) over `base` (default MapConfig()).

    Files of the original codes are read as the module docstring says."""
    merged, origin = {}, {}
    for path in paths:
        for key, value in read_yaml_mapping(path).items():
            merged[key], origin[key] = value, path
    original = bool(ORIGINAL_MARKERS & set(merged))
    start = MapConfig(**ORIGINAL) if original and base is None else (base or MapConfig())
    values = start.to_dict()
    not_used = [key for key in merged if key in NOT_USED]
    notes = []
    dbki = original and any(key in merged for key in DBKI_KEYS)
    fields = {key: value for key, value in merged.items() if key not in NOT_USED and key != "prior"}
    num_class = fields.get("num_class", values["num_class"])
    if "prior" in merged:
        prior = merged["prior"]
        if isinstance(prior, bool) or not isinstance(prior, (int, float)):
            raise ConfigError(f"config file '{origin['prior']}': 'prior' must be a number, got {prior!r}")
        if not isinstance(num_class, int) or isinstance(num_class, bool) or num_class < 2:
            raise ConfigError(f"config file '{origin.get('num_class', origin['prior'])}': 'num_class' must be an "
                              f"integer ≥ 2, got {num_class!r}")
        fields["priors"] = [float(prior)] * num_class
        # semantic BKI's rule reads no threshold (module docstring)
        state_rule = fields.get("state_rule", values["state_rule"])
        if num_class > 2 and state_rule in ("auto", "largest_alpha"):
            ignored = [key for key in SEMANTIC_THRESHOLDS if key in fields]
            for key in ignored:
                del fields[key]
            if ignored:
                notes.append(f"config: {', '.join(ignored)} read and not applied: semantic BKI's state rule "
                             f"(the class of largest α) uses no threshold; pass --var-thresh to make uncertain "
                             f"voxels unknown")
    if dbki and "flow_sf2" in merged:
        notes.append(f"config: flow_sf2 {merged['flow_sf2']} from '{origin['flow_sf2']}' is on D-BKI's scale, where "
                     f"a voxel's smoothed speed is divided by every training point near its block; tibki divides by "
                     f"the moving points that reach the voxel, so the same value decays far faster (tibki's default, "
                     f"measured: {MapConfig().flow_sf2:g}); pass --flow-sf2 to set it")
    known = set(values)
    unknown = sorted(set(fields) - known)
    if unknown:
        files = sorted({str(origin[key]) for key in unknown})
        raise ConfigError(f"config file(s) {files}: unknown field(s) {unknown}; known: {sorted(known)}, and the "
                          f"original codes' {sorted(ORIGINAL_MARKERS)}")
    try:
        config = MapConfig.from_dict({**values, **fields})
    except ConfigError as exc:
        files = ", ".join(f"'{p}'" for p in paths)
        thresholds = [key for key in SEMANTIC_THRESHOLDS if key in fields and f"'{key}'" in str(exc)]
        if "prior" in merged and "num_class" not in merged and thresholds:
            # semantic BKI's method file alone: its thresholds (even `free_thresh: free_thresh`) now apply
            source = origin[thresholds[0]]
            raise ConfigError(f"config file '{source}' sets no num_class, so this is a K = 2 map, whose state "
                              f"rule needs free_thresh ≤ occupied_thresh, both numbers in (0, 1), and var_thresh "
                              f"> 0: {exc}; pass the dataset's file too (--config {Path(source).name} --config "
                              f"DATASET.yaml, which sets num_class) or set num_class in a --config file") from None
        raise ConfigError(f"config file(s) {files}: {exc}") from None
    if dbki:
        config, note = _as_dbki(config, merged, origin)
        notes.append(note)
    return LayeredConfig(config, not_used, notes)


def _as_dbki(config: MapConfig, merged: dict, origin: dict):
    """D-BKI's rule for files of an original code with any of its keys: free space's prior is 0.1 (its
    Semantics() sets it whatever `prior` says, or without one); the map is spatiotemporal where a file
    says so, static otherwise (D-BKI's dynamic_node turns its model on in code). Returns the config and
    the note that says which."""
    priors = config.class_priors
    config = config.replace(priors=[DBKI_FREE_PRIOR] + priors[1:])
    keys = [key for key in DBKI_KEYS if key in merged]
    files = ", ".join(sorted({Path(origin[key]).name for key in keys}))
    note = f"config: D-BKI's parameters ({', '.join(keys)} in {files}): free space's prior is {DBKI_FREE_PRIOR} as in its code; "
    if config.spatiotemporal:
        return config, note + "the map is spatiotemporal (D-BKI's scene-flow model: every scan needs its flow)"
    return config, note + ("the map is static: D-BKI's dynamic_node turns its scene-flow model on in its code, "
                           "which no file says; pass --spatiotemporal --moving-classes … (scans with flow) for it")
