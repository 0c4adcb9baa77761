"""All rerun calls of rmfcli live here (SPEC §9).

Entity paths form a scene graph in {w}:

* ``world/obstacles`` (static mesh), ``world/waypoints``, ``world/reference_path`` (static),
* ``world/rmf`` (the body pose, a ``Transform3D`` per step) with ``world/rmf/lidar`` (the scan,
  in {b}) and ``world/rmf/features`` (the N·K feature points, in {b}),
* ``world/cloud/kept`` and ``world/cloud/removed`` (recorded clouds, removed outliers in red),
* ``world/trajectory`` (the flown path, written when the recording closes),
* ``plots/...`` scalar series (actions, rewards, distances), sent as columns at the end.

One timeline, ``sim_time`` (seconds of simulated or recorded time), per recording. A
recording is written beside its path (``rmfcli.outputs.PendingOutput``) and renamed only when it
closes cleanly, so a failed or interrupted run never leaves a half-written ``.rrd``.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from rmfcli.features import FeatureParams

FloatArray = npt.NDArray[np.floating[Any]]

TIMELINE = "sim_time"
OBSTACLE_COLOR = (150, 150, 160)
REMOVED_COLOR = (230, 40, 40)
KEPT_COLOR = (80, 160, 255)
FEATURE_COLOR = (255, 200, 0)
WAYPOINT_COLOR = (40, 200, 80)
ESTIMATE_COLOR = (240, 160, 30)  # the trajectory a replay flies on when it was estimated
RECORDED_COLOR = (120, 120, 255)  # the recording's own trajectory beside it
# A full 28,800-point cloud costs ≈ 350 KB a frame in an .rrd; every 10th scan (1 Hz) keeps a
# minute of flight near 9 MB (os1-64) or 21 MB (puck-lite). ``cloud_every=1`` logs them all.
DEFAULT_CLOUD_EVERY = 10


class Recorder(Protocol):
    """What a flying command logs; ``NullRecorder`` and ``RerunRecorder`` implement it.

    ``cloud_every`` is the rate of full clouds: ``log_step`` logs the LiDAR scan itself at
    every n-th step (pass it as a callable so that it is built only then); whoever calls ``log_cloud`` asks ``cloud_every`` first (0: never), so
    no cloud is transformed into {w} for a recording that would drop it.
    """

    cloud_every: int

    def log_world_mesh(self, vertices: FloatArray, triangles: npt.NDArray[np.integer]) -> None: ...
    def log_waypoints(self, waypoints_world: FloatArray) -> None: ...
    def log_reference_path(self, path_world: FloatArray) -> None: ...
    def log_trajectory(self, name: str, positions_world: FloatArray) -> None: ...
    def log_step(
        self,
        time_s: float,
        position_world: FloatArray,
        quaternion_xyzw: FloatArray,
        *,
        lidar_points_body: FloatArray | Callable[[], FloatArray] | None = None,
        features_m: FloatArray | None = None,
        scalars: dict[str, float] | None = None,
    ) -> None: ...
    def log_cloud(
        self, time_s: float, kept_world: FloatArray, removed_world: FloatArray | None = None
    ) -> None: ...
    def close(self, ok: bool = True) -> Path | None: ...


class NullRecorder:
    """Logs nothing; used when no ``--record`` is given."""

    cloud_every = 0

    def log_world_mesh(self, vertices: FloatArray, triangles: npt.NDArray[np.integer]) -> None:
        pass

    def log_waypoints(self, waypoints_world: FloatArray) -> None:
        pass

    def log_reference_path(self, path_world: FloatArray) -> None:
        pass

    def log_trajectory(self, name: str, positions_world: FloatArray) -> None:
        pass

    def log_step(
        self, time_s: float, position_world: FloatArray, quaternion_xyzw: FloatArray, **_: Any
    ) -> None:
        pass

    def log_cloud(
        self, time_s: float, kept_world: FloatArray, removed_world: FloatArray | None = None
    ) -> None:
        pass

    def close(self, ok: bool = True) -> Path | None:
        return None


def feature_points_body(features_m: FloatArray, params: FeatureParams) -> npt.NDArray[np.float32]:
    """(N·K, 3) one point per ``s_pc`` bin at its distance along the bin's centre, {b} (Fig. 6.5)."""
    from rmfcli.features import bin_directions

    return (bin_directions(params) * np.asarray(features_m, dtype=np.float64)[:, None]).astype(
        np.float32
    )


