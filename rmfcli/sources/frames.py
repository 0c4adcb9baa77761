"""A folder of per-frame files — PCD, PLY or KITTI ``.bin`` — as a recording.

Frames are taken in name order (natural order: ``2.pcd`` before ``10.pcd``). Stamps come from
``rate_hz`` when given (frame i at i / rate), else from the names where they are times — a
name with a decimal point is seconds (``1673400472.138.pcd``), an integer of 18–19 digits
nanoseconds, 15–17 microseconds, 12–14 milliseconds — else frame i is at i / 10 Hz and
``stamp_source`` says that it was assumed. Poses come from a KITTI poses file (one line a
frame): ``poses_file``, or ``poses.txt`` inside the folder.

``.bin`` is KITTI's Velodyne layout: float32 records x, y, z, reflectance. PCD and PLY are read
by Open3D (points only). Non-finite and (0, 0, 0) points are dropped as "no return".
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from rmfcli.bags.reader import decoded_cloud
from rmfcli.bags.records import Cloud, SensorPoses
from rmfcli.errors import BagError
from rmfcli.sources.base import SingleStreamSource, no_poses, poses_from_matrices
from rmfcli.sources.poses_file import read_kitti_poses

FRAME_SUFFIXES = (".pcd", ".ply", ".bin")
DEFAULT_RATE_HZ = 10.0
SENSOR_FRAME = "sensor"


def frame_files(folder: Path) -> list[Path]:
    """The frame files of ``folder`` in natural name order (all of one suffix).

    Raises:
        BagError: no frame file, or frames of several kinds.
    """
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in FRAME_SUFFIXES]
    if not files:
        raise BagError(
            f"{folder}: a folder with no metadata.yaml (not a ROS 2 bag) and no "
            f"{'/'.join(FRAME_SUFFIXES)} frames"
        )
    kinds = sorted({p.suffix.lower() for p in files})
    if len(kinds) > 1:
        raise BagError(f"{folder}: frames of several kinds ({', '.join(kinds)}); keep one kind")

    def key(p: Path) -> list[Any]:
        return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.stem)]

    return sorted(files, key=key)


def stamps_from_names(files: list[Path], rate_hz: float | None) -> tuple[np.ndarray, str]:
    """(F,) int64 stamps, ns, and how they were found (for inspect)."""
    n = len(files)
    if rate_hz is not None:
        return (np.arange(n) * (1e9 / rate_hz)).astype(np.int64), f"--rate {rate_hz:g} Hz"
    stems = [p.stem for p in files]
    if all(re.fullmatch(r"\d+\.\d+", s) for s in stems):
        ns = [
            int(a) * 1_000_000_000 + int((b + "000000000")[:9])
            for a, b in (s.split(".") for s in stems)
        ]
        how = "file names (seconds)"
    elif (
        all(s.isdigit() for s in stems)
        and len({len(s) for s in stems}) == 1
        and len(stems[0]) >= 12
    ):
        digits = len(stems[0])
        scale = 1 if digits >= 18 else 1_000 if digits >= 15 else 1_000_000
        unit = {1: "ns", 1_000: "µs", 1_000_000: "ms"}[scale]
        ns = [int(s) * scale for s in stems]
        how = f"file names ({unit})"
    else:
        st = (np.arange(n) * (1e9 / DEFAULT_RATE_HZ)).astype(np.int64)
        return st, f"assumed {DEFAULT_RATE_HZ:g} Hz (the names are no times; give --rate)"
    if max(ns) >= 2**63:  # int64 nanoseconds end in 2262
        raise BagError(
            f"{files[int(np.argmax(ns))]}: its name is a time past 2262 ({how}), which no "
            "stamp holds; give --rate"
        )
    st = np.asarray(ns, dtype=np.int64)
    if n > 1 and not (np.diff(st) > 0).all():
        raise BagError(f"{files[0].parent}: the stamps in the frame names do not increase")
    return st, how


def read_frame(path: Path) -> tuple[npt.NDArray[np.float32], dict[str, npt.NDArray[Any]]]:
    """(N, 3) float32 points, metres, sensor frame, and the fields a ``.bin`` carries.

    Raises:
        BagError: an unreadable or malformed file.
    """
    pts, fields, _, _ = _read_records(path)
    return pts, fields


def _read_records(
    path: Path,
) -> tuple[npt.NDArray[np.float32], dict[str, npt.NDArray[Any]], npt.NDArray[np.int64], int]:
    """``read_frame``'s points and fields, the index of each point among the file's records
    and their number (so that a frame of only NaN records is told from an empty file)."""
    fields: dict[str, npt.NDArray[Any]] = {}
    if path.suffix.lower() == ".bin":
        size = path.stat().st_size
        if size % 16:
            raise BagError(
                f"{path}: {size} bytes is no whole number of KITTI records (4 float32: x y z "
                "reflectance)"
            )
        rec = np.fromfile(path, dtype="<f4").reshape(-1, 4)
        pts, fields["intensity"] = rec[:, :3], rec[:, 3]
    else:
        from rmfcli.quiet import native_output_silenced, quiet_import

        quiet_import("open3d")  # whole: a SIGTERM mid-import exits 1 (rmfcli.quiet)
        import open3d as o3d

        # A file that is not what its suffix says: RPly's lines go to the descriptors, past
        # sys.stdout, and Open3D's ANSI warning through its logger (to sys.stdout where Python
        # prints, to fd 1 otherwise); the error below says it in one line.
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        with native_output_silenced():
            pcd = o3d.io.read_point_cloud(
                path, remove_nan_points=False, remove_infinite_points=False
            )
        pts = np.asarray(pcd.points, dtype=np.float32)
        if not len(pts) and path.stat().st_size > 0 and not _declares_no_points(path):
            raise BagError(f"{path}: Open3D read no point from it (not a {path.suffix} cloud?)")
    ok = np.isfinite(pts).all(axis=1) & (pts != 0).any(axis=1)
    valid = {k: v[ok] for k, v in fields.items()}
    index = np.flatnonzero(ok).astype(np.int64)
    return np.ascontiguousarray(pts[ok]), valid, index, len(ok)


def _declares_no_points(path: Path) -> bool:
    head = path.read_bytes()[:2048]
    return bool(re.search(rb"^(POINTS 0|element vertex 0)\s*$", head, re.M))


class FramesSource(SingleStreamSource):
    """A folder of frame files (module docstring)."""

    TOPIC = "frames"

    def __init__(
        self, folder: Path, *, rate_hz: float | None = None, poses_file: Path | None = None
    ) -> None:
        self.path = folder
        self.format = "frames-folder"
        self.files = frame_files(folder)
        self.stamps_ns, self.stamp_source = stamps_from_names(self.files, rate_hz)
        if poses_file is None and (folder / "poses.txt").is_file():
            poses_file = folder / "poses.txt"
        self.poses_file = poses_file
        self._poses = read_kitti_poses(poses_file, expected=len(self.files)) if poses_file else None

    def cloud_count(self, topic: str) -> int:
        return len(self.files)

    def clouds(self, topic: str | None = None, *, keep_fields: bool = True) -> Iterator[Cloud]:
        self.cloud_topic(topic)
        for path, stamp in zip(self.files, self.stamps_ns, strict=True):
            pts, fields, index, records = _read_records(path)
            cloud = decoded_cloud(
                int(stamp), int(stamp), SENSOR_FRAME, pts, fields if keep_fields else {}
            )
            # The file's records, not only its valid points: an empty file is told from one
            # of NaN records (``BlindScans``).
            if records != len(pts):
                layout = cloud.layout._replace(width=records, row_step=12 * records)
                cloud = cloud._replace(layout=layout, record_index=index)
            yield cloud

    def sensor_poses(
        self, sensor_frame: str, stamps_ns: Any, pose_topic: str | None = None
    ) -> SensorPoses:
        """The poses file's pose of each frame whose stamp is asked for (none without one)."""
        self.check_pose_topic(pose_topic)
        st = np.atleast_1d(np.asarray(stamps_ns, dtype=np.int64))
        if self._poses is None:
            return no_poses(sensor_frame, st, "no poses file")
        index = np.searchsorted(self.stamps_ns, st)
        index = np.clip(index, 0, len(self.stamps_ns) - 1)
        valid = self.stamps_ns[index] == st
        return poses_from_matrices(
            sensor_frame,
            "poses_file",
            st,
            self._poses[index],
            f"poses file {self.poses_file}",
            valid,
        )

    def describe(self) -> dict[str, Any]:
        """Inspect's view: the frames, their kind and stamps, the poses file."""
        first_pts, _ = read_frame(self.files[0])
        span = (int(self.stamps_ns[0]), int(self.stamps_ns[-1]))
        return {
            "kind": self.files[0].suffix.lower().lstrip("."),
            "frames": len(self.files),
            "first_file": self.files[0].name,
            "last_file": self.files[-1].name,
            "stamps": self.stamp_source,
            "span_ns": span,
            "first_valid_points": len(first_pts),
            "empty_files": sum(p.stat().st_size == 0 for p in self.files),
            "poses_file": str(self.poses_file) if self.poses_file else None,
        }
