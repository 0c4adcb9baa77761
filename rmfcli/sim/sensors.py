"""What the RMF senses: the one interface between its flight (``rmfcli.sim.env.RmfEnv``) and a
LiDAR, simulated or recorded.

The environment flies the RMF and owns the course rules; at every decision it hands the sensor
the LiDAR's pose and the time, and gets back a ``Reading``: ``s_pc`` and the nearest return
(the scan's points, which only a recorder looks at, are asked for separately). Two classes
implement it, for three sensors:

* ``SimulatedLidar`` (here): a LiDAR profile ray-cast in the world the physics flies — a
  training stage, an evaluation world, or a map built from a recording (``rmfcli.mapping``);
* ``rmfcli.replay.RecordedScans``: a recording's own scans, re-projected to where the RMF is.

A sensor that is not the physics' world (the recorded scans) also judges *would-be*
collisions: a recorded point nearer than the RMF's size. Those are counted and the flight goes
on, since nothing physical was hit; a contact in the physics ends an episode.
"""

from __future__ import annotations

import time
from typing import Any, NamedTuple, Protocol

import numpy as np
import numpy.typing as npt

from rmfcli.features import FeatureParams, RangeImageFeatures
from rmfcli.sim.lidar import Lidar, LidarNoise
from rmfcli.sim.world import World

FloatArray = npt.NDArray[np.float64]


class Reading(NamedTuple):
    """One scan as the RMF sees it.

    Attributes:
        s_pc: (N·K,) float32 the features, metres.
        min_distance_m: the nearest return, metres; ``inf`` when nothing returned.
        would_collide: a return nearer than the RMF's size from a sensor that is not the
            physics' world (always False for a simulated LiDAR: the physics judges contact).
        features_ms: milliseconds spent turning the scan into ``s_pc``.
        info: what else the sensor reports per step (a replay's ``scan_index``).
    """

    s_pc: npt.NDArray[np.float32]
    min_distance_m: float
    would_collide: bool = False
    features_ms: float = 0.0
    info: dict[str, Any] = {}  # noqa: RUF012  (never mutated: a NamedTuple default)


class Sensor(Protocol):
    """A LiDAR the environment flies with (see the module docstring)."""

    @property
    def features(self) -> FeatureParams:
        """The ``s_pc`` layout it produces."""
        ...

    def set_world(self, world: World) -> None:
        """The obstacles changed (a simulated sensor casts against them; others ignore it)."""
        ...

    def reset(self) -> None:
        """A new episode starts."""
        ...

    def sense(
        self,
        position_world: FloatArray,
        rotation_world_lidar: FloatArray,
        time_s: float,
        rng: np.random.Generator,
    ) -> Reading:
        """The scan taken from this pose ({w}, metres) at ``time_s`` since the reset."""
        ...

    def points_lidar(self) -> npt.NDArray[np.float32]:
        """(H, 3) float32 the latest scan's returns, metres, LiDAR frame (= {b} but for a
        randomised mounting)."""
        ...

    def close(self) -> None: ...


class SimulatedLidar:
    """A LiDAR profile ray-cast in the physics' world (``rmfcli.sim.lidar.Lidar``), with the
    simulator's fast ``s_pc`` over its fixed ray directions.

    Args:
        profile: a LiDAR profile name (``rmfcli.sim.lidar_profiles``).
        backend: ``open3d`` or ``pybullet``.
        noise: range noise, dropout and mist.
        features: the ``s_pc`` layout.
        threads: ray-casting threads; 1 where processes run side by side (training's
            environments), 0 (every core) for one flight alone (a replay in a map).
    """

    def __init__(
        self,
        profile: str,
        backend: str,
        noise: LidarNoise,
        features: FeatureParams,
        threads: int = 1,
    ) -> None:
        self.lidar = Lidar(profile, backend, noise, threads=threads)
        self._features = features
        self.range_features = RangeImageFeatures(self.lidar.directions_body, features)
        self.ranges = np.zeros(self.lidar.profile.rays, dtype=np.float32)

    @property
    def features(self) -> FeatureParams:
        return self._features

    def set_world(self, world: World) -> None:
        self.lidar.set_world(world)

    def reset(self) -> None:
        pass

    def sense(
        self,
        position_world: FloatArray,
        rotation_world_lidar: FloatArray,
        time_s: float,
        rng: np.random.Generator,
    ) -> Reading:
        self.ranges = self.lidar.scan(position_world, rotation_world_lidar, rng)
        t0 = time.perf_counter()
        s_pc = self.range_features(self.ranges)
        features_ms = 1e3 * (time.perf_counter() - t0)
        return Reading(
            s_pc=s_pc,
            min_distance_m=float(self.ranges.min()),  # misses are inf
            features_ms=features_ms,
        )

    def points_lidar(self) -> npt.NDArray[np.float32]:
        """(H, 3) float32 the latest scan's returns, metres, LiDAR frame."""
        return self.lidar.points_body(self.ranges)

    def close(self) -> None:
        self.lidar.close()
