"""One reader for recorded flights: ROS 1 .bag, ROS 2 folders and bare .db3, ROS 1 and ROS 2 .mcap.

``open_bag(path)`` detects the format from the file's content (not its name) and returns a
``Bag``: a context manager that yields typed records with integer-nanosecond stamps — clouds,
the sensor's poses at the cloud stamps and the planner's path. Topics are found by message
type; every ``*_topic`` argument overrides the search, and a missing or ambiguous topic is an
error that lists the candidates.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol

import numpy as np

from rmfcli.bags.records import (
    CLOUD_TYPES,
    PATH_TYPES,
    POSE_ARRAY,
    POSE_TYPES,
    STRING,
    TFMESSAGE,
    VELODYNE_SCAN,
    Cloud,
    PlannerPath,
    PoseTrack,
    RawMessage,
    SensorPoses,
    TopicInfo,
)
from rmfcli.bags.tf import DEFAULT_MAX_EXTRAPOLATION_NS, TfTree
from rmfcli.errors import BagError
from rmfcli.geometry import interpolate_poses, make_transform
from rmfcli.pointcloud2 import CloudLayout, PointField, decode

ROS1_MAGIC = b"#ROSBAG V2.0\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"

# Where a bag carries this topic (std_msgs/String), its text says what the recording is; the
# bundled synthetic dataset uses it to say that it is synthetic.
INFO_TOPIC = "/rmfcli/dataset_info"


class Backend(Protocol):
    """What every format's reader provides."""

    path: Path
    format: str
    encoding: str
    types: Any

    def topics(self) -> list[TopicInfo]: ...
    def time_span(self) -> tuple[int, int]: ...
    def messages(self, topics: Collection[str] | None = None) -> Iterator[RawMessage]: ...
    def close(self) -> None: ...


def detect_format(path: Path) -> str:
    """``ros1-bag``, ``ros2-folder``, ``ros2-sqlite3`` or ``mcap`` from the content of ``path``.

    Raises:
        BagError: missing path, empty file, or a file that is none of these.
    """
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            return "ros2-folder"
        raise BagError(f"{path}: a folder without metadata.yaml is not a ROS 2 bag")
    try:
        with path.open("rb") as f:
            head = f.read(16)
    except OSError as err:
        raise BagError(f"{path}: cannot open it ({err.strerror})") from err
    if not head:
        raise BagError(f"{path}: the file is empty, not a bag")
    if head.startswith(ROS1_MAGIC[: len(head)]) and len(head) >= len(ROS1_MAGIC) - 3:
        return "ros1-bag"
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(SQLITE_MAGIC):
        return "ros2-sqlite3"
    raise BagError(f"{path}: not a ROS 1 bag, ROS 2 bag or MCAP file (it starts with {head[:8]!r})")


def _open_backend(path: Path) -> Backend:
    kind = detect_format(path)
    if kind == "ros1-bag":
        from rmfcli.bags._rosbags import Ros1BagBackend

        return Ros1BagBackend(path)
    if kind == "ros2-folder":
        from rmfcli.bags._rosbags import Ros2DirBackend

        return Ros2DirBackend(path)
    if kind == "ros2-sqlite3":
        from rmfcli.bags._rosbags import Db3Backend

        return Db3Backend(path)
    from rmfcli.bags._mcap import McapBackend

    return McapBackend(path)


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _vec(v: Any) -> tuple[float, float, float]:
    return (float(v.x), float(v.y), float(v.z))


def _quat(q: Any) -> tuple[float, float, float, float]:
    return (float(q.x), float(q.y), float(q.z), float(q.w))


def cloud_layout(msg: Any) -> CloudLayout:
    """The ``CloudLayout`` of a decoded sensor_msgs/PointCloud2 message object."""
    return CloudLayout(
        tuple(
            PointField(str(f.name), int(f.offset), int(f.datatype), int(f.count))
            for f in msg.fields
        ),
        int(msg.height),
        int(msg.width),
        int(msg.point_step),
        int(msg.row_step),
        bool(msg.is_bigendian),
    )


