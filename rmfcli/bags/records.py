"""Typed records that the bag reader yields; every stamp is an int, nanoseconds since the epoch."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from rmfcli.pointcloud2 import CloudLayout

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
TFMESSAGE = "tf2_msgs/msg/TFMessage"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
PATH = "nav_msgs/msg/Path"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
STRING = "std_msgs/msg/String"
VELODYNE_SCAN = "velodyne_msgs/msg/VelodyneScan"

# Topics whose messages are clouds: decoded point clouds, and raw Velodyne packets decoded here.
CLOUD_TYPES = (POINTCLOUD2, VELODYNE_SCAN)

POSE_TYPES = (ODOMETRY, POSE_STAMPED, POSE_COV_STAMPED)
PATH_TYPES = (PATH, POSE_ARRAY)


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag.

    Attributes:
        name: topic name.
        msgtype: message type, ROS 2 spelling (``sensor_msgs/msg/PointCloud2``) for every format.
        count: messages, from the bag's index (no message is decoded to count them).
        encoding: ``ros1`` or ``cdr``.
    """

    name: str
    msgtype: str
    count: int
    encoding: str


class RawMessage(NamedTuple):
    """A serialised message as stored.

    Attributes:
        topic / msgtype: where it came from.
        log_ns: the bag's receive time, ns.
        data: serialised bytes (ROS 1 or CDR, see ``TopicInfo.encoding``).
        handle: the backend's connection/channel object, for copying the message unchanged.
    """

    topic: str
    msgtype: str
    log_ns: int
    data: bytes | memoryview
    handle: Any


class Cloud(NamedTuple):
    """One decoded sensor_msgs/PointCloud2.

    Attributes:
        stamp_ns: header stamp, ns.
        log_ns: receive time in the bag, ns.
        frame_id: the sensor frame the points are in.
        points: (N, 3) float32, metres, sensor frame; NaN and (0, 0, 0) points dropped.
        fields: the other per-point fields present (intensity, ring, time, …), each (N,) or (N, c).
        layout: the message's field layout and size.
        record_index: (N,) int64 record index of each point in the message.
    """

    stamp_ns: int
    log_ns: int
    frame_id: str
    points: npt.NDArray[np.float32]
    fields: dict[str, npt.NDArray[Any]]
    layout: CloudLayout
    record_index: npt.NDArray[np.int64]


@dataclass
class BlindScans:
    """Scans with no valid point, counted as a command goes through them: ``blind`` of
    ``total``, of them ``empty`` with no point at all (a 0-byte frame, a cloud of width 0; the
    rest held only NaN, infinite or (0, 0, 0) points). A command runs on without them — a
    stream may have a few — but says so (``warning``): every command, in the same words."""

    total: int = 0
    blind: int = 0
    empty: int = 0

    def add(self, cloud: Cloud) -> None:
        """Count one decoded cloud."""
        self.total += 1
        if not len(cloud.points):
            self.blind += 1
            self.empty += cloud.layout.height * cloud.layout.width == 0

    def warning(self, source: str, some: str, every: str) -> str | None:
        """None when every scan held a point; else what the user is told, ending in ``some``
        (what it means where some scans are blind) or ``every`` (where all are)."""
        if not self.blind:
            return None
        what = (
            f"{self.empty} empty, {self.blind - self.empty} with only NaN, infinite or (0, 0, 0) "
            "points"
        )
        if self.blind == self.total:
            return f"{source}: none of the {self.total} scans holds a valid point ({what}): {every}"
        return f"{source}: {self.blind} of {self.total} scans hold no valid point ({what}); {some}"


class PoseTrack(NamedTuple):
    """Poses over time of one frame in another: ``T_parent_child(t)``.

    Attributes:
        stamps_ns: (T,) int64, ascending.
        positions: (T, 3) metres, parent frame.
        quaternions: (T, 4) (x, y, z, w).
        parent / child: frame names ('' when the message does not say).
    """

    stamps_ns: npt.NDArray[np.int64]
    positions: npt.NDArray[np.float64]
    quaternions: npt.NDArray[np.float64]
    parent: str
    child: str


class SensorPoses(NamedTuple):
    """The recording robot's pose at each cloud stamp, and how the sensor sits on it.

    Attributes:
        body_frame: the robot's base frame where tf gives the sensor's mounting, else the
            sensor frame itself.
        world_frame: the fixed frame poses are given in, or None when the bag has no poses.
        T_body_sensor: (4, 4) the sensor's mounting (identity when body = sensor).
        stamps_ns: (M,) the cloud stamps asked for.
        positions: (M, 3) ``T_world_body`` translation, NaN where unknown.
        quaternions: (M, 4) ``T_world_body`` rotation (x, y, z, w), NaN where unknown.
        valid: (M,) bool.
        source: how the poses were found, for reports ("tf /tf, /tf_static", "/odometry", …).
    """

    body_frame: str
    world_frame: str | None
    T_body_sensor: npt.NDArray[np.float64]
    stamps_ns: npt.NDArray[np.int64]
    positions: npt.NDArray[np.float64]
    quaternions: npt.NDArray[np.float64]
    valid: npt.NDArray[np.bool_]
    source: str


class PlannerPath(NamedTuple):
    """One nav_msgs/Path or geometry_msgs/PoseArray message.

    Attributes:
        stamp_ns: header stamp (the receive time where the header has none), ns.
        frame_id: frame of the poses.
        positions: (P, 3) metres.
        quaternions: (P, 4) (x, y, z, w).
    """

    stamp_ns: int
    frame_id: str
    positions: npt.NDArray[np.float64]
    quaternions: npt.NDArray[np.float64]
