"""Small datasets written with the same libraries the readers use, for reader and CLI tests."""
import gzip
from pathlib import Path

import numpy as np

from tibki.sim.writers import write_kitti_sequence, write_pcd  # noqa: F401 (re-exported for the tests)


def room_scans(count=3, seed=0):
    """(points, origin) world-frame scans of the built-in room, small."""
    from tibki.sim.synthetic import drive

    return [(p, o) for p, _, o in drive(scans=count, beams=8, azimuths=120, seed=seed)]


def write_pcd_folder(folder, scans):
    """scan_1.pcd … of (points, origin) scans, with identity-rotation viewpoints at each origin."""
    from tibki.readers import Scan
    from tibki.sim import write_pcd_folder as write_scans

    poses = [np.eye(4) for _ in scans]
    for pose, (_, origin) in zip(poses, scans):
        pose[:3, 3] = origin
    return write_scans([Scan(points=p, pose=pose) for pose, (p, _) in zip(poses, scans)], folder)


def write_dbki_kitti_sequence(folder, scans_sensor, lidar_poses, labels, flows, tr=None):
    """A SemanticKITTI sequence in D-BKI's layout: velodyne/NNNNNN.bin, and predictions/ holding
    NNNNNN.label (raw classes) and NNNNNN.bin (float32 vx vy vz per point); a flow of None writes no
    flow file for that scan."""
    folder = write_kitti_sequence(folder, scans_sensor, lidar_poses, tr, labels=labels)
    predictions = folder / "predictions"
    (folder / "labels").rename(predictions)
    for i, flow in enumerate(flows):
        if flow is not None:
            (predictions / f"{i:06d}.bin").write_bytes(np.asarray(flow, np.float32).tobytes())
    return folder


def write_carmen_log(path, records, compress=False):
    """FLASER lines from (ranges, (x, y, theta), timestamp)."""
    lines = ["# CARMEN test log", "ODOM 0 0 0 0 0 0 0 host 0"]
    for ranges, (x, y, theta), stamp in records:
        values = " ".join(f"{r:.3f}" for r in ranges)
        lines.append(f"FLASER {len(ranges)} {values} {x} {y} {theta} {x} {y} {theta} {stamp} host {stamp}")
    text = "\n".join(lines) + "\n"
    if compress:
        with gzip.open(path, "wt") as handle:
            handle.write(text)
    else:
        Path(path).write_text(text)
    return Path(path)


def _cloud_message(T, header, points):
    fields = [T["sensor_msgs/msg/PointField"](name=n, offset=4 * k, datatype=7, count=1) for k, n in enumerate("xyz")]
    data = np.ascontiguousarray(points, dtype=np.float32).view(np.uint8).reshape(-1)
    return T["sensor_msgs/msg/PointCloud2"](header=header, height=1, width=len(points), fields=fields,
                                            is_bigendian=False, point_step=12, row_step=12 * len(points), data=data,
                                            is_dense=True)


def _pose_message(T, origin):
    return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=origin[0], y=origin[1], z=origin[2]),
                                       orientation=T["geometry_msgs/msg/Quaternion"](x=0, y=0, z=0, w=1))


def write_ros1_bag(path, scans, cloud_topic="/cloud", pose_topic="/pose", frame="map"):
    """A ROS1 bag: PointCloud2 clouds (world frame) and PoseStamped origins 20 ms later."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    T = store.types
    with Writer(Path(path)) as writer:
        clouds = writer.add_connection(cloud_topic, "sensor_msgs/msg/PointCloud2", typestore=store)
        poses = writer.add_connection(pose_topic, "geometry_msgs/msg/PoseStamped", typestore=store)
        for i, (points, origin) in enumerate(scans):
            sec = 100 + i
            header = T["std_msgs/msg/Header"](seq=i, stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=0),
                                              frame_id=frame)
            msg = _cloud_message(T, header, points)
            writer.write(clouds, sec * 10**9, store.serialize_ros1(msg, "sensor_msgs/msg/PointCloud2"))
            pose_header = T["std_msgs/msg/Header"](seq=i, stamp=T["builtin_interfaces/msg/Time"](
                sec=sec, nanosec=20_000_000), frame_id=frame)
            pose = _pose_message(T, origin)
            msg = T["geometry_msgs/msg/PoseStamped"](header=pose_header, pose=pose)
            writer.write(poses, sec * 10**9 + 20_000_000, store.serialize_ros1(msg, "geometry_msgs/msg/PoseStamped"))
    return Path(path)


def write_ros1_cloud_bag(path, clouds, frame="velodyne", topic="/velodyne_points"):
    """A ROS1 bag of PointCloud2 clouds alone (sensor frame, no pose topic), one a second."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    T = store.types
    with Writer(Path(path)) as writer:
        connection = writer.add_connection(topic, "sensor_msgs/msg/PointCloud2", typestore=store)
        for i, points in enumerate(clouds):
            header = T["std_msgs/msg/Header"](seq=i, stamp=T["builtin_interfaces/msg/Time"](sec=100 + i, nanosec=0),
                                              frame_id=frame)
            writer.write(connection, (100 + i) * 10**9,
                         store.serialize_ros1(_cloud_message(T, header, points), "sensor_msgs/msg/PointCloud2"))
    return Path(path)


