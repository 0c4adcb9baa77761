"""Replay against recorded LiDAR (SPEC §8, thesis §7.3, §7.6): a library call that returns a
report (``replay``); the command only parses options and prints.

The RMF flies its own simulated dynamics in the one environment (``rmfcli.sim.env.RmfEnv``),
with one of two sensors (``ReplaySettings.sensor``):

* ``scans``: the recorded flight's own scans (``RecordedScans``), no obstacle bodies at all;
* ``map``: any simulated LiDAR profile in a mesh map built from the recording's scans
  (``rmfcli.mapping``), faithful away from the recorded path too; the map's collision mesh
  is the physics' world.

With the recorded scans, at each policy step:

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
``COLLISION_RADIUS_M`` of the RMF's centre; the replay counts those steps and flies on. In a
map a contact is a collision, as in any simulated world, and ends the flight.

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

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from rmfcli.errors import ConfigError
from rmfcli.features import FeatureParams, pointcloud_features
from rmfcli.filtering import SorParams
from rmfcli.polyline import length_m
from rmfcli.polyline import waypoints_along as _waypoints_along
from rmfcli.recording import Recording, load_recording, recorded_elevation_max_deg
from rmfcli.sim.env import EnvConfig, RmfEnv
from rmfcli.sim.sensors import Reading, SimulatedLidar
from rmfcli.sim.world import World
from rmfcli.sor_cache import (
    SorMasks,
    scan_warnings,
    sor_cache_file,
    sor_skipped_scans,
)
from rmfcli.waypoint_file import MAX_WAYPOINTS, read_waypoint_file

FloatArray = npt.NDArray[np.float64]

SYNC_MODES = ("nearest-pose", "time")
SENSORS = ("scans", "map")
DEFAULT_WAYPOINT_SPACING_M = 3.0
# The RMF's collision box is 0.30 × 0.30 × 0.10 m around its centre (SPEC §1); a point nearer
# than the box's circumscribed sphere, √(0.15² + 0.15² + 0.05²) = 0.218 m, could touch it at
# some attitude. The replay counts a step as a collision when any kept point is that near.
COLLISION_RADIUS_M = 0.22
# Nearest-pose sync looks this many scans ahead (3 s at 10 Hz): far enough to catch up with
# a recording that flew faster than the RMF, near enough that a route passing the same place
# twice does not jump ahead.
NEAREST_POSE_WINDOW = 30


def waypoints_along(polyline: npt.ArrayLike, spacing_m: float) -> FloatArray:
    """Points every ``spacing_m`` of arc length along ``polyline`` after its start, its end
    last (``rmfcli.polyline.waypoints_along``), at most ``MAX_WAYPOINTS``.

    Raises:
        ConfigError: a spacing that is not a positive finite number, or one that would give
            more than ``MAX_WAYPOINTS`` waypoints along this polyline.
    """
    return _waypoints_along(
        polyline, spacing_m, max_waypoints=MAX_WAYPOINTS, name="--waypoint-spacing"
    )


# -- the replay's settings -------------------------------------------------------------------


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
        time_limit_s: None: 3 s per metre of reference path, at least 60 s
            (``rmfcli.sim.course``).
        sensor: ``scans`` (the recorded scans) or ``map`` (a simulated LiDAR in a map built
            from them).
        lidar_profile: the simulated LiDAR of ``map`` mode (the policy's, by default).
        map_voxel_m: the map's voxel size, metres (of the fidelity only, with ``map_file``).
        map_file: fly this map — ``rmfcli map``'s world file or a PLY/OBJ/STL mesh, in the
            recording's world frame — instead of building one (``map`` mode only).
    """

    sor: SorParams | None = field(default_factory=SorParams)
    sync: str = "nearest-pose"
    waypoint_spacing_m: float = DEFAULT_WAYPOINT_SPACING_M
    collision_radius_m: float = COLLISION_RADIUS_M
    features: FeatureParams = field(default_factory=FeatureParams)
    decision_hz: int = 10
    physics_hz: int = 240
    time_limit_s: float | None = None
    sensor: str = "scans"
    lidar_profile: str = "os1-64"
    map_voxel_m: float = 0.1
    map_file: str | None = None

    def __post_init__(self) -> None:
        if self.sensor not in SENSORS:
            raise ConfigError(f"--sensor must be one of {', '.join(SENSORS)}, got {self.sensor!r}")
        from rmfcli.mapping import check_voxel_size

        check_voxel_size(self.map_voxel_m)
        if self.map_file is not None and self.sensor != "map":
            raise ConfigError("--map is a map to fly: it needs --sensor map (or no --sensor)")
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


