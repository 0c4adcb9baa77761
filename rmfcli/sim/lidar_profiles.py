"""LiDAR profiles of SPEC §2 and their ray directions in the body frame."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from rmfcli.errors import ConfigError


@dataclass(frozen=True)
class LidarProfile:
    """A spinning LiDAR: ``beams`` elevation channels × ``azimuth_steps`` columns.

    Attributes:
        name: profile name.
        beams: vertical channels, evenly spaced over the vertical FOV, lowest first.
        elevation_min_deg / elevation_max_deg: vertical field of view, degrees.
        azimuth_steps: columns per revolution, evenly spaced from azimuth 0 counter-clockwise.
        min_range_m / max_range_m: returns outside this interval are dropped, metres.
        rate_hz: revolutions per second.
    """

    name: str
    beams: int
    elevation_min_deg: float
    elevation_max_deg: float
    azimuth_steps: int
    min_range_m: float
    max_range_m: float
    rate_hz: float

    @property
    def rays(self) -> int:
        return self.beams * self.azimuth_steps

    def elevations_rad(self) -> npt.NDArray[np.float64]:
        """(beams,) elevation of each channel, radians, lowest first."""
        return np.radians(np.linspace(self.elevation_min_deg, self.elevation_max_deg, self.beams))

    def azimuths_rad(self) -> npt.NDArray[np.float64]:
        """(azimuth_steps,) azimuth of each column, radians, in [0, 2π)."""
        return np.arange(self.azimuth_steps, dtype=np.float64) * (
            2.0 * math.pi / self.azimuth_steps
        )

    def directions_body(self) -> npt.NDArray[np.float64]:
        """(rays, 3) unit ray directions in the body frame, column-major (azimuth outer).

        Ray ``c·beams + b`` is channel b of column c.
        """
        el = self.elevations_rad()[None, :]
        az = self.azimuths_rad()[:, None]
        d = np.stack(
            [
                np.cos(el) * np.cos(az),
                np.cos(el) * np.sin(az),
                np.broadcast_to(np.sin(el), (len(az[:, 0]), self.beams)),
            ],
            axis=-1,
        )
        return np.asarray(d.reshape(-1, 3), dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


PROFILES: dict[str, LidarProfile] = {
    "os1-64": LidarProfile("os1-64", 64, -22.5, 22.5, 200, 0.3, 20.0, 10.0),
    "puck-lite": LidarProfile("puck-lite", 16, -15.0, 15.0, 1800, 0.3, 100.0, 10.0),
    # An Ouster OS0-class dome: ±45° sees a roof or a floor within a metre of the RMF that
    # os1-64's ±22.5° band meets only ~1.3 m out. 64 × 200 rays: os1-64's cost (docs/worlds.md).
    "os0-64": LidarProfile("os0-64", 64, -45.0, 45.0, 200, 0.3, 50.0, 10.0),
}


def get_profile(name: str) -> LidarProfile:
    """The profile called ``name``.

    Raises:
        ConfigError: naming the known profiles.
    """
    try:
        return PROFILES[name]
    except KeyError:
        raise ConfigError(
            f"unknown LiDAR profile {name!r}; known profiles: {', '.join(PROFILES)}"
        ) from None
