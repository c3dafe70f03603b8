"""ROS1 and ROS2 bags through rosbags: sensor_msgs/PointCloud2 with the pose from a topic.

The pose topic may carry geometry_msgs/PoseStamped, nav_msgs/Odometry or tf2_msgs/TFMessage
(the transform whose child frame is the cloud's frame, or `tf_child`). Each cloud is paired
with the pose of nearest stamp. Clouds whose frame is the pose's parent frame (already in
the world frame, as in the BGKOctoMap bags) are used as they are (world_frame="auto").
"""
from pathlib import Path

import numpy as np

from ..core.errors import ScanError
from ..core.scan_input import file_coordinates
from .poses import quaternion_matrix
from .scan import Scan, ScanReader

CLOUD_TYPES = ("sensor_msgs/msg/PointCloud2",)
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage")
FIELD_DTYPES = {1: np.int8, 2: np.uint8, 3: np.int16, 4: np.uint16, 5: np.int32, 6: np.uint32, 7: np.float32,
                8: np.float64}


def _stamp(header) -> float:
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


def _pose_matrix(position, orientation) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = quaternion_matrix(orientation.w, orientation.x, orientation.y, orientation.z)
    pose[:3, 3] = [position.x, position.y, position.z]
    return pose


def cloud_to_numpy(msg, source: str):
    """(N, 3) float32 xyz and (N,) labels or None from a PointCloud2 message."""
    fields = {f.name: f for f in msg.fields}
    if not all(a in fields for a in "xyz"):
        raise ScanError(f"{source}: PointCloud2 lacks x, y or z (fields {sorted(fields)})")
    count = msg.width * msg.height
    raw = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if raw.size < count * msg.point_step:
        raise ScanError(f"{source}: PointCloud2 data is truncated ({raw.size} bytes for {count} points)")
    rows = raw[:count * msg.point_step].reshape(count, msg.point_step)

    def column(name):
        f = fields[name]
        dtype = np.dtype(FIELD_DTYPES[f.datatype]).newbyteorder(">" if msg.is_bigendian else "<")
        return rows[:, f.offset:f.offset + dtype.itemsize].copy().view(dtype).reshape(-1)

    points = file_coordinates(np.column_stack([column(a) for a in "xyz"]))
    labels = column("label").astype(np.int64) if "label" in fields else None
    return points, labels


class RosBag(ScanReader):
    """Clouds of a ROS1 (.bag) or ROS2 (folder / .db3 / .mcap) bag with their poses."""

    has_timestamps = True

    def __init__(self, path, cloud_topic: str = None, pose_topic: str = None, tf_child: str = None,
                 world_frame="auto", unposed: bool = False):
        from rosbags.highlevel import AnyReader

        self.path = Path(path)
        if not self.path.exists():
            raise ScanError(f"bag '{self.path}' does not exist")
        try:
            reader = AnyReader([self.path])
            reader.open()
        except Exception as exc:  # rosbags raises its own error types for unreadable bags
            raise ScanError(f"cannot open bag '{self.path}': {exc}") from None
        try:
            clouds = [c for c in reader.connections if c.msgtype in CLOUD_TYPES
                      and (cloud_topic is None or c.topic == cloud_topic)]
            poses = [c for c in reader.connections if c.msgtype in POSE_TYPES
                     and (pose_topic is None or c.topic == pose_topic)]
            if not clouds:
                raise ScanError(f"bag '{self.path}' has no PointCloud2 topic {cloud_topic or ''}".strip())
            if not poses and not unposed:
                raise ScanError(f"bag '{self.path}' has no pose topic (PoseStamped, Odometry or TF) "
                                f"{pose_topic or ''}".strip())
            clouds, poses = clouds[:1], [c for c in poses if c.topic == poses[0].topic]
            self.cloud_topic, self.pose_topic = clouds[0].topic, (poses[0].topic if poses else None)
            self.clouds = []
            for connection, _, raw in reader.messages(connections=clouds):
                msg = reader.deserialize(raw, connection.msgtype)
                self.clouds.append((_stamp(msg.header), msg.header.frame_id, msg))
            stamps, matrices, parents = [], [], []
            child = tf_child or (self.clouds[0][1] if self.clouds else None)
            for connection, _, raw in (reader.messages(connections=poses) if poses else ()):
                msg = reader.deserialize(raw, connection.msgtype)
                if connection.msgtype.endswith("PoseStamped"):
                    entries = [(msg.header, msg.pose.position, msg.pose.orientation)]
                elif connection.msgtype.endswith("Odometry"):
                    entries = [(msg.header, msg.pose.pose.position, msg.pose.pose.orientation)]
                else:
                    entries = [(t.header, t.transform.translation, t.transform.rotation) for t in msg.transforms
                               if t.child_frame_id.lstrip("/") == (child or "").lstrip("/")]
                for header, position, orientation in entries:
                    stamps.append(_stamp(header))
                    matrices.append(_pose_matrix(position, orientation))
                    parents.append(header.frame_id)
        finally:
            reader.close()
        if unposed:  # odometry places the clouds: every one in its sensor frame at the identity
            self._refuse_world_frame_clouds(parents, world_frame)
            stamps, matrices, parents, world_frame = [0.0], [np.eye(4)], [""], False
        if not stamps:
            raise ScanError(f"bag '{self.path}': topic {self.pose_topic} holds no usable pose")
        order = np.argsort(stamps)
        self.pose_stamps = np.asarray(stamps)[order]
        self.pose_matrices = np.asarray(matrices)[order]
        self.pose_parent = parents[order[0]].lstrip("/")
        self.world_frame = world_frame

    def _refuse_world_frame_clouds(self, parents: list, world_frame) -> None:
        """Odometry registers clouds in their sensor frame: refuse a bag whose clouds are in the frame its poses
        are given in (the world: their sensor origins would be lost)."""
        frame = self.clouds[0][1].lstrip("/") if self.clouds else ""
        if world_frame is True or (world_frame == "auto" and parents and frame == parents[0].lstrip("/")):
            raise ScanError(f"bag '{self.path}': the clouds of {self.cloud_topic} are in the world frame "
                            f"'{frame}' of its poses ({self.pose_topic}), and odometry registers clouds in their "
                            f"sensor frame; fuse this bag with its own poses (without --odometry)")

    def __len__(self) -> int:
        return len(self.clouds)

    def source_of(self, index: int) -> str:
        """The bag, topic and message of scan `index`."""
        return f"{self.path} {self.cloud_topic} message {index}"

    def __getitem__(self, index: int) -> Scan:
        stamp, frame, msg = self.clouds[index]
        points, labels = cloud_to_numpy(msg, self.source_of(index))
        nearest = int(np.argmin(np.abs(self.pose_stamps - stamp)))
        world = (frame.lstrip("/") == self.pose_parent) if self.world_frame == "auto" else bool(self.world_frame)
        return Scan(points=points, pose=self.pose_matrices[nearest], labels=labels, timestamp=stamp,
                    world_frame=world, source=self.source_of(index))