# -- the recorded scans as a sensor ------------------------------------------------------------


class RecordedScans:
    """A recording's scans as the RMF's LiDAR (``rmfcli.sim.sensors.Sensor``): the scan chosen
    by ``settings.sync``, SOR-filtered, brought through its recorded pose into the RMF's frame.

    Args:
        recording: the scans and poses.
        settings: sync, SOR, collision radius and ``s_pc`` layout.
        masks: SOR masks (a fresh ``SorMasks`` without a disk cache when None).
    """

    def __init__(
        self, recording: Recording, settings: ReplaySettings, masks: SorMasks | None = None
    ) -> None:
        self.recording = recording
        self.settings = settings
        self.masks = masks or SorMasks(recording, settings.sor)
        self._sync = "time" if recording.static else settings.sync
        rel = recording.stamps_ns - recording.stamps_ns[0]
        self._rel_s = rel.astype(np.float64) / 1e9
        self._sensor_pos = recording.sensor_positions
        # The current scan's kept points, sensor frame, float32: a scan is used for several
        # steps in a row and never again once the replay has moved on, so one is enough.
        self._kept: tuple[int, npt.NDArray[np.float32]] | None = None
        self._scan = 0
        self._first = True
        self._points = np.zeros((0, 3), dtype=np.float32)
        self.scans_used: set[int] = set()
        # Per reading since the reset: did the RMF see no (kept) point at all?
        self.blind: list[bool] = []

    @property
    def features(self) -> FeatureParams:
        return self.settings.features

    @property
    def scan_index(self) -> int:
        """The scan of the latest reading."""
        return self._scan

    def set_world(self, world: World) -> None:
        pass  # the recorded points are the obstacles

    def reset(self) -> None:
        self._scan = 0
        self._first = True
        self.scans_used = set()
        self.blind = []

    def sense(
        self,
        position_world: FloatArray,
        rotation_world_lidar: FloatArray,
        time_s: float,
        rng: np.random.Generator,
    ) -> Reading:
        if not self._first:
            self._select_scan(position_world, time_s)
        self._first = False
        i = self._scan
        self.scans_used.add(i)
        pts = self._kept_points(i)
        t0 = time.perf_counter()
        R_wl = rotation_world_lidar
        T_ws = self.recording.T_world_sensor[i]
        # p_l = R_wlᵀ (R_ws p_s + t_ws − p_lidar): one 3 × 3 product per point.
        R = (R_wl.T @ T_ws[:3, :3]).astype(np.float32)
        t = (R_wl.T @ (T_ws[:3, 3] - position_world)).astype(np.float32)
        points = pts @ R.T
        points += t
        self._points = points
        s_pc = pointcloud_features(points, self.settings.features)
        features_ms = 1e3 * (time.perf_counter() - t0)
        if len(points):
            nearest = float(np.sqrt(np.einsum("ij,ij->i", points, points).min()))
        else:
            nearest = math.inf
        self.blind.append(not len(points))
        return Reading(
            s_pc=s_pc,
            min_distance_m=nearest,
            would_collide=nearest < self.settings.collision_radius_m,
            features_ms=features_ms,
            info={"scan_index": i},
        )

    def points_lidar(self) -> npt.NDArray[np.float32]:
        """(M, 3) float32 the kept points of the current scan, metres, LiDAR frame."""
        return self._points

    def close(self) -> None:
        pass  # the recording belongs to whoever loaded it

    def _select_scan(self, position_world: FloatArray, time_s: float) -> None:
        n = len(self.recording.clouds)
        if self._sync == "time":
            now = int(np.searchsorted(self._rel_s, time_s, side="right")) - 1
            self._scan = min(max(self._scan, now), n - 1)
            return
        hi = min(n, self._scan + NEAREST_POSE_WINDOW)
        d = np.linalg.norm(self._sensor_pos[self._scan : hi] - position_world, axis=1)
        self._scan += int(np.argmin(d))

    def _kept_points(self, index: int) -> npt.NDArray[np.float32]:
        if self._kept is None or self._kept[0] != index:
            cloud = self.recording.clouds[index]
            pts = np.ascontiguousarray(cloud[self.masks(index)], dtype=np.float32)
            self._kept = (index, pts)
        return self._kept[1]