def write_ros2_bag(path, scans, cloud_topic="/cloud", odom_topic="/odom", frame="odom"):
    """A ROS2 bag: PointCloud2 clouds (world frame) and nav_msgs/Odometry origins 20 ms later."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    with Writer(Path(path), version=8) as writer:
        clouds = writer.add_connection(cloud_topic, "sensor_msgs/msg/PointCloud2", typestore=store)
        odoms = writer.add_connection(odom_topic, "nav_msgs/msg/Odometry", typestore=store)
        for i, (points, origin) in enumerate(scans):
            sec = 100 + i
            header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=0), frame_id=frame)
            msg = _cloud_message(T, header, points)
            writer.write(clouds, sec * 10**9, store.serialize_cdr(msg, "sensor_msgs/msg/PointCloud2"))
            odom_header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=20_000_000),
                                                   frame_id=frame)
            pose = _pose_message(T, origin)
            cov = np.zeros(36)
            msg = T["nav_msgs/msg/Odometry"](
                header=odom_header, child_frame_id="base",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0),
                                                       angular=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0)),
                    covariance=cov))
            writer.write(odoms, sec * 10**9 + 20_000_000, store.serialize_cdr(msg, "nav_msgs/msg/Odometry"))
    return Path(path)


def write_ros1_bag_with_tf(path, scans_sensor, poses, frame="velodyne", world="map"):
    """A ROS1 bag of sensor-frame clouds and their poses as TF transforms world → frame."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    from rosbags.typesys import get_types_from_msg

    store = get_typestore(Stores.ROS1_NOETIC)
    if "tf2_msgs/msg/TFMessage" not in store.types:
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    T = store.types
    with Writer(Path(path)) as writer:
        clouds = writer.add_connection("/velodyne_points", "sensor_msgs/msg/PointCloud2", typestore=store)
        tf = writer.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=store)
        for i, (points, pose) in enumerate(zip(scans_sensor, poses)):
            stamp = T["builtin_interfaces/msg/Time"](sec=100 + i, nanosec=0)
            header = T["std_msgs/msg/Header"](seq=i, stamp=stamp, frame_id=frame)
            writer.write(clouds, (100 + i) * 10**9, store.serialize_ros1(_cloud_message(T, header, points),
                                                                          "sensor_msgs/msg/PointCloud2"))
            w = np.sqrt(max(1e-12, 1 + np.trace(pose[:3, :3]))) / 2  # rotation about z only in the tests
            z = (pose[1, 0] - pose[0, 1]) / (4 * w)
            transform = T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=pose[0, 3], y=pose[1, 3], z=pose[2, 3]),
                rotation=T["geometry_msgs/msg/Quaternion"](x=0, y=0, z=z, w=w))
            stamped = T["geometry_msgs/msg/TransformStamped"](
                header=T["std_msgs/msg/Header"](seq=i, stamp=stamp, frame_id=world), child_frame_id=frame,
                transform=transform)
            writer.write(tf, (100 + i) * 10**9, store.serialize_ros1(T["tf2_msgs/msg/TFMessage"](transforms=[stamped]),
                                                                     "tf2_msgs/msg/TFMessage"))
    return Path(path)