class Bag:
    """An open recorded flight. Use as a context manager, or call ``close``."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._backend = _open_backend(self.path)
        self.format: str = self._backend.format
        self.encoding: str = self._backend.encoding
        self.topics: dict[str, TopicInfo] = {t.name: t for t in self._backend.topics()}
        self._tf: TfTree | None = None
        self._velodyne: Any = None

    # -- context manager -----------------------------------------------------------------------
    def __enter__(self) -> Bag:
        return self

    def __exit__(
        self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        self._backend.close()

    # -- basics --------------------------------------------------------------------------------
    @property
    def backend(self) -> Backend:
        return self._backend

    def time_span(self) -> tuple[int, int]:
        """(first, last) receive time, ns; (0, 0) for an empty bag."""
        return self._backend.time_span()

    def topics_of_type(self, *msgtypes: str) -> list[str]:
        return sorted(t.name for t in self.topics.values() if t.msgtype in msgtypes)

    def raw_messages(self, topics: Collection[str] | None = None) -> Iterator[RawMessage]:
        """Every message (of ``topics``), serialised, in receive-time order."""
        return self._backend.messages(topics)

    def deserialize(self, raw: RawMessage) -> Any:
        return self._backend.types.deserialize(raw.data, raw.msgtype)

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        return bytes(self._backend.types.serialize(msg, msgtype))

    def _choose(
        self,
        override: str | None,
        msgtypes: tuple[str, ...],
        what: str,
        option: str,
        required: bool,
    ) -> str | None:
        candidates = self.topics_of_type(*msgtypes)
        listing = ", ".join(candidates) or "none"
        kinds = " or ".join(msgtypes)
        if override is not None:
            info = self.topics.get(override)
            if info is None:
                raise BagError(
                    f"{self.path}: no topic {override!r}; {what} topics ({kinds}): {listing}"
                )
            if info.msgtype not in msgtypes:
                raise BagError(
                    f"{self.path}: topic {override} is {info.msgtype}, not {kinds}; "
                    f"{what} topics: {listing}"
                )
            return override
        if len(candidates) == 1:
            return candidates[0]
        if not candidates:
            if required:
                nor = f" (nor {', '.join(msgtypes[1:])})" if len(msgtypes) > 1 else ""
                raise BagError(
                    f"{self.path}: no {msgtypes[0]} topic{nor}; topics in the bag: "
                    f"{', '.join(sorted(self.topics)) or 'none'}"
                )
            return None
        raise BagError(f"{self.path}: several {what} topics ({listing}); choose one with {option}")

    def cloud_topic(self, override: str | None = None) -> str:
        """The cloud topic: PointCloud2 or raw VelodyneScan packets (``--cloud-topic``
        overrides)."""
        topic = self._choose(override, CLOUD_TYPES, "PointCloud2", "--cloud-topic", True)
        assert topic is not None
        return topic

    def cloud_count(self, topic: str) -> int:
        """Clouds on ``topic``, from the index."""
        return self.topics[topic].count

    def is_packet_topic(self, topic: str) -> bool:
        """True for a topic of raw Velodyne packets (its clouds are decoded, not stored)."""
        return self.topics[topic].msgtype == VELODYNE_SCAN

    def path_topic(self, override: str | None = None) -> str | None:
        """The planner path topic (nav_msgs/Path or geometry_msgs/PoseArray), or None."""
        return self._choose(override, PATH_TYPES, "path", "--path-topic", False)

    def info_text(self) -> str | None:
        """The dataset note of ``INFO_TOPIC`` (e.g. "SYNTHETIC …"), if the bag has one."""
        if self.topics.get(INFO_TOPIC, None) is None or self.topics[INFO_TOPIC].msgtype != STRING:
            return None
        for raw in self.raw_messages([INFO_TOPIC]):
            return str(self.deserialize(raw).data)
        return None

    # -- clouds --------------------------------------------------------------------------------
    def decode_cloud(self, raw: RawMessage, *, keep_fields: bool = True) -> tuple[Cloud, Any]:
        """A cloud record and the message object it came from (PointCloud2 or VelodyneScan)."""
        msg = self.deserialize(raw)
        if raw.msgtype == VELODYNE_SCAN:
            return self._decode_packets(raw, msg, keep_fields), msg
        layout = cloud_layout(msg)
        try:
            dec = decode(layout, msg.data, keep_fields=keep_fields)
        except BagError as err:
            raise BagError(f"{self.path}: topic {raw.topic}: {err}") from err
        cloud = Cloud(
            _stamp_ns(msg.header.stamp),
            raw.log_ns,
            str(msg.header.frame_id).lstrip("/"),
            dec.points,
            dec.fields,
            layout,
            dec.record_index,
        )
        return cloud, msg

    def velodyne_decoder(self) -> Any:
        """The packet decoder of this bag (velodyne-decoder, imported on first use)."""
        if self._velodyne is None:
            from rmfcli.bags._velodyne import VelodyneDecoder

            self._velodyne = VelodyneDecoder(str(self.path))
        return self._velodyne

    def _decode_packets(self, raw: RawMessage, msg: Any, keep_fields: bool) -> Cloud:
        points, fields, _ = self.velodyne_decoder().decode(msg)
        return decoded_cloud(
            _stamp_ns(msg.header.stamp),
            raw.log_ns,
            str(msg.header.frame_id).lstrip("/"),
            points,
            fields if keep_fields else {},
        )

    def clouds(self, topic: str | None = None, *, keep_fields: bool = True) -> Iterator[Cloud]:
        """The clouds of the cloud topic (PointCloud2, or VelodyneScan decoded), in receive
        order."""
        name = self.cloud_topic(topic)
        for raw in self.raw_messages([name]):
            yield self.decode_cloud(raw, keep_fields=keep_fields)[0]

    # -- frames and poses ----------------------------------------------------------------------
    def tf_tree(self) -> TfTree:
        """The frame tree of every TFMessage topic (``*tf_static`` topics are static)."""
        if self._tf is None:
            tree = TfTree()
            topics = self.topics_of_type(TFMESSAGE)
            for raw in self.raw_messages(topics) if topics else ():
                static = raw.topic.endswith("tf_static")
                for tr in self.deserialize(raw).transforms:
                    tree.add(
                        str(tr.header.frame_id),
                        str(tr.child_frame_id),
                        _stamp_ns(tr.header.stamp),
                        _vec(tr.transform.translation),
                        _quat(tr.transform.rotation),
                        static=static,
                    )
            self._tf = tree
        return self._tf

    def pose_track(self, topic: str) -> PoseTrack:
        """Every pose of an Odometry / PoseStamped / PoseWithCovarianceStamped topic."""
        info = self.topics[topic]
        stamps: list[int] = []
        pos: list[tuple[float, float, float]] = []
        rot: list[tuple[float, float, float, float]] = []
        parent = child = ""
        for raw in self.raw_messages([topic]):
            msg = self.deserialize(raw)
            pose = msg.pose.pose if info.msgtype != "geometry_msgs/msg/PoseStamped" else msg.pose
            stamps.append(_stamp_ns(msg.header.stamp) or raw.log_ns)
            pos.append(_vec(pose.position))
            rot.append(_quat(pose.orientation))
            parent = str(msg.header.frame_id).lstrip("/")
            child = str(getattr(msg, "child_frame_id", "")).lstrip("/")
        order = np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")
        return PoseTrack(
            np.asarray(stamps, dtype=np.int64)[order],
            np.asarray(pos, dtype=np.float64).reshape(-1, 3)[order],
            np.asarray(rot, dtype=np.float64).reshape(-1, 4)[order],
            parent,
            child,
        )

    def sensor_poses(
        self,
        sensor_frame: str,
        stamps_ns: Any,
        pose_topic: str | None = None,
        *,
        max_extrapolation_ns: int = DEFAULT_MAX_EXTRAPOLATION_NS,
    ) -> SensorPoses:
        """The robot's pose at each stamp and the sensor's mounting on it.

        The body frame is the top of the chain of static transforms above the sensor frame
        (``base_link`` for world → base_link → velodyne), the sensor frame itself where tf has
        none. Poses come from ``pose_topic`` if given; otherwise from tf when a moving
        transform connects the body frame to a fixed root, else from the one Odometry /
        PoseStamped topic. A pose topic whose child frame is the sensor or lies on the static
        chain is used from that frame.

        Raises:
            BagError: an unknown or wrong-typed ``pose_topic``, several pose topics and no tf.
        """
        stamps = np.atleast_1d(np.asarray(stamps_ns, dtype=np.int64))
        tree = self.tf_tree()
        sensor = sensor_frame.lstrip("/")
        body = tree.static_root(sensor) if sensor in tree.frames else sensor

        def mounting(frame: str) -> np.ndarray:
            # T_frame_sensor over a static chain: the same at any stamp (and there may be none).
            return tree.lookup(frame, sensor, [0])[0][0] if frame != sensor else np.eye(4)

        T_body_sensor = mounting(body)
        nan = np.full((len(stamps), 3), np.nan), np.full((len(stamps), 4), np.nan)
        tf_topics = self.topics_of_type(TFMESSAGE)
        use_tf = False
        if pose_topic is not None:
            info = self.topics.get(pose_topic)
            allowed = (*POSE_TYPES, TFMESSAGE)
            cands = ", ".join(self.topics_of_type(*allowed)) or "none"
            if info is None:
                raise BagError(f"{self.path}: no topic {pose_topic!r}; pose topics: {cands}")
            if info.msgtype not in allowed:
                raise BagError(
                    f"{self.path}: topic {pose_topic} is {info.msgtype}, not Odometry, "
                    f"PoseStamped or TFMessage; pose topics: {cands}"
                )
            use_tf = info.msgtype == TFMESSAGE
        else:
            use_tf = tree.parent(body) is not None
            if not use_tf:
                pose_topic = self._choose(None, POSE_TYPES, "pose", "--pose-topic", False)
        if use_tf:
            if tree.parent(body) is None:
                return SensorPoses(
                    body,
                    None,
                    T_body_sensor,
                    stamps,
                    *nan,
                    np.zeros(len(stamps), bool),
                    "none (tf has no transform above " + body + ")",
                )
            world = tree.root(body)
            T, valid = tree.lookup(world, body, stamps)
            from rmfcli.geometry import matrix_to_quaternion

            pos = np.where(valid[:, None], T[:, :3, 3], np.nan)
            quat = np.where(valid[:, None], matrix_to_quaternion(T[:, :3, :3]), np.nan)
            return SensorPoses(
                body, world, T_body_sensor, stamps, pos, quat, valid, f"tf ({', '.join(tf_topics)})"
            )
        if pose_topic is None:
            return SensorPoses(
                body, None, T_body_sensor, stamps, *nan, np.zeros(len(stamps), bool), "none"
            )
        track = self.pose_track(pose_topic)
        child = track.child or body
        if (
            child != body
            and child in tree.frames
            and child in tree.ancestors(sensor)
            and all(
                tree.is_static(f)
                for f in tree.ancestors(sensor)[: tree.ancestors(sensor).index(child)]
            )
        ):
            body = child
            T_body_sensor = mounting(body)
        pos, quat, valid = interpolate_poses(
            track.stamps_ns,
            track.positions,
            track.quaternions,
            stamps,
            max_extrapolation_ns=max_extrapolation_ns,
        )
        return SensorPoses(
            body, track.parent or None, T_body_sensor, stamps, pos, quat, valid, pose_topic
        )

    # -- planner path --------------------------------------------------------------------------
    def planner_paths(self, topic: str | None = None) -> list[PlannerPath]:
        """Every message of the path topic (none when the bag has no path)."""
        name = self.path_topic(topic)
        if name is None:
            return []
        out: list[PlannerPath] = []
        is_array = self.topics[name].msgtype == POSE_ARRAY
        for raw in self.raw_messages([name]):
            msg = self.deserialize(raw)
            poses = list(msg.poses) if is_array else [p.pose for p in msg.poses]
            out.append(
                PlannerPath(
                    _stamp_ns(msg.header.stamp) or raw.log_ns,
                    str(msg.header.frame_id).lstrip("/"),
                    np.asarray([_vec(p.position) for p in poses], dtype=np.float64).reshape(-1, 3),
                    np.asarray([_quat(p.orientation) for p in poses], dtype=np.float64).reshape(
                        -1, 4
                    ),
                )
            )
        return out


def decoded_cloud(
    stamp_ns: int,
    log_ns: int,
    frame_id: str,
    points: Any,
    fields: dict[str, Any] | None = None,
) -> Cloud:
    """A ``Cloud`` record for points that were never a PointCloud2 (decoded packets, pcap
    frames, files): its layout describes x, y, z float32 records, one a point."""
    pts = np.ascontiguousarray(np.asarray(points, dtype=np.float32).reshape(-1, 3))
    n = len(pts)
    layout = CloudLayout(
        (PointField("x", 0, 7), PointField("y", 4, 7), PointField("z", 8, 7)), 1, n, 12, 12 * n
    )
    return Cloud(
        stamp_ns, log_ns, frame_id, pts, fields or {}, layout, np.arange(n, dtype=np.int64)
    )


def open_bag(path: str | Path) -> Bag:
    """Open a recorded flight of any supported format (see module docstring)."""
    return Bag(path)


def stitch_paths(paths: list[PlannerPath]) -> np.ndarray:
    """One reference path from a planner that re-plans: each message up to where the next starts.

    Returns:
        (P, 3) positions in the paths' frame (the frame of the first message).
    """
    pieces: list[np.ndarray] = []
    for i, p in enumerate(paths):
        pts = p.positions
        if i + 1 < len(paths) and len(pts) and len(paths[i + 1].positions):
            start = paths[i + 1].positions[0]
            cut = int(np.argmin(np.linalg.norm(pts - start, axis=1)))
            pts = pts[:cut]
        pieces.append(pts)
    return np.concatenate(pieces) if pieces else np.empty((0, 3))


__all__ = ["Bag", "decoded_cloud", "detect_format", "make_transform", "open_bag", "stitch_paths"]