class ReplayEnv(RmfEnv):
    """The one environment (``RmfEnv``: physics, course rules, rewards, ``info``) flying a
    recording's waypoints with its recorded scans as the LiDAR and no obstacle bodies: the RMF
    starts at the first recorded sensor position, yaw 0, at rest.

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
        settings = settings or ReplaySettings()
        self.recorded = RecordedScans(recording, settings, masks)
        super().__init__(
            replay_config(settings),
            sensor=self.recorded,
            world=replay_world(recording, waypoints_world),
        )

    @property
    def steps(self) -> int:
        """Decisions flown since the last ``reset``."""
        return self._elapsed_steps

    @property
    def scans_used(self) -> set[int]:
        return self.recorded.scans_used

    @property
    def blind_decisions(self) -> int:
        """Decisions taken on a scan with no (kept) point: the RMF saw nothing at all."""
        return sum(self.recorded.blind[: self.steps])


def replay_config(settings: ReplaySettings) -> EnvConfig:
    """The environment a replay flies: the policy's ``s_pc`` and rates, one scan a decision."""
    return EnvConfig(
        features=settings.features,
        lidar_profile=settings.lidar_profile,
        physics_hz=settings.physics_hz,
        lidar_hz=settings.decision_hz,
        decision_hz=settings.decision_hz,
        time_limit_s=settings.time_limit_s,
    )


def replay_world(
    recording: Recording, waypoints_world: npt.ArrayLike, obstacles: tuple[Any, ...] = ()
) -> World:
    """The course of a replay: from the first recorded sensor position through the waypoints,
    no floor (the recorded points, or the map's mesh, hold the ground)."""
    wps = np.asarray(waypoints_world, dtype=np.float64).reshape(-1, 3)
    if len(wps) == 0:
        raise ConfigError("a replay needs at least one waypoint")
    start = recording.T_world_sensor[0, :3, 3]
    return World(
        name=f"replay of {Path(recording.source).name}",
        obstacles=obstacles,
        floor_size=None,
        spawn=(float(start[0]), float(start[1]), float(start[2])),
        waypoints=tuple((float(x), float(y), float(z)) for x, y, z in wps),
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
    if length_m(traj) < 1e-6:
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
    In ``map`` mode the report also holds ``map`` (voxels, triangles, seconds) and its
    ``fidelity`` (``rmfcli.mapping.map_fidelity``).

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
    extra: dict[str, Any] = {}
    env: RmfEnv
    if settings.sensor == "map":
        env, extra = _map_env(recording, masks, waypoints, settings)
    else:
        env = ReplayEnv(recording, waypoints, settings, masks)
    try:
        recorder.log_waypoints(waypoints)
        recorder.log_reference_path(reference)
        if recording.trajectories:
            # The trajectory the replay flies on (estimated) beside the recording's own.
            recorder.log_trajectory("sensor_poses_used", recording.sensor_positions)
            for name, positions in recording.trajectories:
                recorder.log_trajectory(name, positions)
        on_step = _cloud_logger(env, recorder) if isinstance(env, ReplayEnv) else None
        t0 = time.perf_counter()
        result = fly_episode(
            env, controller, recorder=recorder, reference_path=reference, on_step=on_step
        )
        wall = time.perf_counter() - t0
        if isinstance(env, ReplayEnv):
            scans_used = sorted(env.scans_used)
            blind_decisions, steps = env.blind_decisions, env.steps
        else:
            scans_used, blind_decisions, steps = [], 0, 0
    finally:
        env.close()
    dt = 1.0 / settings.decision_hz
    counts = recording.point_counts
    empty = np.flatnonzero(counts == 0)
    empty_used = len(set(empty.tolist()).intersection(scans_used))
    warnings = [*replay_warnings(recording), *scan_warnings(recording, settings.sor)]
    warnings += extra.pop("warnings", [])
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
        "sensor": settings.sensor,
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
        **extra,
        "warnings": warnings,
        "waypoints": np.round(waypoints, 4).tolist(),
        "trajectory": np.round(result.trajectory, 3).tolist(),
    }


