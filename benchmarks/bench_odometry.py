"""Odometry for scans without poses: the trajectory error (ATE) of each odometer on the simulated town
drive (tibki.sim.town, known poses) and its time per scan; with --kitti FOLDER, a real drive's .bin scans
(e.g. url-kaist/patchwork-plusplus's data/), where no truth is at hand, the odometers' agreement.

    python benchmarks/bench_odometry.py [--kitti FOLDER] [--json FILE]

Each odometer registers every scan in order (tibki.odometry.track_scans, the path `tibki fuse
--odometry` takes); ATE is the RMS position error after the first scans are aligned (both tracks start
at the identity), the drift the last scan's error.
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import tibki  # noqa: E402
from tibki.core.errors import TibkiError  # noqa: E402
from tibki.odometry import ODOMETERS, OdometrySettings, track_scans  # noqa: E402
from tibki.readers import Scan  # noqa: E402


class Clouds:
    """Scans from a list of sensor-frame clouds."""

    dim = 3

    def __init__(self, clouds):
        self.clouds = clouds

    def __len__(self):
        return len(self.clouds)

    def __getitem__(self, index):
        return Scan(points=self.clouds[index], pose=np.eye(4), world_frame=False)

    def source_of(self, index):
        return f"scan {index}"


def town_clouds(speed: float):
    """The town drive's scans in their sensor frames and the true poses from the first scan's frame."""
    from tibki.sim import Lidar, simulate, town, town_drive

    world = town(seed=0, half=30.0)
    poses = np.asarray(town_drive(world, speed=speed))
    scans = simulate(world, Lidar(beams=32, azimuths=1024, max_range=40.0), poses)
    clouds = [(s.points.astype(np.float64) - p[:3, 3]) @ p[:3, :3] for s, p in zip(scans, poses)]
    return clouds, np.linalg.inv(poses[0]) @ poses


def errors(track, true) -> dict:
    error = np.linalg.norm(track.poses[:, :3, 3] - true[:, :3, 3], axis=1)
    return {"ate_m": round(float(np.sqrt(np.mean(error ** 2))), 3), "drift_m": round(float(error[-1]), 3)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kitti", type=Path, help="a folder of KITTI .bin scans of one drive")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    tibki.init(arch="cpu")
    rows = []
    for speed in (4.0, 7.0, 12.0):
        clouds, true = town_clouds(speed)
        for method in ODOMETERS:
            row = {"drive": f"town, {speed:g} m/s, {len(clouds)} scans", "odometry": method}
            try:
                track = track_scans(Clouds(clouds), 0, len(clouds) - 1, OdometrySettings(method, 0.5, 40.0))
            except TibkiError as exc:  # the track's checks refused a scan: what the command would say
                rows.append({**row, "refused": str(exc).split(";")[0]})
            else:
                rows.append({**row, "ms_per_scan": round(1000 * track.seconds / len(clouds), 1), **errors(track, true),
                             "overlap_min": round(min(track.overlap), 3)})
            print(rows[-1], flush=True)
    if args.kitti:
        clouds = [np.fromfile(f, np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
                  for f in sorted(args.kitti.glob("*.bin"))]
        tracks = {m: track_scans(Clouds(clouds), 0, len(clouds) - 1, OdometrySettings(m, 1.0, 100.0))
                  for m in ODOMETERS}
        a, b = (t.poses[:, :3, 3] for t in tracks.values())
        rows.append({"drive": f"{args.kitti} ({len(clouds)} real scans)", "odometry": " vs ".join(tracks),
                     "path_m": [round(t.length_m(), 3) for t in tracks.values()],
                     "largest_difference_m": round(float(np.linalg.norm(a - b, axis=1).max()), 3),
                     "overlap_min": [round(min(t.overlap), 3) for t in tracks.values()]})
        print(rows[-1], flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
