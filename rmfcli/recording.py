"""A recorded flight as a replay or a map needs it: every scan's stamp, recorded sensor pose
and point count, read once; the planner path; and the scans themselves, streamed from the file
when they are asked for (``StreamedScans``), so that an hour of flight never has to fit in
memory.

``load_recording`` reads the file twice: once for stamps, frames, poses (and, for LiDAR
odometry, the points one by one), and then, lazily, for the scans in order, through a window
of at most ``SCAN_WINDOW`` decoded scans.
"""

from __future__ import annotations

import operator
from collections import deque
from collections.abc import Callable, Generator, Iterator, Sequence
from pathlib import Path
from typing import Any, NamedTuple, overload

import numpy as np
import numpy.typing as npt

from rmfcli.errors import BagError
from rmfcli.geometry import make_transform

FloatArray = npt.NDArray[np.float64]
Points = npt.NDArray[np.float32]

# Decoded scans kept at once: the replay's nearest-pose sync looks 30 scans ahead of the
# current one (``rmfcli.replay.NEAREST_POSE_WINDOW``); the rest is slack.
SCAN_WINDOW = 64


class StreamedScans(Sequence[Points]):
    """The scans of a recording file, decoded in order as they are indexed.

    Indexing forward (or within the last ``window`` scans) costs one decode per scan; indexing
    further back reopens the file and reads up to the scan again (a new replay episode does
    that once). ``counts`` holds every scan's number of points without decoding it.

    Args:
        open_stream: a new iterator over the scans, (N_i, 3) float32, metres, sensor frame.
        counts: (S,) points per scan.
        window: scans kept decoded.
    """

    def __init__(
        self,
        open_stream: Callable[[], Iterator[Points]],
        counts: npt.NDArray[np.int64],
        window: int = SCAN_WINDOW,
    ) -> None:
        self._open = open_stream
        self.counts = counts
        self._buffer: deque[Points] = deque(maxlen=window)
        self._stream: Iterator[Points] | None = None
        self._next = 0  # the index the stream yields next
        self.reopened = 0

    def __len__(self) -> int:
        return len(self.counts)

    @overload
    def __getitem__(self, index: int) -> Points: ...
    @overload
    def __getitem__(self, index: slice) -> Sequence[Points]: ...
    def __getitem__(self, index: int | slice) -> Points | Sequence[Points]:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        i = operator.index(index)
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(f"scan {index} of {len(self)}")
        first = self._next - len(self._buffer)
        if first <= i < self._next:
            return self._buffer[i - first]
        if self._stream is None or i < first:
            self._restart()
        assert self._stream is not None
        while self._next <= i:
            try:
                points = next(self._stream)
            except StopIteration:
                raise BagError(
                    f"the recording ended after {self._next} of {len(self)} scans on a second "
                    "read: did it change while in use?"
                ) from None
            if len(points) != self.counts[self._next]:
                raise BagError(
                    f"scan {self._next} read {len(points)} points, {self.counts[self._next]} "
                    "before: did the recording change while in use?"
                )
            self._buffer.append(points)
            self._next += 1
        return self._buffer[-1]

    def _restart(self) -> None:
        if self._stream is not None:
            self.reopened += 1
        self.close()
        self._stream = self._open()
        self._next = 0

    def close(self) -> None:
        """Close the file (a later index opens it again)."""
        self._buffer.clear()
        if self._stream is not None:
            if isinstance(self._stream, Generator):  # it holds the file open
                self._stream.close()
            self._stream = None
        self._next = 0


