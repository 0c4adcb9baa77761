"""What every recording offers the pipelines (``inspect``, ``filter``, ``features``, ``replay``).

A ``Bag`` (ROS 1 / ROS 2 / MCAP, PointCloud2 or raw Velodyne packets) already is one; the
sources here give the same interface for recordings that are no bag: an Ouster pcap capture
and a folder of frame files. They have one pseudo-topic of clouds, no tf, no planner path, and
poses only where a poses file comes with them.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from rmfcli.bags.records import Cloud, PlannerPath, SensorPoses
from rmfcli.errors import BagError
from rmfcli.geometry import matrix_to_quaternion


class Source(Protocol):
    """A recorded flight of any kind, as the pipelines use it."""

    path: Path
    format: str

    def __enter__(self) -> Any: ...
    def __exit__(
        self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None
    ) -> None: ...
    def close(self) -> None: ...
    def cloud_topic(self, override: str | None = None) -> str: ...
    def cloud_count(self, topic: str) -> int: ...
    def is_packet_topic(self, topic: str) -> bool: ...
    def clouds(self, topic: str | None = None, *, keep_fields: bool = True) -> Iterator[Cloud]: ...
    def sensor_poses(
        self, sensor_frame: str, stamps_ns: Any, pose_topic: str | None = None
    ) -> SensorPoses: ...
    def planner_paths(self, topic: str | None = None) -> list[PlannerPath]: ...
    def path_topic(self, override: str | None = None) -> str | None: ...
    def info_text(self) -> str | None: ...


def no_poses(frame: str, stamps_ns: Any, why: str) -> SensorPoses:
    """A ``SensorPoses`` that has none (body = sensor, every pose NaN)."""
    st = np.atleast_1d(np.asarray(stamps_ns, dtype=np.int64))
    return SensorPoses(
        frame,
        None,
        np.eye(4),
        st,
        np.full((len(st), 3), np.nan),
        np.full((len(st), 4), np.nan),
        np.zeros(len(st), dtype=bool),
        f"none ({why})",
    )


def poses_from_matrices(
    frame: str,
    world: str,
    stamps_ns: Any,
    T_world_sensor: npt.NDArray[np.float64],
    source: str,
    valid: npt.NDArray[np.bool_] | None = None,
) -> SensorPoses:
    """A ``SensorPoses`` of the sensor itself (body = sensor) from (S, 4, 4) matrices."""
    st = np.atleast_1d(np.asarray(stamps_ns, dtype=np.int64))
    T = np.asarray(T_world_sensor, dtype=np.float64).reshape(-1, 4, 4)
    ok = np.ones(len(T), dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    return SensorPoses(
        frame,
        world,
        np.eye(4),
        st,
        np.where(ok[:, None], T[:, :3, 3], np.nan),
        np.where(ok[:, None], matrix_to_quaternion(T[:, :3, :3]), np.nan),
        ok,
        source,
    )


class SingleStreamSource:
    """The parts of a non-bag source with one stream of clouds: the pseudo-topic, context
    manager, no path, no dataset note. Subclasses set ``path``, ``format``, ``TOPIC`` and
    implement ``clouds``, ``cloud_count``, ``sensor_poses`` and ``describe``."""

    TOPIC = "clouds"
    path: Path
    format: str

    def __enter__(self) -> SingleStreamSource:
        return self

    def __exit__(
        self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        pass

    def cloud_topic(self, override: str | None = None) -> str:
        if override is not None and override != self.TOPIC:
            raise BagError(
                f"{self.path}: no topic {override!r}; a {self.format} has one stream of clouds, "
                f"{self.TOPIC}"
            )
        return self.TOPIC

    def is_packet_topic(self, topic: str) -> bool:
        # Not a bag topic: a filter can only write its clouds to .npz.
        return True

    def planner_paths(self, topic: str | None = None) -> list[PlannerPath]:
        self.path_topic(topic)
        return []

    def path_topic(self, override: str | None = None) -> str | None:
        if override is not None:
            raise BagError(f"--path-topic {override}: a {self.format} holds no planner path")
        return None

    def info_text(self) -> str | None:
        return None

    def check_pose_topic(self, pose_topic: str | None) -> None:
        if pose_topic is not None:
            raise BagError(
                f"--pose-topic {pose_topic}: a {self.format} has no pose topics (give a KITTI "
                "poses file with --poses-file)"
            )
