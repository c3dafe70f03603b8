"""Poses from LiDAR odometry, for scans that come without them (`tibki fuse DIR --odometry kiss-icp`).

`OdometrySettings` names the odometer (ODOMETERS: KISS-ICP or small_gicp, behind the extra
tibki[odometry]) and its settings; `track_scans` registers a dataset's scans in order and checks the
track; `PosedReader` gives the reader's scans with those poses; a run writes them to OUTDIR/poses.txt
(KITTI rows) and records the odometry in summary.json.
"""
from .odometers import EXTRA, ODOMETERS, OdometrySettings, make_odometer
from .track import POSES_FILE, OdometryTrack, PosedReader, read_track, sensor_points, track_scans

__all__ = ["EXTRA", "ODOMETERS", "OdometrySettings", "make_odometer", "POSES_FILE", "OdometryTrack", "PosedReader",
           "read_track", "sensor_points", "track_scans"]