class Recording(NamedTuple):
    """What a replay needs of a recorded flight, read once.

    Attributes:
        source: the bag's path.
        cloud_topic: the PointCloud2 topic read.
        stamps_ns: (S,) int64 cloud stamps of the usable scans.
        clouds: the S usable scans, (N_i, 3) float32, metres, sensor frame (invalid points
            dropped): ``StreamedScans`` for a file, any sequence of arrays otherwise.
        T_world_sensor: (S, 4, 4) the sensor's recorded pose at each scan.
        static: True when the bag had no poses (sensor at the identity).
        pose_source: where the poses came from.
        world_frame: the poses' fixed frame (None without poses).
        planner_path: (P, 3) the stitched planner path in {w}, cut where the recording ends,
            or None.
        path_topic: the planner path topic, or None.
        warnings: things the user should know (scans dropped, frames); no poses at all is
            ``static``, which each user of the recording words itself.
        note: the bag's dataset note (the synthetic dataset says that it is synthetic).
        trajectories: other sensor trajectories to show beside the flown one, (name, (S, 3)
            metres in {w}): the recorded poses when the replay flies on estimated ones.
    """

    source: str
    cloud_topic: str
    stamps_ns: npt.NDArray[np.int64]
    clouds: Sequence[Points]
    T_world_sensor: FloatArray
    static: bool
    pose_source: str
    world_frame: str | None
    planner_path: FloatArray | None
    path_topic: str | None
    warnings: list[str]
    note: str | None
    trajectories: tuple[tuple[str, FloatArray], ...] = ()

    @property
    def duration_s(self) -> float:
        return float(self.stamps_ns[-1] - self.stamps_ns[0]) / 1e9 if len(self.stamps_ns) else 0.0

    @property
    def sensor_positions(self) -> FloatArray:
        """(S, 3) the recorded sensor trajectory, metres, {w}."""
        return np.asarray(self.T_world_sensor[:, :3, 3])

    @property
    def point_counts(self) -> npt.NDArray[np.int64]:
        """(S,) points in each scan (without decoding a streamed one)."""
        if isinstance(self.clouds, StreamedScans):
            return self.clouds.counts
        return np.asarray([len(c) for c in self.clouds], dtype=np.int64)

    def close(self) -> None:
        """Close the file a streamed recording reads from (indexing opens it again)."""
        if isinstance(self.clouds, StreamedScans):
            self.clouds.close()


def load_recording(
    bag_path: str | Path,
    *,
    cloud_topic: str | None = None,
    pose_topic: str | None = None,
    path_topic: str | None = None,
    poses_mode: str = "recorded",
    options: Any = None,
) -> Recording:
    """Read every cloud's stamp and size, the sensor's pose at each, and the planner path of
    a recording; the scans themselves stream from the file when indexed (``StreamedScans``).

    Args:
        bag_path: any recording ``rmfcli.sources.open_source`` reads.
        poses_mode: ``recorded``, ``lidar-odometry`` or ``auto`` (``rmfcli.odometry``): with
            estimated poses the planner path, which lies in the recording's world frame, is
            not used, and the recorded trajectory (where there is one) is kept in
            ``trajectories``, brought into the estimate's frame by the first scan's pose.
        options: ``rmfcli.sources.SourceOptions`` (pcap metadata, frame rate, poses file).

    Raises:
        BagError: a missing or unreadable recording, no cloud topic (the message lists the
            topics), an unknown override topic, or no usable scan.
    """
    from rmfcli.bags.pipelines import resolve_poses, wants_odometry
    from rmfcli.bags.reader import stitch_paths
    from rmfcli.bags.records import BlindScans
    from rmfcli.sources import open_source

    warnings: list[str] = []
    trajectories: list[tuple[str, FloatArray]] = []
    stamps_list: list[int] = []
    counts_list: list[int] = []
    records: list[bool] = []
    with open_source(bag_path, options) as bag:
        topic = bag.cloud_topic(cloud_topic)
        frame = ""
        odo: Any = None
        for c in bag.clouds(topic, keep_fields=False):
            if not stamps_list:
                frame = c.frame_id
                odo = wants_odometry(bag, poses_mode, frame, pose_topic)
            stamps_list.append(c.stamp_ns)
            counts_list.append(len(c.points))
            records.append(c.layout.height * c.layout.width == 0)
            if odo is not None:
                odo.add(c.points)
        if not stamps_list:
            raise BagError(f"{bag.path}: topic {topic} has no messages")
        stamps = np.asarray(stamps_list, dtype=np.int64)
        no_records = np.asarray(records, dtype=bool)
        poses = resolve_poses(bag, poses_mode, frame, stamps, pose_topic, odo)
        if odo is not None:
            recorded = bag.sensor_poses(frame, stamps, pose_topic)
            if recorded.valid.any():
                trajectories.append(("recorded_poses", _recorded_in_estimate(recorded)))
        paths = bag.planner_paths(path_topic) if odo is None else []
        path_name = bag.path_topic(path_topic) if odo is None else None
        if odo is not None and bag.path_topic(path_topic) is not None:
            warnings.append(
                "the planner path is not used: it lies in the recording's world frame and the "
                "replay flies on poses estimated from the LiDAR; waypoints follow the estimated "
                "trajectory"
            )
        note = bag.info_text()
    counts = np.asarray(counts_list, dtype=np.int64)
    static = not poses.valid.any()
    if static:  # ``static`` says so; a replay and a map each word what it means for them
        T = np.repeat(np.eye(4)[None], len(stamps), axis=0)
        keep = np.ones(len(stamps), dtype=bool)
    else:
        keep = poses.valid
        if not keep.all():
            warnings.append(
                f"{bag_path}: {int((~keep).sum())} of {len(keep)} scans have no pose and are "
                "left out"
            )
        T_world_body = make_transform(poses.quaternions[keep], poses.positions[keep])
        T = T_world_body @ poses.T_body_sensor
    blind = BlindScans(
        total=int(keep.sum()),
        blind=int((counts[keep] == 0).sum()),
        empty=int(no_records[keep].sum()),
    ).warning(
        str(bag_path),
        some="the RMF sees nothing there",
        every="the replay flies blind, and its clearance and would-be collisions mean nothing",
    )
    if blind is not None:
        warnings.append(blind)
    planner: FloatArray | None = None
    if paths and not static:
        frames = {p.frame_id for p in paths}
        if poses.world_frame is not None and frames - {poses.world_frame}:
            warnings.append(
                f"planner path in frame {', '.join(sorted(frames))}, poses in "
                f"{poses.world_frame}: the path is used as if in {poses.world_frame}"
            )
        stitched = stitch_paths(paths)
        if len(stitched) >= 2:
            planner = _cut_at(stitched, T[-1, :3, 3])
    elif paths:
        warnings.append("the planner path is ignored: the bag has no poses to place it")
    kept_flags = keep.copy()

    def stream() -> Iterator[Points]:
        with open_source(bag_path, options) as again:
            clouds = again.clouds(topic, keep_fields=False)
            for cloud, k in zip(clouds, kept_flags, strict=False):
                if k:
                    yield cloud.points

    return Recording(
        source=str(bag_path),
        cloud_topic=topic,
        stamps_ns=stamps[keep],
        clouds=StreamedScans(stream, counts[keep]),
        T_world_sensor=T,
        static=static,
        pose_source=poses.source,
        world_frame=poses.world_frame,
        planner_path=planner,
        path_topic=path_name if planner is not None else None,
        warnings=warnings,
        note=note,
        trajectories=tuple(trajectories),
    )