class RerunRecorder:
    """Writes one ``.rrd`` file.

    Args:
        path: the ``.rrd`` to write.
        application: rerun application id.
        features: layout of the feature points.
        cloud_every: log the LiDAR scan of every n-th step (others are skipped); callers of
            ``log_cloud`` follow the same rate (``--cloud-every`` of the flying commands).
    """

    def __init__(
        self,
        path: str | Path,
        application: str = "rmfcli",
        features: FeatureParams | None = None,
        cloud_every: int = DEFAULT_CLOUD_EVERY,
    ) -> None:
        import rerun as rr

        self._rr = rr
        from rmfcli.outputs import PendingOutput

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._pending = PendingOutput(self.path)
        self._rec = rr.RecordingStream(application)
        self._rec.save(str(self._pending.tmp))
        self._features = features or FeatureParams()
        self.cloud_every = max(1, int(cloud_every))
        self._steps = 0
        self._clouds = 0
        self._trajectory: list[FloatArray] = []
        self._series_t: dict[str, list[float]] = defaultdict(list)
        self._series_v: dict[str, list[float]] = defaultdict(list)
        self._rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def log_world_mesh(self, vertices: FloatArray, triangles: npt.NDArray[np.integer]) -> None:
        rr = self._rr
        self._rec.log(
            "world/obstacles",
            rr.Mesh3D(
                vertex_positions=np.asarray(vertices, dtype=np.float32),
                triangle_indices=np.asarray(triangles, dtype=np.uint32),
                albedo_factor=OBSTACLE_COLOR,
            ),
            static=True,
        )

    def log_waypoints(self, waypoints_world: FloatArray) -> None:
        rr = self._rr
        wp = np.asarray(waypoints_world, dtype=np.float32).reshape(-1, 3)
        self._rec.log(
            "world/waypoints",
            rr.Points3D(
                wp, colors=WAYPOINT_COLOR, radii=0.12, labels=[str(i) for i in range(len(wp))]
            ),
            static=True,
        )

    def log_reference_path(self, path_world: FloatArray) -> None:
        rr = self._rr
        self._rec.log(
            "world/reference_path",
            rr.LineStrips3D(
                [np.asarray(path_world, dtype=np.float32)], colors=WAYPOINT_COLOR, radii=0.03
            ),
            static=True,
        )

    def log_trajectory(self, name: str, positions_world: FloatArray) -> None:
        """A sensor trajectory of the recording (recorded or estimated poses) as
        ``world/trajectories/NAME``; NaN positions (no pose) split the line."""
        rr = self._rr
        pts = np.asarray(positions_world, dtype=np.float32).reshape(-1, 3)
        ok = np.asarray(np.isfinite(pts).all(axis=1), dtype=bool)
        pieces, start = [], 0
        for i in range(len(pts) + 1):
            if i == len(pts) or not ok[i]:
                if i - start >= 2:
                    pieces.append(pts[start:i])
                start = i + 1
        color = ESTIMATE_COLOR if name == "sensor_poses_used" else RECORDED_COLOR
        self._rec.log(
            f"world/trajectories/{name}",
            rr.LineStrips3D(pieces, colors=color, radii=0.02),
            static=True,
        )

    def log_step(
        self,
        time_s: float,
        position_world: FloatArray,
        quaternion_xyzw: FloatArray,
        *,
        lidar_points_body: FloatArray | Callable[[], FloatArray] | None = None,
        features_m: FloatArray | None = None,
        scalars: dict[str, float] | None = None,
    ) -> None:
        rr, rec = self._rr, self._rec
        rec.set_time(TIMELINE, duration=float(time_s))
        position = np.asarray(position_world, dtype=np.float32)
        self._trajectory.append(position)
        rec.log(
            "world/rmf",
            rr.Transform3D(
                translation=position, quaternion=rr.Quaternion(xyzw=np.asarray(quaternion_xyzw))
            ),
        )
        if lidar_points_body is not None and self._steps % self.cloud_every == 0:
            # A callable is evaluated only here: most steps log no scan, and building one
            # costs more than the rest of the step's logging.
            points = lidar_points_body() if callable(lidar_points_body) else lidar_points_body
            rec.log(
                "world/rmf/lidar", rr.Points3D(np.asarray(points, dtype=np.float32), radii=0.02)
            )
        if features_m is not None:
            rec.log(
                "world/rmf/features",
                rr.Points3D(
                    feature_points_body(features_m, self._features),
                    colors=FEATURE_COLOR,
                    radii=0.08,
                ),
            )
        for name, value in (scalars or {}).items():
            self._series_t[name].append(float(time_s))
            self._series_v[name].append(float(value))
        self._steps += 1

    def log_cloud(
        self, time_s: float, kept_world: FloatArray, removed_world: FloatArray | None = None
    ) -> None:
        """A recorded cloud in {w}: kept points blue, removed outliers red (Fig. 6.3).

        Logged whenever called; the caller keeps to ``cloud_every``.
        """
        rr, rec = self._rr, self._rec
        rec.set_time(TIMELINE, duration=float(time_s))
        rec.log(
            "world/cloud/kept",
            rr.Points3D(np.asarray(kept_world, dtype=np.float32), colors=KEPT_COLOR, radii=0.02),
        )
        if removed_world is not None:
            rec.log(
                "world/cloud/removed",
                rr.Points3D(
                    np.asarray(removed_world, dtype=np.float32), colors=REMOVED_COLOR, radii=0.03
                ),
            )
        self._clouds += 1

    def close(self, ok: bool = True) -> Path | None:
        """Flush and rename to the final path when ``ok``; delete the partial file otherwise."""
        rr, rec = self._rr, self._rec
        if ok:
            if self._trajectory:
                rec.log(
                    "world/trajectory",
                    rr.LineStrips3D([np.stack(self._trajectory)], colors=(255, 120, 0), radii=0.04),
                    static=True,
                )
            for name, times in self._series_t.items():
                rec.send_columns(
                    f"plots/{name}",
                    indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(times))],
                    columns=rr.Scalars.columns(scalars=np.asarray(self._series_v[name])),
                )
        rec.flush()
        rec.disconnect()
        if ok:
            return self._pending.commit()
        self._pending.discard()
        return None


def make_recorder(path: str | Path | None, **kwargs: Any) -> Recorder:
    """A ``RerunRecorder`` writing ``path``, or a ``NullRecorder`` when ``path`` is None."""
    if path is None:
        return NullRecorder()
    return RerunRecorder(path, **kwargs)


def recorded_entity_paths(path: str | Path) -> set[str]:
    """The entity paths in an ``.rrd`` file, read back with rerun's own reader."""
    from rerun.chunk import RrdReader

    return {str(chunk.entity_path) for chunk in RrdReader(str(path)).stream()}
