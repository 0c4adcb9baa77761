"""Poses from the LiDAR itself: KISS-ICP odometry, and which poses a command uses (``--poses``).

Only this module imports kiss-icp. ``LidarOdometry`` registers scans one by one and gives the
sensor's pose in the first scan's sensor frame, ``T_s0_s(i)``; ``estimated_poses`` turns those
into the ``SensorPoses`` a recording's own would be: the body frame is the recording's (tf's
mounting ``T_body_sensor`` where it has one) and the world is the body frame at the first
scan, so ``T_world_body(i) = T_body_sensor · T_s0_s(i) · T_body_sensor⁻¹``.

**Decision — KISS-ICP settings:** its defaults (max range 100 m, voxel = max range / 100,
20 points a voxel, adaptive threshold), with deskewing off. They met 7 mm / 0.23° on the real
indoor pair and 1.2 cm / 0.05° on the Ouster capture; deskewing, which needs per-point times
that not every recording has, moved the Ouster's third frame 11 cm off its poses file.
Measured in docs/benchmarks.md, on the real recordings and the synthetic mine flight, whose
walls carry metre-scale relief for this reason (docs/data.md).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from rmfcli.bags.records import SensorPoses
from rmfcli.errors import BagError, ConfigError
from rmfcli.geometry import matrix_to_quaternion

FloatArray = npt.NDArray[np.float64]

POSE_MODES = ("recorded", "lidar-odometry", "auto")
ESTIMATED_WORLD = "lidar_odom"
# Fewer points than this cannot be registered meaningfully: such a scan keeps the last pose
# and is marked invalid.
MIN_POINTS = 100


@dataclass(frozen=True)
class OdometrySettings:
    """KISS-ICP's settings (module docstring).

    Attributes:
        max_range_m / min_range_m: points farther / nearer are not used, metres.
        voxel_size_m: the map's voxel, metres (None: max range / 100, KISS-ICP's rule).
        max_points_per_voxel: points kept in each map voxel.
        deskew: motion-compensate each scan from its points' ``time`` field.
    """

    max_range_m: float = 100.0
    min_range_m: float = 0.0
    voxel_size_m: float | None = None
    max_points_per_voxel: int = 20
    deskew: bool = False

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def kiss_icp_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("kiss-icp")
    except PackageNotFoundError:
        return "not installed"


class LidarOdometry:
    """KISS-ICP over a stream of scans in the sensor frame."""

    def __init__(self, settings: OdometrySettings | None = None) -> None:
        self.settings = s = settings or OdometrySettings()
        try:
            from kiss_icp.config import KISSConfig
            from kiss_icp.kiss_icp import KissICP
        except ImportError as err:
            raise BagError(
                "lidar odometry (--poses lidar-odometry, or auto on a recording without poses) "
                "needs the kiss-icp package (pip install 'rmfcli[sources]')"
            ) from err
        cfg = KISSConfig()
        cfg.data.max_range = s.max_range_m
        cfg.data.min_range = s.min_range_m
        cfg.data.deskew = s.deskew
        cfg.mapping.voxel_size = s.voxel_size_m or s.max_range_m / 100.0
        cfg.mapping.max_points_per_voxel = s.max_points_per_voxel
        self._kiss = KissICP(cfg)
        self.poses: list[FloatArray] = []
        self.valid: list[bool] = []

    def add(self, points: npt.ArrayLike, times_s: npt.ArrayLike | None = None) -> FloatArray:
        """Register one scan: (N, 3) metres, sensor frame; per-point times (s) for deskewing.

        Returns:
            (4, 4) ``T_s0_s`` of this scan.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(pts) < MIN_POINTS:
            pose = self.poses[-1] if self.poses else np.eye(4)
            self.poses.append(pose.copy())
            self.valid.append(False)
            return pose
        if times_s is not None and self.settings.deskew:
            t = np.asarray(times_s, dtype=np.float64).ravel()
            span = float(t.max() - t.min()) if len(t) else 0.0
            t = (t - t.min()) / span if span > 0 else np.zeros(len(pts))
        else:
            t = np.zeros(len(pts))
        self._kiss.register_frame(pts, t)
        pose = np.asarray(self._kiss.last_pose, dtype=np.float64).copy()
        self.poses.append(pose)
        self.valid.append(True)
        return pose

    def source(self) -> str:
        return f"lidar odometry (KISS-ICP {kiss_icp_version()}, {len(self.poses)} scans)"


