"""Tiny recorded flights in every format, written into tmp_path with the real writers.

A flight: 3 clouds on /points (frame ``lidar``), /tf_static base → lidar, /tf world → base
moving along x at 1 m/s and turning about z, /odom (nav_msgs/Odometry) with the same motion,
/plan (nav_msgs/Path).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from rmfcli.bags._rosbags import ros1_types
from rmfcli.geometry import quaternion_from_euler
from rmfcli.pointcloud2 import encode

T0 = 1_700_000_000_000_000_000
MOUNT_XYZ = (0.1, 0.0, 0.2)
MOUNT_Q = tuple(quaternion_from_euler(0.0, 0.0, math.pi / 2))  # lidar yawed 90° on the base
YAW_RATE = 0.5  # rad/s


def base_pose(t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The true T_world_base at t seconds after T0."""
    return np.array([t_s, 0.5, 1.0]), quaternion_from_euler(0.0, 0.0, YAW_RATE * t_s)


def cloud_points(i: int) -> np.ndarray:
    rng = np.random.default_rng(i)
    pts = rng.uniform(-5, 5, (50 + i, 3)).astype(np.float32)
    pts[0] = 0.0  # a no-return marker
    pts[1] = np.nan
    return pts


def _stores(ros2: bool) -> Any:
    if ros2:
        from rosbags.typesys import Stores, get_typestore

        return get_typestore(Stores.LATEST)
    return ros1_types()


def flight_messages(ros2: bool) -> list[tuple[str, str, int, Any]]:
    """(topic, msgtype, log_ns, message) of the fixture flight."""
    store = _stores(ros2)
    T = store.types

    def stamp(ns: int) -> Any:
        return T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)

    def header(ns: int, frame: str) -> Any:
        kw = {} if ros2 else {"seq": 0}
        return T["std_msgs/msg/Header"](stamp=stamp(ns), frame_id=frame, **kw)

    def vec(v: Any) -> Any:
        return T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quat(q: Any) -> Any:
        return T["geometry_msgs/msg/Quaternion"](
            x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
        )

    def pose(p: Any, q: Any) -> Any:
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=quat(q),
        )

    def tf(ns: int, parent: str, child: str, p: Any, q: Any) -> Any:
        ts = T["geometry_msgs/msg/TransformStamped"](
            header=header(ns, parent),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](translation=vec(p), rotation=quat(q)),
        )
        return T["tf2_msgs/msg/TFMessage"](transforms=[ts])

    out: list[tuple[str, str, int, Any]] = [
        ("/tf_static", "tf2_msgs/msg/TFMessage", T0, tf(T0, "base", "lidar", MOUNT_XYZ, MOUNT_Q))
    ]
    for k in range(0, 31):  # 10 Hz for 3 s
        ns = T0 + k * 100_000_000
        p, q = base_pose(k * 0.1)
        out.append(("/tf", "tf2_msgs/msg/TFMessage", ns, tf(ns, "world", "base", p, q)))
        cov = np.zeros(36)
        odom = T["nav_msgs/msg/Odometry"](
            header=header(ns, "world"),
            child_frame_id="base",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(p, q), covariance=cov),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](
                    linear=vec((1, 0, 0)), angular=vec((0, 0, YAW_RATE))
                ),
                covariance=cov,
            ),
        )
        out.append(("/odom", "nav_msgs/msg/Odometry", ns + 1, odom))
    path = T["nav_msgs/msg/Path"](
        header=header(T0, "world"),
        poses=[
            T["geometry_msgs/msg/PoseStamped"](
                header=header(T0, "world"), pose=pose((x, 0, 1), (0, 0, 0, 1))
            )
            for x in range(4)
        ],
    )
    out.append(("/plan", "nav_msgs/msg/Path", T0 + 5, path))
    for i in range(3):
        ns = T0 + 250_000_000 + i * 1_000_000_000  # between tf samples: interpolation needed
        pts = cloud_points(i)
        layout, data = encode(
            pts,
            {
                "intensity": np.arange(len(pts), dtype=np.float32),
                "ring": (np.arange(len(pts)) % 16).astype(np.uint16),
            },
            point_step=20,
        )
        fields = [
            T["sensor_msgs/msg/PointField"](
                name=f.name, offset=f.offset, datatype=f.datatype, count=f.count
            )
            for f in layout.fields
        ]
        msg = T["sensor_msgs/msg/PointCloud2"](
            header=header(ns, "lidar"),
            height=1,
            width=layout.width,
            fields=fields,
            is_bigendian=False,
            point_step=layout.point_step,
            row_step=layout.row_step,
            data=np.frombuffer(data, np.uint8),
            is_dense=False,
        )
        out.append(("/points", "sensor_msgs/msg/PointCloud2", ns + 3_000_000, msg))
    out.sort(key=lambda m: m[2])
    return out


