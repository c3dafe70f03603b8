"""Checks and conversions of scan input: point arrays, sensor poses, origins and labels.

Everything here runs before a kernel touches the map, so bad input leaves it unchanged.
"""
import numpy as np

from .errors import ScanError


def host_array(values) -> np.ndarray:
    """A numpy view of array-like input, without a copy where one is not needed: numpy arrays and
    CPU torch tensors are viewed as they are; GPU torch tensors and Taichi ndarrays are copied to
    the host (the map's input pipeline runs there)."""
    if hasattr(values, "detach") and hasattr(values, "device"):  # torch.Tensor, without importing torch
        values = values.detach()
        if str(values.device) != "cpu":
            values = values.cpu()
        return values.numpy()
    if hasattr(values, "to_numpy") and not isinstance(values, np.ndarray):  # ti.ndarray / ti.field
        return values.to_numpy()
    return np.asarray(values)


def file_coordinates(values) -> np.ndarray:
    """Coordinates as a reader keeps them: float64 where the file holds float64 (world coordinates far
    from the origin need it; the map subtracts its origin before float32), float32 otherwise."""
    values = np.asarray(values)
    return values.astype(np.float64 if values.dtype == np.float64 else np.float32, copy=False)


def as_points(points, dim: int, name: str = "points") -> np.ndarray:
    """(N, dim) float array from array-like input; raises ScanError on wrong shape or dtype."""
    array = host_array(points)
    if array.dtype.kind not in "fiu":
        raise ScanError(f"{name} must be numeric, got dtype {array.dtype}")
    if array.ndim != 2 or array.shape[1] != dim:
        raise ScanError(f"{name} must have shape (N, {dim}) for a {dim}-D map, got {array.shape}")
    if array.shape[0] == 0:
        raise ScanError(f"{name} is empty: a scan needs at least one point")
    return array


def as_flow(flow, count: int, dim: int) -> np.ndarray:
    """(count, dim) float64 scene flow from array-like input (numpy, torch, Taichi); ScanError naming
    `flow` and both shapes unless numeric and one vector per point. Non-finite rows are kept: the map
    drops those points and counts them."""
    array = host_array(flow)
    if array.dtype.kind not in "fiu":
        raise ScanError(f"flow must be numeric, got dtype {array.dtype}")
    if array.shape != (count, dim):
        raise ScanError(f"flow must have shape ({count}, {dim}): one {dim}-D vector per point of the scan, "
                        f"got {array.shape}")
    return array.astype(np.float64)


def as_origin(origin, dim: int) -> np.ndarray:
    """(dim,) float64 sensor origin; raises ScanError unless finite and of the right length."""
    array = np.asarray(origin, dtype=np.float64).reshape(-1)
    if array.shape != (dim,):
        raise ScanError(f"origin must have {dim} coordinates for a {dim}-D map, got shape {np.shape(origin)}")
    if not np.all(np.isfinite(array)):
        raise ScanError(f"origin must be finite, got {array.tolist()}")
    return array


def apply_pose(points: np.ndarray, pose, dim: int):
    """Sensor-frame points and a (dim+1)×(dim+1) pose → world points (float64) and sensor origin."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (dim + 1, dim + 1):
        raise ScanError(f"pose must be {dim + 1}×{dim + 1} for a {dim}-D map, got shape {pose.shape}")
    if not np.all(np.isfinite(pose)):
        raise ScanError("pose must be finite")
    rotation, translation = pose[:dim, :dim], pose[:dim, dim]
    return points.astype(np.float64) @ rotation.T + translation, translation.copy()


def as_labels(labels, count: int, low: int, num_class: int, name: str = "labels") -> np.ndarray:
    """(N,) int32 labels in [low, num_class); raises ScanError naming a bad value."""
    array = host_array(labels)
    if array.dtype.kind not in "iub":
        raise ScanError(f"{name} must be integers, got dtype {array.dtype}")
    if array.shape != (count,):
        raise ScanError(f"{name} must have shape ({count},) to match the points, got {array.shape}")
    if count:
        bad = (array < low) | (array >= num_class)
        if np.any(bad):
            value = array[np.argmax(bad)]
            raise ScanError(f"{name} must lie in {low} … {num_class - 1} for num_class = {num_class}, "
                            f"got {value} ({int(bad.sum())} bad)")
    return array.astype(np.int32)


def drop_sensor_origin(points: np.ndarray, origin=None):
    """Which points to keep (a boolean mask), leaving out those exactly at the sensor origin; None
    when every point is kept (the arrays that go with the points need no copy then).

    A return at the sensor itself is no surface: many drivers write their invalid returns as
    (0, 0, 0) in the sensor frame. origin None means sensor-frame points (the origin is 0);
    else the world-frame origin, compared in the points' own precision."""
    if points.ndim != 2 or len(points) == 0:
        return None
    at = np.zeros(points.shape[1]) if origin is None else np.asarray(origin, np.float64)[:points.shape[1]]
    at_origin = np.all(points == at.astype(points.dtype), axis=1)
    return ~at_origin if at_origin.any() else None
