"""Domain randomisation of a flight: what a real RMF meets that the nominal model leaves out.

Drawn once per episode (``Randomisation.draw``), applied by the environment:

* a force disturbance — a constant push plus a slowly wandering part (draughts in a mine,
  a thrust model that is a little off), newtons, {w};
* action latency — each new command takes effect only after a delay of up to one decision
  period (the thesis' pipeline ran the policy on an onboard computer between scans);
* a sensor mounting offset — the LiDAR's origin displaced and tilted from the body's, as
  mounting and calibration leave it.

LiDAR range noise, dropout and mist are the sensor's own (``rmfcli.sim.lidar.LidarNoise``).
All are off by default; the confined-space stage turns them on (docs/training.md).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from rmfcli.errors import ConfigError

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Randomisation:
    """Ranges of the per-episode randomisation; every field 0 turns it off.

    Attributes:
        force_max_n: largest magnitude of the constant disturbance force, newtons (the RMF
            weighs 5.2 N; 0.3 N tilts its hover by 3°).
        force_walk_n: standard deviation of the wandering part's change per decision, newtons.
        latency_max: largest command delay as a fraction of the decision period, [0, 1].
        mount_offset_max_m: largest displacement of the LiDAR origin on each axis, metres, {b}.
        mount_tilt_max_deg: largest roll / pitch of the LiDAR mount, degrees.
    """

    force_max_n: float = 0.0
    force_walk_n: float = 0.0
    latency_max: float = 0.0
    mount_offset_max_m: float = 0.0
    mount_tilt_max_deg: float = 0.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not math.isfinite(value) or value < 0:
                raise ConfigError(f"randomisation {name} must be a finite number ≥ 0, got {value}")
        if self.latency_max > 1.0:
            raise ConfigError(
                f"randomisation latency_max is a fraction of a decision period, ≤ 1, got "
                f"{self.latency_max}"
            )
        if self.force_max_n > 5.0 or self.force_walk_n > 1.0:
            raise ConfigError("randomisation forces above 5 N (the RMF's weight) fly nothing")
        if self.mount_offset_max_m > 0.2 or self.mount_tilt_max_deg > 20.0:
            raise ConfigError("a LiDAR mount off by more than 0.2 m or 20° is another robot")

    @property
    def enabled(self) -> bool:
        return any(v > 0 for v in asdict(self).values())

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def draw(self, rng: np.random.Generator, substeps: int) -> EpisodeDraw:
        """This episode's disturbance, delay and mounting."""
        direction = rng.normal(size=3)
        direction /= max(float(np.linalg.norm(direction)), 1e-12)
        force = direction * rng.uniform(0.0, self.force_max_n) if self.force_max_n else np.zeros(3)
        latency = round(rng.uniform(0.0, self.latency_max) * substeps)
        offset = rng.uniform(-self.mount_offset_max_m, self.mount_offset_max_m, 3)
        roll, pitch = np.radians(rng.uniform(-self.mount_tilt_max_deg, self.mount_tilt_max_deg, 2))
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        R_body_lidar = np.array([[cp, sp * sr, sp * cr], [0.0, cr, -sr], [-sp, cp * sr, cp * cr]])
        return EpisodeDraw(force, self.force_walk_n, latency, offset, R_body_lidar)


@dataclass
class EpisodeDraw:
    """One episode's randomisation (see ``Randomisation``).

    Attributes:
        force_world_n: (3,) the disturbance now, newtons, {w}; ``wander`` moves it.
        walk_n: σ of its change per decision, newtons.
        latency_substeps: physics steps the previous command is held into a new decision.
        lidar_offset_body_m: (3,) the LiDAR origin in {b}, metres.
        R_body_lidar: (3, 3) the LiDAR mount's rotation.
    """

    force_world_n: FloatArray
    walk_n: float
    latency_substeps: int
    lidar_offset_body_m: FloatArray
    R_body_lidar: FloatArray

    def wander(self, rng: np.random.Generator) -> None:
        if self.walk_n > 0:
            self.force_world_n = 0.98 * self.force_world_n + rng.normal(0.0, self.walk_n, 3)

    @property
    def force(self) -> tuple[float, float, float] | None:
        f = self.force_world_n
        return None if not f.any() else (float(f[0]), float(f[1]), float(f[2]))


NO_RANDOMISATION = EpisodeDraw(np.zeros(3), 0.0, 0, np.zeros(3), np.eye(3))