def estimated_poses(
    odometry: LidarOdometry,
    stamps_ns: npt.ArrayLike,
    body_frame: str,
    T_body_sensor: FloatArray,
) -> SensorPoses:
    """The odometry's trajectory as ``SensorPoses`` in the ``lidar_odom`` world (module
    docstring); one pose per registered scan, in order."""
    st = np.atleast_1d(np.asarray(stamps_ns, dtype=np.int64))
    if len(st) != len(odometry.poses):
        raise ConfigError(f"{len(st)} stamps for {len(odometry.poses)} registered scans")
    M = np.asarray(T_body_sensor, dtype=np.float64)
    P = np.asarray(odometry.poses, dtype=np.float64).reshape(-1, 4, 4)
    T = M @ P @ np.linalg.inv(M)
    valid = np.asarray(odometry.valid, dtype=bool)
    return SensorPoses(
        body_frame,
        ESTIMATED_WORLD,
        M,
        st,
        np.where(valid[:, None], T[:, :3, 3], np.nan),
        np.where(valid[:, None], matrix_to_quaternion(T[:, :3, :3]), np.nan),
        valid,
        odometry.source(),
    )


def needs_estimate(mode: str, recorded: SensorPoses) -> bool:
    """Whether ``--poses MODE`` runs the odometry, given what the recording has
    (``recorded``: its ``sensor_poses`` for no stamps, which says where poses would come from).

    Raises:
        ConfigError: an unknown mode.
    """
    if mode not in POSE_MODES:
        raise ConfigError(f"--poses must be one of {', '.join(POSE_MODES)}, got {mode!r}")
    has = not recorded.source.startswith("none")
    return mode == "lidar-odometry" or (mode == "auto" and not has)


def describe_choice(mode: str, recorded: SensorPoses) -> str:
    """What ``--poses MODE`` would use on this recording, in words (for inspect)."""
    if needs_estimate(mode, recorded):
        why = "asked for" if mode == "lidar-odometry" else "the recording has no poses"
        return f"lidar odometry (KISS-ICP; {why})"
    if recorded.source.startswith("none"):
        return "none: the recording has no poses (--poses auto would estimate them)"
    return f"recorded ({recorded.source})"


def estimate_for(
    clouds: Iterable[tuple[int, Any]],
    body_frame: str,
    T_body_sensor: FloatArray,
    settings: OdometrySettings | None = None,
    progress: Callable[[int], None] | None = None,
) -> SensorPoses:
    """Run the odometry over (stamp_ns, (N, 3) sensor-frame points) pairs."""
    odo = LidarOdometry(settings)
    stamps: list[int] = []
    for stamp, points in clouds:
        odo.add(points)
        stamps.append(int(stamp))
        if progress is not None:
            progress(len(stamps))
    if not stamps:
        raise BagError("no scan to estimate poses from")
    return estimated_poses(odo, stamps, body_frame, T_body_sensor)


def ate_rmse(estimate: FloatArray, truth: FloatArray) -> float:
    """Absolute trajectory error, metres: RMSE of the position differences after the rigid
    alignment (Horn / Umeyama, no scale) that minimises them — the TUM benchmark's ATE.

    Args:
        estimate / truth: (S, 3) positions of the same S instants.
    """
    A = np.asarray(estimate, dtype=np.float64).reshape(-1, 3)
    B = np.asarray(truth, dtype=np.float64).reshape(-1, 3)
    ma, mb = A.mean(axis=0), B.mean(axis=0)
    U, _, Vt = np.linalg.svd((B - mb).T @ (A - ma))
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    R = U @ D @ Vt
    err = (A - ma) @ R.T + mb - B
    return float(np.sqrt(np.mean(np.sum(err * err, axis=1))))