def write_ros1(path: Path, compression: str | None = None) -> Path:
    from rmfcli.bags._rosbags import write_ros1_bag

    write_ros1_bag(
        path, iter(flight_messages(False)), compression=compression, latched=("/tf_static",)
    )
    return path


def write_ros2(path: Path, storage: str = "sqlite3") -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = _stores(True)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    conns: dict[str, Any] = {}
    with Writer(path, version=9, storage_plugin=plugin) as w:
        for topic, typ, ns, msg in flight_messages(True):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=store)
            w.write(conns[topic], ns, store.serialize_cdr(msg, typ))
    return path


def write_mcap(path: Path, profile: str) -> Path:
    from rmfcli.bags._mcap import write_mcap as _write

    ros2 = profile == "ros2"
    store = _stores(ros2)
    msgs = flight_messages(ros2)
    schemas: dict[str, tuple[str, bytes]] = {}
    out = []
    for topic, typ, ns, msg in msgs:
        name = typ if ros2 else typ.replace("/msg/", "/")
        if name not in schemas:
            text = store.generate_msgdef(typ, ros_version=2 if ros2 else 1)[0]
            schemas[name] = ("ros2msg" if ros2 else "ros1msg", text.encode())
        data = store.serialize_cdr(msg, typ) if ros2 else store.serialize_ros1(msg, typ)
        out.append((topic, name, ns, bytes(data)))
    _write(path, profile, schemas, iter(out))
    return path


def write_all(tmp: Path) -> dict[str, Path]:
    """Every format, keyed by a name."""
    return {
        "ros1": write_ros1(tmp / "f.bag"),
        "ros1-bz2": write_ros1(tmp / "fb.bag", "bz2"),
        "ros1-lz4": write_ros1(tmp / "fl.bag", "lz4"),
        "ros2-sqlite3": write_ros2(tmp / "r2"),
        "ros2-db3": next((write_ros2(tmp / "r2db")).glob("*.db3")),
        "ros2-mcap-folder": write_ros2(tmp / "r2m", "mcap"),
        "ros2-mcap": write_mcap(tmp / "f2.mcap", "ros2"),
        "ros1-mcap": write_mcap(tmp / "f1.mcap", "ros1"),
    }


def write_slow_ros1(path: Path, clouds: int = 40, points: int = 20_000) -> Path:
    """A ROS 1 bag of ``clouds`` clouds of ``points`` random points each on /points and nothing
    else: seconds of work for ``filter`` (a command to interrupt while it writes)."""
    rng = np.random.default_rng(0)
    return write_clouds_ros1(
        path, (rng.uniform(-10, 10, (points, 3)).astype(np.float32) for _ in range(clouds))
    )


def write_clouds_ros1(path: Path, clouds: Any) -> Path:
    """A ROS 1 bag of the given (N_i, 3) float32 clouds on /points at 10 Hz and nothing else
    (no poses: a static sensor). A cloud may be empty, or hold NaN and (0, 0, 0) points."""
    from rmfcli.bags._rosbags import write_ros1_bag

    T = ros1_types().types

    def messages() -> Any:
        for i, points in enumerate(clouds):
            ns = T0 + i * 100_000_000
            layout, data = encode(np.asarray(points, dtype=np.float32).reshape(-1, 3))
            msg = T["sensor_msgs/msg/PointCloud2"](
                header=T["std_msgs/msg/Header"](
                    seq=i,
                    stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                    frame_id="lidar",
                ),
                height=1,
                width=layout.width,
                fields=[
                    T["sensor_msgs/msg/PointField"](
                        name=f.name, offset=f.offset, datatype=f.datatype, count=f.count
                    )
                    for f in layout.fields
                ],
                is_bigendian=False,
                point_step=layout.point_step,
                row_step=layout.row_step,
                data=np.frombuffer(data, np.uint8),
                is_dense=True,
            )
            yield "/points", "sensor_msgs/msg/PointCloud2", ns, msg

    write_ros1_bag(path, messages())
    return path
