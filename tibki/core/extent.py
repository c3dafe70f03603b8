"""Where a map sits: its centre and extent fitted to a dataset, and the warning for dropped points.

A sparse grid is virtual: only touched blocks cost memory, but its extent fixes the size of the
pointer levels above them (measured on the CPU: 1 km × 1 km × 64 m at 0.1 m, 129 MB of RSS for an
empty map; 4 km, 198 MB; 16 km, 1.1 GB). So a map is centred on the data (the middle of its
sensor origins, or the first one) and grows its horizontal extent to the sensor origins' span
plus the sensor's reach, up to MAX_GROWTH times the default extent.
"""
from typing import Optional

import numpy as np

from .config import MapConfig
from .errors import TibkiError

# Largest automatic extent, as a multiple of the default extent per axis (memory: module doc).
MAX_GROWTH = 4
# Reach of a sensor without max_range, in metres beyond its origin (a 64-beam LiDAR returns to ~120 m).
UNLIMITED_REACH_M = 120.0


def dataset_origins(reader, indices) -> Optional[np.ndarray]:
    """Sensor origins (M, dim) of the chosen scans: all of them where the reader knows its poses
    without reading scans (reader.origins), else the first chosen scan's that can be read; None when
    none can (the fusion loop then reports each, as --on-error says)."""
    known = reader.origins(indices) if hasattr(reader, "origins") else None
    if known is not None and len(known):
        return np.asarray(known, dtype=np.float64)
    for index in indices:
        try:
            return np.asarray(reader[index].origin, dtype=np.float64)[None, :]
        except TibkiError:
            continue
    return None


def fit_to_data(config: MapConfig, origins: np.ndarray) -> tuple:
    """(config, note): the config centred on the sensor origins unless map_center is set, and with a
    horizontal extent that holds their span plus the sensor's reach unless extent is set; note says
    what was chosen, or that the data reaches beyond the largest automatic extent (None: nothing to say).
    origins None: the config as it is."""
    changes, note = {}, None
    if origins is None:
        return config, None
    lo, hi = origins.min(axis=0), origins.max(axis=0)
    if config.map_center is None:
        changes["map_center"] = [float(v) for v in (lo + hi) / 2]
    if config.extent is None:
        reach = config.max_range if config.max_range > 0 else UNLIMITED_REACH_M
        default = np.array(config.extent_m)
        needed = (hi - lo) + 2 * reach
        extent = default.copy()
        horizontal = slice(0, 2)
        extent[horizontal] = np.maximum(default[horizontal], needed[horizontal])
        cap = default * MAX_GROWTH
        if np.any(extent > cap):
            note = (f"the sensor origins span {np.round(hi - lo, 1).tolist()} m, more than one map holds "
                    f"({cap[horizontal].tolist()} m at most without --extent): points beyond are dropped")
        extent = np.minimum(extent, cap)
        if np.any(extent != default):
            block = 128 * config.resolution  # whole top-level pointer cells (128 voxels)
            changes["extent"] = [float(np.ceil(v / block) * block) for v in extent]
    return (config.replace(**changes) if changes else config), note


def dropped_warning(points_in: int, dropped_out_of_extent: int, config: MapConfig) -> Optional[str]:
    """One line when points were dropped for lying outside the map extent, else None."""
    if not dropped_out_of_extent:
        return None
    share = dropped_out_of_extent / max(points_in, 1)
    return (f"{dropped_out_of_extent} of {points_in} points ({share:.1%}) lay outside the map extent "
            f"{[round(v, 1) for v in config.extent_m]} m around {[round(v, 1) for v in config.center_m]} and were dropped; pass --extent "
            f"and --map-center to hold them")