def replay_warnings(recording: Recording) -> list[str]:
    """The recording's warnings as a replay words them."""
    if not recording.static:
        return list(recording.warnings)
    static = (
        f"{recording.source}: no sensor poses ({recording.pose_source}); replaying a static "
        "sensor at the identity, scans in time order"
    )
    return [static, *recording.warnings]


def _cloud_logger(env: ReplayEnv, recorder: Any) -> Callable[[int], None] | None:
    """After every ``recorder.cloud_every``-th step: the current recorded cloud in {w}, kept
    and removed points (the recorder logs the RMF's own view at each step)."""
    every = int(recorder.cloud_every)
    if not every:
        return None
    recording, masks = env.recorded.recording, env.recorded.masks

    def log(steps: int) -> None:
        if (steps - 1) % every:
            return
        i = env.recorded.scan_index
        cloud = recording.clouds[i]
        T = recording.T_world_sensor[i]
        R, t = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
        mask = masks(i)
        recorder.log_cloud(steps * env.decision_dt_s, cloud[mask] @ R.T + t, cloud[~mask] @ R.T + t)

    return log


def _map_env(
    recording: Recording, masks: SorMasks, waypoints: FloatArray, settings: ReplaySettings
) -> tuple[RmfEnv, dict[str, Any]]:
    """The environment of ``map`` mode: the settings' LiDAR profile in a mesh map of the
    recording — built from its scans, or ``settings.map_file`` (``rmfcli map``'s world file or
    a mesh file) — physics and ray casting against the same mesh; and what the report says of
    the map."""
    from rmfcli import mapping
    from rmfcli.sim.world import MeshSolid

    t0 = time.perf_counter()
    warnings: list[str] = []
    if settings.map_file is not None:
        vertices, triangles = mapping.load_map(settings.map_file)
        about: dict[str, Any] = {"file": settings.map_file, "voxel_m": settings.map_voxel_m}
        voxel_m = settings.map_voxel_m
    else:
        masks.fill()  # every scan is mapped: filtered on every core first, where there is a cache
        vmap = mapping.build_map(recording, masks, settings.map_voxel_m)
        start = recording.T_world_sensor[0, :3, 3]
        mesh = vmap.mesh(clear_of=np.vstack([start[None], waypoints]))
        vertices, triangles, voxel_m = mesh.vertices, mesh.triangles, mesh.voxel_m
        about = {
            "voxel_m": settings.map_voxel_m,
            "mesh_voxel_m": mesh.voxel_m,
            "voxels": vmap.voxels,
        }
        # The map's own (a static sensor maps one place, points dropped), not the recording's.
        warnings = [w for w in vmap.warnings if w not in recording.warnings]
        warnings += mapping.mesh_warnings(vmap, mesh)
    build_s = time.perf_counter() - t0
    # Against the voxels meshed: coarser than asked where the map would have had too many.
    fidelity = mapping.map_fidelity(recording, masks, vertices, triangles, voxel_m)
    solid = MeshSolid(vertices, triangles, name=f"map of {Path(recording.source).name}")
    world = replay_world(recording, waypoints, obstacles=(solid,))
    config = replay_config(settings)
    # One flight alone on the machine: its ray casting may use every core.
    lidar = SimulatedLidar(
        config.lidar_profile, config.lidar_backend, config.lidar_noise, config.features, threads=0
    )
    env = RmfEnv(config, sensor=lidar, world=world)
    about |= {
        "triangles": len(triangles),
        "lidar_profile": settings.lidar_profile,
        "build_s": round(build_s, 3),
    }
    return env, {"map": about, "fidelity": fidelity, "warnings": warnings}


