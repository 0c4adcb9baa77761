"""Replay against recorded LiDAR (SPEC §8, thesis §7.3, §7.6).

The RMF flies its own simulated dynamics — PyBullet with the low-level controller in the loop,
no obstacle bodies at all — while its LiDAR is a recorded flight's scans. At each policy step:

1. pick a scan: by default the one whose sensor pose is nearest to the RMF among the next
   ``NEAREST_POSE_WINDOW`` scans, never going back in time (``sync="nearest-pose"``); or the
   scan recorded at the same time since the start (``sync="time"``; a bag without poses
   always syncs by time, since all its poses are the same);
2. SOR-filter it in the sensor frame (SOR only uses distances between points, so filtering
   before or after a rigid transform keeps the same points; the mask is computed once per scan
   and cached in memory and, optionally, on disk);
3. bring it through the recorded pose into {w} and from {w} into the RMF's body frame;
4. extract ``s_pc`` with ``pointcloud_features`` (the simulator's code) and act.

A step "would have been a collision" when a kept recorded point lies within
``COLLISION_RADIUS_M`` of the RMF's centre; the replay counts those steps and flies on.

**Decision — yaw:** the RMF starts at the recorded start position with yaw 0 in the bag's world
frame, whatever the recording robot's heading: every policy is trained with yaw held at 0, its
actions are world-frame accelerations and its features body-frame distances, so {b} must be
{w} up to the tilt for the two to agree.

**Decision — waypoints:** every ``waypoint_spacing_m`` metres along the planner's path
(re-planned messages stitched, then cut where the recording ends, since a planner plans past
the last scan), else along the recorded sensor trajectory, or from a waypoint file (SPEC §10).
The last waypoint also needs ‖v‖ < 0.3 m/s, as in the evaluation worlds.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from rmfcli.errors import BagError, ConfigError
from rmfcli.features import FeatureParams, odometry_features, pointcloud_features
from rmfcli.filtering import SorParams, statistical_outlier_removal
from rmfcli.geometry import make_transform
from rmfcli.sim.world import GOAL_SPEED_MPS, WAYPOINT_RADIUS_M

FloatArray = npt.NDArray[np.float64]

SYNC_MODES = ("nearest-pose", "time")
DEFAULT_WAYPOINT_SPACING_M = 3.0
# The RMF's collision box is 0.30 × 0.30 × 0.10 m around its centre (SPEC §1); a point nearer
# than the box's circumscribed sphere, √(0.15² + 0.15² + 0.05²) = 0.218 m, could touch it at
# some attitude. The replay counts a step as a collision when any kept point is that near.
COLLISION_RADIUS_M = 0.22
# Nearest-pose sync looks this many scans ahead (3 s at 10 Hz): far enough to catch up with
# a recording that flew faster than the RMF, near enough that a route passing the same place
# twice does not jump ahead.
NEAREST_POSE_WINDOW = 30
TIME_PER_M_S = 3.0
MIN_TIME_S = 30.0
# The limits of a world file (docs/worlds.md) hold for a replay's waypoints too: no more than
# this many, none farther than this from the first recorded pose (their frame's origin) — a
# waypoint 10⁹ m off would give the flight a time limit of centuries.
MAX_WAYPOINTS = 10_000
MAX_WAYPOINT_DISTANCE_M = 1_000.0


# -- waypoint files -----------------------------------------------------------------------------


def read_waypoint_file(path: str | Path) -> FloatArray:
    """Waypoints of a ``--waypoints`` file (SPEC §10): one ``x y z`` or ``x,y,z`` a line.

    ``#`` starts a comment; blank lines are skipped. Coordinates are in the frame of the bag's
    first recorded sensor pose.

    Returns:
        (W, 3) metres.

    Raises:
        ConfigError: a missing or empty file, a bad line (with its number), more than
            ``MAX_WAYPOINTS`` waypoints or one beyond ``MAX_WAYPOINT_DISTANCE_M`` on an axis.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"--waypoints {path}: no such file")
    points: list[tuple[float, float, float]] = []
    for number, line in enumerate(path.read_text(errors="replace").splitlines(), start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = [p for p in re.split(r"[,\s]+", text) if p]
        if len(parts) != 3:
            raise ConfigError(
                f"{path}:{number}: expected 3 numbers 'x y z' (or x,y,z), got {len(parts)}: "
                f"{text!r}"
            )
        try:
            xyz = tuple(float(p) for p in parts)
        except ValueError:
            raise ConfigError(f"{path}:{number}: not a number in {text!r}") from None
        if not all(math.isfinite(v) for v in xyz):
            raise ConfigError(f"{path}:{number}: coordinates must be finite, got {text!r}")
        if max(abs(v) for v in xyz) > MAX_WAYPOINT_DISTANCE_M:
            raise ConfigError(
                f"{path}:{number}: {text!r} lies beyond {MAX_WAYPOINT_DISTANCE_M:g} m of the "
                "first recorded pose; waypoints are metres in its frame"
            )
        if len(points) == MAX_WAYPOINTS:
            raise ConfigError(f"{path}:{number}: more than {MAX_WAYPOINTS:,} waypoints")
        points.append(xyz)  # type: ignore[arg-type]
    if not points:
        raise ConfigError(f"{path}: no waypoints (one 'x y z' per line, # for comments)")
    return np.asarray(points, dtype=np.float64)


def waypoints_along(polyline: npt.ArrayLike, spacing_m: float) -> FloatArray:
    """Points every ``spacing_m`` of arc length along ``polyline`` after its start, its end last.

    Args:
        polyline: (P, 3) metres.

    Returns:
        (W, 3) metres, 1 ≤ W ≤ ``MAX_WAYPOINTS``.

    Raises:
        ConfigError: a spacing that is not a positive finite number, or one that would give
            more than ``MAX_WAYPOINTS`` waypoints along this polyline.
    """
    if not (spacing_m > 0 and math.isfinite(spacing_m)):
        raise ConfigError(f"--waypoint-spacing must be a finite number > 0 m, got {spacing_m}")
    line = np.asarray(polyline, dtype=np.float64).reshape(-1, 3)
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(s[-1])
    # A last interval shorter than half the spacing is merged into the one before it.
    count = max(0, math.floor((total - 0.5 * spacing_m) / spacing_m + 1e-9))
    if count + 1 > MAX_WAYPOINTS:
        raise ConfigError(
            f"--waypoint-spacing {spacing_m:g} m gives {count + 1:,} waypoints along this "
            f"{total:,.0f} m path, more than {MAX_WAYPOINTS:,}; choose a larger spacing"
        )
    q = np.append(spacing_m * np.arange(1, count + 1), total)
    return np.stack([np.interp(q, s, line[:, k]) for k in range(3)], axis=1)


# -- the recording --------------------------------------------------------------------------


class Recording(NamedTuple):
    """What a replay needs of a recorded flight, read once.

    Attributes:
        source: the bag's path.
        cloud_topic: the PointCloud2 topic read.
        stamps_ns: (S,) int64 cloud stamps of the usable scans.
        clouds: S arrays (N_i, 3) float32, metres, sensor frame (invalid points dropped).
        T_world_sensor: (S, 4, 4) the sensor's recorded pose at each scan.
        static: True when the bag had no poses (sensor at the identity).
        pose_source: where the poses came from.
        world_frame: the poses' fixed frame (None without poses).
        planner_path: (P, 3) the stitched planner path in {w}, cut where the recording ends,
            or None.
        path_topic: the planner path topic, or None.
        warnings: things the user should know (no poses, scans dropped, frames).
        note: the bag's dataset note (the synthetic dataset says that it is synthetic).
        trajectories: other sensor trajectories to show beside the flown one, (name, (S, 3)
            metres in {w}): the recorded poses when the replay flies on estimated ones.
    """

    source: str
    cloud_topic: str
    stamps_ns: npt.NDArray[np.int64]
    clouds: list[npt.NDArray[np.float32]]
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


def load_recording(
    bag_path: str | Path,
    *,
    cloud_topic: str | None = None,
    pose_topic: str | None = None,
    path_topic: str | None = None,
    poses_mode: str = "recorded",
    options: Any = None,
) -> Recording:
    """Read every cloud, the sensor's pose at each, and the planner path of a recording.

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
    from rmfcli.sources import open_source

    warnings: list[str] = []
    trajectories: list[tuple[str, FloatArray]] = []
    with open_source(bag_path, options) as bag:
        topic = bag.cloud_topic(cloud_topic)
        clouds = list(bag.clouds(topic, keep_fields=False))
        if not clouds:
            raise BagError(f"{bag.path}: topic {topic} has no messages")
        stamps = np.asarray([c.stamp_ns for c in clouds], dtype=np.int64)
        frame = clouds[0].frame_id
        odo = wants_odometry(bag, poses_mode, frame, pose_topic)
        if odo is not None:
            for c in clouds:
                odo.add(c.points)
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
    static = not poses.valid.any()
    if static:
        warnings.append(
            f"{bag_path}: no sensor poses ({poses.source}); replaying a static sensor at the "
            "identity, scans in time order"
        )
        T = np.repeat(np.eye(4)[None], len(clouds), axis=0)
        keep = np.ones(len(clouds), dtype=bool)
    else:
        keep = poses.valid
        if not keep.all():
            warnings.append(
                f"{bag_path}: {int((~keep).sum())} of {len(keep)} scans have no pose and are "
                "left out"
            )
        T_world_body = make_transform(poses.quaternions[keep], poses.positions[keep])
        T = T_world_body @ poses.T_body_sensor
    kept_clouds = [c.points for c, k in zip(clouds, keep, strict=True) if k]
    no_records = sum(
        c.layout.height * c.layout.width == 0 for c, k in zip(clouds, keep, strict=True) if k
    )
    blind = sum(len(points) == 0 for points in kept_clouds)
    if blind:
        warnings.append(_blind_scans_warning(str(bag_path), blind, no_records, len(kept_clouds)))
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
    return Recording(
        source=str(bag_path),
        cloud_topic=topic,
        stamps_ns=stamps[keep],
        clouds=kept_clouds,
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


def _blind_scans_warning(source: str, blind: int, empty: int, total: int) -> str:
    what = f"{empty} empty, {blind - empty} with only NaN, infinite or (0, 0, 0) points"
    if blind == total:
        return (
            f"{source}: none of the {total} scans holds a valid point ({what}): the replay "
            "flies blind, and its clearance and would-be collisions mean nothing"
        )
    return f"{source}: {blind} of {total} scans hold no valid point ({what}); the RMF sees nothing there"


def _cut_at(path: FloatArray, last_position: FloatArray) -> FloatArray:
    """The path up to its point nearest the recording's last pose (a planner plans ahead of
    the robot; the part past the last scan has no LiDAR data to fly against)."""
    cut = int(np.argmin(np.linalg.norm(path - last_position, axis=1)))
    return path[: max(cut + 1, 2)]


# -- SOR masks ----------------------------------------------------------------------------------


class SorMasks:
    """SOR keep masks of a recording's scans, computed once per scan index.

    Args:
        recording: the scans.
        sor: the settings, or None for no filtering (every point kept).
        cache_file: an ``.npz`` to read masks from and write new ones to (keyed by the bag's
            identity, topic and settings), or None.
    """

    def __init__(
        self, recording: Recording, sor: SorParams | None, cache_file: Path | None = None
    ) -> None:
        self._clouds = recording.clouds
        self.sor = sor
        self.cache_file = cache_file
        self._masks: dict[int, npt.NDArray[np.bool_]] = {}
        self._new = 0
        self.seconds = 0.0
        if cache_file is not None and cache_file.is_file():
            try:
                with np.load(cache_file) as data:
                    for i, packed in zip(data["index"], data["packed"], strict=True):
                        n = len(self._clouds[int(i)])
                        self._masks[int(i)] = np.unpackbits(packed, count=n).astype(bool)
            except (OSError, KeyError, ValueError, IndexError):
                self._masks.clear()  # a stale or broken cache is recomputed, never trusted

    def __call__(self, index: int) -> npt.NDArray[np.bool_]:
        """(N_i,) bool: the points of scan ``index`` that SOR keeps."""
        mask = self._masks.get(index)
        if mask is None:
            pts = self._clouds[index]
            if self.sor is None:
                mask = np.ones(len(pts), dtype=bool)
            else:
                t0 = time.perf_counter()
                mask = statistical_outlier_removal(pts, self.sor).keep
                self.seconds += time.perf_counter() - t0
                self._new += 1
            self._masks[index] = mask
        return mask

    @property
    def computed(self) -> int:
        """Scans filtered in this run (not read from the cache)."""
        return self._new

    def save(self) -> None:
        """Write the masks to ``cache_file`` when new ones were computed (atomically)."""
        if self.cache_file is None or self.sor is None or not self._new:
            return
        from rmfcli.outputs import atomic_path

        index = np.asarray(sorted(self._masks), dtype=np.int64)
        width = max((len(self._clouds[i]) for i in index), default=0)
        packed = np.zeros((len(index), (width + 7) // 8), dtype=np.uint8)
        for row, i in enumerate(index):
            bits = np.packbits(self._masks[int(i)])
            packed[row, : len(bits)] = bits
        self.cache_file.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(self.cache_file) as tmp, tmp.open("wb") as f:
            np.savez(f, index=index, packed=packed)


def sor_skipped_scans(recording: Recording, sor: SorParams | None) -> int:
    """Scans that SOR passes through unfiltered by its small-cloud rule (``rmfcli.filtering``:
    fewer points than one neighbourhood, but not none); 0 without SOR."""
    if sor is None:
        return 0
    return sum(0 < len(c) < sor.neighbourhood for c in recording.clouds)


def scan_warnings(recording: Recording, sor: SorParams | None) -> list[str]:
    """What the replay's settings do to this recording's scans that the user should know:
    today, SOR skipped on small clouds. (Empty scans are in ``recording.warnings``.)"""
    skipped = sor_skipped_scans(recording, sor)
    if not skipped or sor is None:
        return []
    return [
        f"SOR skipped on {skipped} of {len(recording.clouds)} scans: they hold fewer than "
        f"{sor.neighbourhood} points (one neighbourhood at --sor-k {sor.k}), so the small-cloud "
        "rule passes them through unfiltered (docs/data.md)"
    ]


def sor_cache_file(recording: Recording, sor: SorParams | None) -> Path | None:
    """Where the SOR masks of this bag, topic and settings are cached (None without SOR).

    The key holds the bag's resolved path, size and modification time, so an edited or
    regenerated bag gets new masks.
    """
    if sor is None:
        return None
    from rmfcli.dataset import cache_dir

    src = Path(recording.source).resolve()
    # A ROS 2 bag folder changes with its metadata.yaml; a folder of frames with its listing.
    target = src / "metadata.yaml" if (src / "metadata.yaml").is_file() else src
    st = target.stat()
    key = json.dumps(
        [str(src), st.st_size, st.st_mtime_ns, recording.cloud_topic, sor.to_dict()],
        sort_keys=True,
    )
    return cache_dir() / "sor-masks" / f"{hashlib.sha1(key.encode()).hexdigest()[:16]}.npz"


# -- the replay environment -------------------------------------------------------------------


@dataclass(frozen=True)
class ReplaySettings:
    """How a replay flies.

    Attributes:
        sor: SOR settings, or None (``--no-filter``).
        sync: ``nearest-pose`` or ``time`` (see the module docstring).
        waypoint_spacing_m: spacing of waypoints along the reference path.
        collision_radius_m: a kept point nearer than this to the RMF's centre is a collision.
        features: the ``s_pc`` layout (the policy's).
        decision_hz: policy steps per second (the policy's).
        physics_hz: integration rate; a multiple of ``decision_hz``.
        time_limit_s: None: 3 s per metre of reference path, at least 30 s.
    """

    sor: SorParams | None = field(default_factory=SorParams)
    sync: str = "nearest-pose"
    waypoint_spacing_m: float = DEFAULT_WAYPOINT_SPACING_M
    collision_radius_m: float = COLLISION_RADIUS_M
    features: FeatureParams = field(default_factory=FeatureParams)
    decision_hz: int = 10
    physics_hz: int = 240
    time_limit_s: float | None = None

    def __post_init__(self) -> None:
        if self.sync not in SYNC_MODES:
            raise ConfigError(f"--sync must be one of {', '.join(SYNC_MODES)}, got {self.sync!r}")
        if not (self.waypoint_spacing_m > 0 and math.isfinite(self.waypoint_spacing_m)):
            raise ConfigError(
                f"--waypoint-spacing must be a finite number > 0 m, got {self.waypoint_spacing_m}"
            )
        if not self.collision_radius_m >= 0:
            raise ConfigError(f"collision radius must be ≥ 0 m, got {self.collision_radius_m}")
        if self.decision_hz <= 0 or self.physics_hz % self.decision_hz:
            raise ConfigError(
                f"physics rate {self.physics_hz} Hz must be a multiple of the decision rate "
                f"{self.decision_hz} Hz"
            )
        if self.time_limit_s is not None and not self.time_limit_s > 0:
            raise ConfigError(f"time limit must be > 0 s, got {self.time_limit_s}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class ReplayEnv:
    """The RMF's simulated dynamics against a recording's scans, with ``RmfEnv``'s interface
    (``reset``, ``step``, ``info`` keys, ``lidar_points_body``, ``features``, ``waypoints``) so
    that ``rmfcli.flight.fly_episode`` flies it.

    Observation (6 + N·K,) float32: [p_ref − p (3), −v (3), s_pc (N·K)] (SPEC §3).

    Args:
        recording: the scans and poses.
        waypoints_world: (W, 3) metres, {w}, visited in order.
        settings: see ``ReplaySettings``.
        masks: SOR masks (a fresh ``SorMasks`` without a disk cache when None).
    """

    def __init__(
        self,
        recording: Recording,
        waypoints_world: npt.ArrayLike,
        settings: ReplaySettings | None = None,
        masks: SorMasks | None = None,
    ) -> None:
        from rmfcli.rewards import oa_reward, with_stacks
        from rmfcli.sim.physics import PhysicsWorld
        from rmfcli.sim.stages import STAGES
        from rmfcli.sim.vehicle import AccelerationController, VehicleParams
        from rmfcli.sim.world import World

        self.recording = recording
        self.settings = settings or ReplaySettings()
        self.masks = masks or SorMasks(recording, self.settings.sor)
        self._waypoints = np.asarray(waypoints_world, dtype=np.float64).reshape(-1, 3)
        if len(self._waypoints) == 0:
            raise ConfigError("a replay needs at least one waypoint")
        self.start = recording.T_world_sensor[0, :3, 3].copy()
        self.reference_path = np.vstack([self.start[None], self._waypoints])
        length = float(np.linalg.norm(np.diff(self.reference_path, axis=0), axis=1).sum())
        limit = self.settings.time_limit_s or max(MIN_TIME_S, TIME_PER_M_S * length)
        self._max_steps = max(1, round(limit * self.settings.decision_hz))
        self.decision_dt_s = 1.0 / self.settings.decision_hz
        self._substeps = self.settings.physics_hz // self.settings.decision_hz
        self._reward = oa_reward
        self.reward_params = with_stacks(STAGES[4].reward, self.settings.features.stacks)
        self.vehicle = VehicleParams()
        self._physics = PhysicsWorld(self.vehicle, physics_hz=self.settings.physics_hz)
        # No obstacle bodies and no floor: the recorded points are the only obstacles.
        self._physics.set_world(World(name="replay", floor_size=None))
        self._controller = AccelerationController(self.vehicle)
        self._sync = "time" if recording.static else self.settings.sync
        rel = recording.stamps_ns - recording.stamps_ns[0]
        self._rel_s = rel.astype(np.float64) / 1e9
        self._sensor_pos = recording.sensor_positions
        # The current scan's kept points, sensor frame, float32: a scan is used for several
        # steps in a row and never again once the replay has moved on, so one is enough.
        self._kept: tuple[int, npt.NDArray[np.float32]] | None = None
        self._scan = 0
        self._steps = 0
        self._wp = 0
        self._state: Any = None
        self._body = np.zeros((0, 3), dtype=np.float32)
        self._s_pc = np.zeros(self.settings.features.size, dtype=np.float32)
        self._min_distance = math.inf
        self._features_ms = 0.0
        self.scans_used: set[int] = set()
        # Decisions taken on a scan with no (kept) point: the RMF saw nothing at all.
        self.blind_decisions = 0

    @property
    def steps(self) -> int:
        """Decisions flown since the last ``reset``."""
        return self._steps

    # -- RmfEnv's interface ------------------------------------------------------------------
    @property
    def waypoints(self) -> FloatArray:
        return self._waypoints.copy()

    @property
    def goal(self) -> FloatArray:
        return np.asarray(self._waypoints[self._wp])

    @property
    def features(self) -> npt.NDArray[np.float32]:
        return self._s_pc.copy()

    def lidar_points_body(self) -> npt.NDArray[np.float32]:
        """(M, 3) float32 the kept points of the current scan, metres, RMF body frame."""
        return self._body

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[npt.NDArray[np.float32], dict[str, Any]]:
        """Put the RMF at the recorded start position, yaw 0, at rest, on the first scan."""
        self._physics.reset_rmf(self.start, 0.0)
        self._controller.yaw_rad = 0.0
        self._scan = 0
        self._steps = 0
        self._wp = 0
        self.scans_used = set()
        self.blind_decisions = 0
        self._state = self._physics.state()
        self._sense()
        return self._observation(), self._info(False)

    def step(
        self, action: npt.NDArray[np.floating[Any]]
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        if not len(self._body):  # ``action`` was decided on the current, empty, scan
            self.blind_decisions += 1
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(3), -1.0, 1.0)
        self._physics.fly(self._controller, (float(a[0]), float(a[1]), float(a[2])), self._substeps)
        self._state = state = self._physics.state()
        self._steps += 1
        self._select_scan()
        self._sense()
        collision = self._min_distance < self.settings.collision_radius_m
        error = self.goal - state.position
        near = float(np.linalg.norm(error)) < WAYPOINT_RADIUS_M
        is_last = self._wp == len(self._waypoints) - 1
        reached = near and is_last and float(np.linalg.norm(state.velocity)) < GOAL_SPEED_MPS
        s_odom = odometry_features(self.goal, state.position, state.velocity)
        reward = self._reward(
            s_odom, self._s_pc, a, reached=reached, collision=collision, params=self.reward_params
        )
        if near and not is_last:
            self._wp += 1
        truncated = not reached and self._steps >= self._max_steps
        return (
            self._observation(),
            float(reward),
            reached,
            truncated,
            self._info(reached, collision),
        )

    def close(self) -> None:
        self._physics.close()

    # -- the scans ---------------------------------------------------------------------------
    def _select_scan(self) -> None:
        n = len(self.recording.clouds)
        if self._sync == "time":
            t = self._steps * self.decision_dt_s
            self._scan = max(self._scan, int(np.searchsorted(self._rel_s, t, side="right")) - 1)
            self._scan = min(self._scan, n - 1)
            return
        hi = min(n, self._scan + NEAREST_POSE_WINDOW)
        d = np.linalg.norm(self._sensor_pos[self._scan : hi] - self._state.position, axis=1)
        self._scan += int(np.argmin(d))

    def _kept_points(self, index: int) -> npt.NDArray[np.float32]:
        if self._kept is None or self._kept[0] != index:
            cloud = self.recording.clouds[index]
            pts = np.ascontiguousarray(cloud[self.masks(index)], dtype=np.float32)
            self._kept = (index, pts)
        return self._kept[1]

    def _sense(self) -> None:
        """Current scan → RMF body frame → ``s_pc`` and the nearest point."""
        i = self._scan
        self.scans_used.add(i)
        pts = self._kept_points(i)
        t0 = time.perf_counter()
        s = self._state
        R_wb = s.rotation_world_body
        T_ws = self.recording.T_world_sensor[i]
        # p_b = R_wbᵀ (R_ws p_s + t_ws − p_rmf): one 3 × 3 product per point.
        R = (R_wb.T @ T_ws[:3, :3]).astype(np.float32)
        t = (R_wb.T @ (T_ws[:3, 3] - s.position)).astype(np.float32)
        body = pts @ R.T
        body += t
        self._body = body
        self._s_pc = pointcloud_features(body, self.settings.features)
        self._features_ms = 1e3 * (time.perf_counter() - t0)
        if len(body):
            self._min_distance = float(np.sqrt(np.einsum("ij,ij->i", body, body).min()))
        else:
            self._min_distance = math.inf

    def _observation(self) -> npt.NDArray[np.float32]:
        s = self._state
        return np.concatenate(
            [odometry_features(self.goal, s.position, s.velocity), self._s_pc]
        ).astype(np.float32)

    def _info(self, reached: bool, collision: bool = False) -> dict[str, Any]:
        s = self._state
        return {
            "position": s.position.copy(),
            "velocity": s.velocity.copy(),
            "quaternion_xyzw": s.quaternion_xyzw.copy(),
            "goal": self.goal.copy(),
            "collision": bool(collision),
            "reached": bool(reached),
            "min_distance": self._min_distance,
            "waypoint_index": self._wp,
            "waypoints_reached": self._wp + (1 if reached else 0),
            "time_s": self._steps * self.decision_dt_s,
            "scan_index": self._scan,
            "features_ms": self._features_ms,
        }

    def log_frame(self, recorder: Any) -> None:
        """The current recorded cloud in {w} — kept and removed points — at the recorder's
        cloud rate (called by ``fly_episode`` after each step)."""
        every = int(getattr(recorder, "cloud_every", 0))
        if not every or (self._steps - 1) % every:
            return
        i = self._scan
        cloud = self.recording.clouds[i]
        T = self.recording.T_world_sensor[i]
        R, t = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
        mask = self.masks(i)
        recorder.log_cloud(
            self._steps * self.decision_dt_s, cloud[mask] @ R.T + t, cloud[~mask] @ R.T + t
        )


# -- one replay -----------------------------------------------------------------------------


def reference_and_waypoints(
    recording: Recording, spacing_m: float, waypoint_file: Path | None = None
) -> tuple[FloatArray, FloatArray, str]:
    """The reference path (P, 3), the waypoints (W, 3), both {w}, and where they came from."""
    start = recording.T_world_sensor[0, :3, 3]
    if waypoint_file is not None:
        local = read_waypoint_file(waypoint_file)
        T0 = recording.T_world_sensor[0]
        wps = local @ T0[:3, :3].T + T0[:3, 3]
        return np.vstack([start[None], wps]), wps, f"waypoint file {waypoint_file}"
    if recording.planner_path is not None:
        ref = np.vstack([start[None], recording.planner_path])
        return ref, waypoints_along(ref, spacing_m), f"planner path {recording.path_topic}"
    traj = recording.sensor_positions
    if float(np.linalg.norm(np.diff(traj, axis=0), axis=1).sum()) < 1e-6:
        raise ConfigError(
            f"{recording.source}: the sensor does not move and the bag has no path: give the "
            "waypoints with --waypoints FILE (one 'x y z' a line, sensor frame)"
        )
    return traj, waypoints_along(traj, spacing_m), "recorded trajectory"


def run_replay(
    recording: Recording,
    controller: Any,
    settings: ReplaySettings,
    *,
    waypoint_file: Path | None = None,
    recorder: Any = None,
    masks: SorMasks | None = None,
    controller_name: str = "",
) -> dict[str, Any]:
    """Fly one replay and return its report (the ``--json`` content).

    A controller that fails (raises, or a non-finite action) ends the replay there: outcome
    ``error``, its message under ``error`` and in ``warnings``. Scans with no valid point are
    counted (``empty_scans``, of them ``empty_scans_used``; ``blind_decisions``: decisions on
    a scan with no kept point), as are scans SOR left unfiltered by its small-cloud rule
    (``sor_skipped_scans``); ``warnings`` says so, and says when the RMF saw nothing at all.

    Returns:
        ``{"waypoints_total", "waypoints_reached", "success", "outcome", "error", "time_s",
        "path_length_m", "mean_path_deviation", "max_path_deviation", "min_clearance" (None
        when no point was seen), "collisions", "collision_times_s", "decision_ms", "wall_s",
        "speed_x_real_time", "empty_scans", "sor_skipped_scans", "warnings", ...}``;
        distances in metres.
    """
    from rmfcli.flight import fly_episode
    from rmfcli.viz.rerun_log import NullRecorder

    recorder = recorder or NullRecorder()
    reference, waypoints, ref_source = reference_and_waypoints(
        recording, settings.waypoint_spacing_m, waypoint_file
    )
    masks = masks or SorMasks(recording, settings.sor)
    env = ReplayEnv(recording, waypoints, settings, masks)
    try:
        recorder.log_waypoints(waypoints)
        recorder.log_reference_path(reference)
        if recording.trajectories:
            # The trajectory the replay flies on (estimated) beside the recording's own.
            recorder.log_trajectory("sensor_poses_used", recording.sensor_positions)
            for name, positions in recording.trajectories:
                recorder.log_trajectory(name, positions)
        t0 = time.perf_counter()
        result = fly_episode(env, controller, recorder=recorder, reference_path=reference)
        wall = time.perf_counter() - t0
        scans_used = sorted(env.scans_used)
        blind_decisions, steps = env.blind_decisions, env.steps
    finally:
        env.close()
    dt = 1.0 / settings.decision_hz
    empty = [i for i, c in enumerate(recording.clouds) if not len(c)]
    empty_used = len(set(empty).intersection(scans_used))
    warnings = [*recording.warnings, *scan_warnings(recording, settings.sor)]
    if result.error is not None:
        warnings.append(f"the replay ended early, at {result.time_s:.1f} s: {result.error}")
    if steps and blind_decisions == steps:
        warnings.append(
            "the RMF saw no recorded point on any step (every scan it used was empty after "
            "filtering): its outcome says nothing about obstacles"
        )
    clearance = result.min_clearance_m
    return {
        "source": recording.source,
        "note": recording.note,
        "controller": controller_name,
        "cloud_topic": recording.cloud_topic,
        "pose_source": recording.pose_source,
        "static_sensor": recording.static,
        "sync": "time" if recording.static else settings.sync,
        "reference": ref_source,
        "settings": settings.to_dict(),
        "scans": len(recording.clouds),
        "scans_used": len(scans_used),
        "empty_scans": len(empty),
        "empty_scans_used": empty_used,
        "blind_decisions": blind_decisions,
        "sor_skipped_scans": sor_skipped_scans(recording, settings.sor),
        "scans_filtered_now": masks.computed,
        "sor_s": round(masks.seconds, 3),
        "waypoints_total": result.waypoints_total,
        "waypoints_reached": result.waypoints_reached,
        "success": result.success,
        "outcome": result.outcome,
        "error": result.error,
        "time_s": round(result.time_s, 3),
        "recorded_s": round(recording.duration_s, 3),
        "path_length_m": round(result.path_length_m, 3),
        "mean_path_deviation": round(result.mean_path_deviation_m, 4),
        "max_path_deviation": round(result.max_path_deviation_m, 4),
        # None when no recorded point was ever seen (JSON has no infinity).
        "min_clearance": round(clearance, 4) if math.isfinite(clearance) else None,
        "collision_radius_m": settings.collision_radius_m,
        "collisions": len(result.collision_steps),
        "collision_times_s": [round(k * dt, 3) for k in result.collision_steps],
        "decision_ms": round(result.decision_ms, 4),
        "wall_s": round(wall, 3),
        "speed_x_real_time": round(result.time_s / wall, 2) if wall > 0 else None,
        "warnings": warnings,
        "waypoints": np.round(waypoints, 4).tolist(),
        "trajectory": np.round(result.trajectory, 3).tolist(),
    }