def _recorded_in_estimate(recorded: Any) -> FloatArray:
    """(S, 3) the recorded sensor positions in the estimate's world (the body frame at the
    first scan): ``T_body_sensor · T_world_sensor(0)⁻¹ · T_world_sensor(i)``; NaN where a scan
    has no recorded pose."""
    ok = recorded.valid
    T = np.full((len(ok), 4, 4), np.nan)
    T[ok] = (
        make_transform(recorded.quaternions[ok], recorded.positions[ok]) @ recorded.T_body_sensor
    )
    first = T[int(np.argmax(ok))]
    rel = recorded.T_body_sensor @ np.linalg.inv(first) @ T
    return np.asarray(rel[:, :3, 3])


def _cut_at(path: FloatArray, last_position: FloatArray) -> FloatArray:
    """The path up to its point nearest the recording's last pose (a planner plans ahead of
    the robot; the part past the last scan has no LiDAR data to fly against)."""
    cut = int(np.argmin(np.linalg.norm(path - last_position, axis=1)))
    return path[: max(cut + 1, 2)]


def recorded_elevation_max_deg(recording: Recording, scans: int = 8) -> float | None:
    """The upper edge of the recorded sensor's vertical field, degrees above its xy-plane:
    the 99th percentile of the points' elevation over up to ``scans`` scans spread over the
    recording (a percentile, so that a few mist returns do not widen it); None without a
    point. What a policy bundle chooses its variant by (``choose_variant``)."""
    counts = recording.point_counts
    full = np.flatnonzero(counts > 0)
    if len(full) == 0:
        return None
    picks = full[np.linspace(0, len(full) - 1, min(scans, len(full))).round().astype(int)]
    elevations = []
    for i in sorted(set(int(k) for k in picks)):
        pts = np.asarray(recording.clouds[i], dtype=np.float64)[:, :3]
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts):
            elevations.append(np.degrees(np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1]))))
    if not elevations:
        return None
    return round(float(np.percentile(np.concatenate(elevations), 99.0)), 2)