def replay(
    bag: Path,
    controller: Any,
    settings: ReplaySettings,
    *,
    controller_name: str = "",
    topics: tuple[str | None, str | None, str | None] = (None, None, None),
    poses_mode: str = "recorded",
    source_options: Any = None,
    waypoint_file: Path | None = None,
    record_path: Path | None = None,
    json_path: Path | None = None,
    cloud_every: int | None = None,
    use_cache: bool = True,
    warn: Callable[[str], None] | None = None,
    choose_controller: Callable[[float | None], tuple[Any, str, dict[str, Any]]] | None = None,
) -> dict[str, Any]:
    """Load a recording, fly it, write the rerun recording and the JSON report; return the
    report (``run_replay``).

    ``choose_controller(sensor_elevation_max_deg)``, where given, makes the controller once
    the recording is read — (controller, name, provenance) — from the recorded sensor's
    vertical field (``recorded_elevation_max_deg``; None in ``map`` mode, whose simulated
    LiDAR is the policy's own): a policy bundle's variant is chosen by it. The report then
    carries that provenance and the field measured.

    ``topics`` are the cloud, pose and path topic overrides. ``warn`` hears each warning as
    soon as it is known: the recording's before the flight, the replay's after it. Outputs
    are written whole or not at all; the SOR masks computed go into the cache unless
    ``use_cache`` is False.

    Raises:
        BagError, ConfigError: an unreadable recording, a bad topic or setting.
    """
    from rmfcli.outputs import finite, write_json
    from rmfcli.viz.rerun_log import make_recorder

    warn = warn or (lambda _message: None)
    recording = load_recording(
        bag,
        cloud_topic=topics[0],
        pose_topic=topics[1],
        path_topic=topics[2],
        poses_mode=poses_mode,
        options=source_options,
    )
    try:
        before = replay_warnings(recording)
        provenance: dict[str, Any] | None = None
        elevation: float | None = None
        if choose_controller is not None:
            if settings.sensor == "scans":
                elevation = recorded_elevation_max_deg(recording)
            controller, controller_name, provenance = choose_controller(elevation)
        for warning in before:
            warn(warning)
        masks = SorMasks.of(recording, settings.sor, cached=use_cache)
        kwargs: dict[str, Any] = {"cloud_every": cloud_every} if cloud_every else {}
        recorder = make_recorder(
            record_path, application="rmfcli-replay", features=settings.features, **kwargs
        )
        ok = False
        try:
            report = run_replay(
                recording,
                controller,
                settings,
                waypoint_file=waypoint_file,
                recorder=recorder,
                masks=masks,
                controller_name=controller_name,
            )
            ok = True
        finally:
            recorder.close(ok=ok)
        masks.save()
    finally:
        recording.close()
    if provenance is not None:
        report["sensor_elevation_max_deg"] = elevation
        report["provenance"] = provenance
    if json_path is not None:
        write_json(json_path, finite(report))
    for warning in report["warnings"][len(before) :]:
        warn(warning)
    return report


__all__ = [
    "COLLISION_RADIUS_M",
    "NEAREST_POSE_WINDOW",
    "SENSORS",
    "SYNC_MODES",
    "RecordedScans",
    "Recording",
    "ReplayEnv",
    "ReplaySettings",
    "SorMasks",
    "load_recording",
    "read_waypoint_file",
    "reference_and_waypoints",
    "replay",
    "run_replay",
    "sor_cache_file",
    "waypoints_along",
]
