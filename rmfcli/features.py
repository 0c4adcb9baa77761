"""Observation features of SPEC §3 (thesis §6.4, Eq. 6.4–6.7), pure numpy.

One implementation is shared by the simulator and by bag replay, so that a policy sees the same
numbers in both. Conventions (SPEC §3):

* ``s_pc``: N azimuth sectors × K elevation stacks, the smallest range ‖p‖ in each bin, the
  feature's max range where a bin is empty. Sector i holds azimuth φ ∈ [i·2π/N, (i+1)·2π/N),
  φ ∈ [0, 2π) counter-clockwise from +x of the body frame. Stacks are equal bands of the polar
  angle θ (from +z, growing downwards) over the elevation range: stack k holds
  θ ∈ [θ_min + k·w, θ_min + (k+1)·w), the last band closed, so stack 0 is the highest band.
  Points outside the elevation band are ignored. Ordering is sector-major.
* ``s_odom``: [p_ref − p, −v] in the world frame.
* ``s_te``: the distance from the RMF position to the line through the previous and the current
  waypoint (the length of the vector from P to its projection on that line).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from rmfcli import limits
from rmfcli.errors import ConfigError

FloatArray = npt.NDArray[np.floating[Any]]

# A point that lies on a bin edge (to within this fraction of a bin) belongs to the upper bin,
# as the half-open intervals above say; without it rounding in atan2 would decide.
_EDGE_TOLERANCE_BINS = 1e-5


@dataclass(frozen=True)
class FeatureParams:
    """Parameters of ``s_pc``; stored with every trained policy.

    Attributes:
        sectors: N, azimuth sectors in the xy-plane of the body frame.
        stacks: K, elevation bands per sector.
        elevation_min_deg: lower edge of the elevation band, degrees above the xy-plane.
        elevation_max_deg: upper edge of the elevation band, degrees.
        max_range_m: value of an empty bin; ranges beyond it are clipped to it, metres.
    """

    sectors: int = 8
    stacks: int = 3
    elevation_min_deg: float = -22.5
    elevation_max_deg: float = 22.5
    max_range_m: float = 20.0

    def __post_init__(self) -> None:
        # The options' limits (rmfcli.limits.FEATURES), for every way a layout enters.
        limits.check_fields("", self, limits.FEATURES)
        if not self.elevation_min_deg < self.elevation_max_deg:
            raise ConfigError(
                "elevation range must satisfy -90 ≤ min < max ≤ 90 degrees, got "
                f"{self.elevation_min_deg}…{self.elevation_max_deg}"
            )

    @property
    def size(self) -> int:
        """N·K, the length of ``s_pc``."""
        return self.sectors * self.stacks

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FeatureParams:
        return cls(**data)


def _bins(
    x: FloatArray, y: FloatArray, z: FloatArray, params: FeatureParams, invalid: int
) -> npt.NDArray[np.int32]:
    """Bin of each point from contiguous coordinate arrays; ``invalid`` for points outside the
    elevation band, at the origin, or not finite. Works in the arrays' own precision."""
    dtype = x.dtype.type
    rho = np.sqrt(x * x + y * y)
    # Stacks count down from the top edge in equal bands of elevation (= of polar angle).
    elevation = np.arctan2(z, rho)
    top = math.radians(params.elevation_max_deg)
    band_rad = math.radians(params.elevation_max_deg - params.elevation_min_deg) / params.stacks
    band = (dtype(top) - elevation) * dtype(1.0 / band_rad)
    band += dtype(_EDGE_TOLERANCE_BINS)
    # The band is closed at both ends: the bottom edge itself belongs to the last stack.
    valid = (
        (band >= 0) & (band <= params.stacks + 2 * _EDGE_TOLERANCE_BINS) & ((rho > 0) | (z != 0))
    )
    stack = np.minimum(np.floor(band, out=band), params.stacks - 1)
    phi = np.arctan2(y, x)
    phi[phi < 0] += dtype(2.0 * math.pi)
    phi *= dtype(params.sectors / (2.0 * math.pi))
    phi += dtype(_EDGE_TOLERANCE_BINS)
    sector = np.floor(phi, out=phi)
    sector[sector >= params.sectors] = 0
    bins = (sector * params.stacks + stack).astype(np.int32)
    bins[~valid] = invalid
    return bins


def bin_indices(points_body: FloatArray, params: FeatureParams) -> npt.NDArray[np.int32]:
    """The ``s_pc`` bin of each point, −1 for points outside the elevation band or at the origin.

    Args:
        points_body: (M, 3) points or ray directions, body frame (x forward, z up).
        params: the feature layout.

    Returns:
        (M,) int32, bin = sector·K + stack, or −1.
    """
    p = np.asarray(points_body)
    xyz = np.ascontiguousarray(p.T, dtype=np.float32 if p.dtype == np.float32 else np.float64)
    return _bins(xyz[0], xyz[1], xyz[2], params, invalid=-1)


def pointcloud_features(points_body: FloatArray, params: FeatureParams) -> npt.NDArray[np.float32]:
    """``s_pc`` (Eq. 6.4) from an arbitrary cloud.

    Args:
        points_body: (M, 3) points, metres, body frame. Rows with NaN are ignored.

    Returns:
        (N·K,) float32, metres, sector-major, each in (0, max_range_m].
    """
    pts = np.asarray(points_body)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (M, 3), got {pts.shape}")
    # (3, M) contiguous float32: row-wise work on an (M, 3) array is several times slower.
    x, y, z = np.ascontiguousarray(pts.T, dtype=np.float32)
    max_r2 = np.float32(params.max_range_m**2)
    # One extra bin collects every invalid point and is dropped at the end.
    out = np.full(params.size + 1, max_r2, dtype=np.float32)
    if len(x):
        r2 = x * x + y * y + z * z
        bad = ~np.isfinite(r2)
        if bad.any():
            # Non-finite points become the origin, which no bin holds.
            x, y, z = (np.where(bad, np.float32(0), c) for c in (x, y, z))
            r2[bad] = 0.0
        bins = _bins(x, y, z, params, invalid=params.size)
        np.minimum.at(out, bins, r2)
    return np.sqrt(np.minimum(out[: params.size], max_r2))


class RangeImageFeatures:
    """``s_pc`` for a LiDAR whose ray directions are fixed: the simulator's fast path.

    The bins of the rays are computed once; each scan is then a permutation and a
    ``np.minimum.reduceat`` over the ranges, with the same result as ``pointcloud_features``
    applied to the hit points.
    """

    def __init__(self, directions_body: FloatArray, params: FeatureParams) -> None:
        """Args:
        directions_body: (R, 3) unit ray directions, body frame.
        params: the feature layout.
        """
        self.params = params
        bins = bin_indices(directions_body, params).astype(np.intp)
        order = np.argsort(bins, kind="stable")
        sorted_bins = bins[order]
        first = np.searchsorted(sorted_bins, 0)
        self._order = order[first:]
        sorted_bins = sorted_bins[first:]
        self._present = np.unique(sorted_bins)
        self._starts = np.searchsorted(sorted_bins, self._present)

    def __call__(self, ranges_m: FloatArray) -> npt.NDArray[np.float32]:
        """Args:
            ranges_m: (R,) range per ray, metres, ``inf`` (or anything > max range) for a miss.

        Returns:
            (N·K,) float32, metres.
        """
        out = np.full(self.params.size, self.params.max_range_m, dtype=np.float32)
        if len(self._present):
            mins = np.minimum.reduceat(np.asarray(ranges_m)[self._order], self._starts)
            out[self._present] = np.minimum(mins, self.params.max_range_m)
        return out


# Where each part lies in the obstacle-avoidance observation [s_odom, s_pc] (SPEC §3): what a
# controller or a layer around one reads out of it.
OBS_GOAL_ERROR = slice(0, 3)  # p_ref − p, metres, {w}
OBS_NEG_VELOCITY = slice(3, 6)  # −v, m/s, {w}
OBS_FEATURES_START = 6  # s_pc (N·K) from here on


def odometry_features(
    goal_world: FloatArray, position_world: FloatArray, velocity_world: FloatArray
) -> npt.NDArray[np.float32]:
    """``s_odom`` (Eq. 6.5): [p_ref − p, −v], world frame, metres and m/s. Shape (6,)."""
    return np.concatenate(
        [np.asarray(goal_world) - np.asarray(position_world), -np.asarray(velocity_world)]
    ).astype(np.float32)


def tracking_error(
    position_world: FloatArray, previous_waypoint: FloatArray, waypoint: FloatArray
) -> float:
    """``s_te`` (Eq. 6.7): distance from P to the line W₁W₂, metres.

    It is the length of the vector from P to its projection on the line. When W₁ = W₂ the line
    degenerates to the point W₂.
    """
    p = np.asarray(position_world, dtype=np.float64)
    w1 = np.asarray(previous_waypoint, dtype=np.float64)
    w2 = np.asarray(waypoint, dtype=np.float64)
    u = w2 - w1
    uu = float(u @ u)
    foot = w2 if uu < 1e-12 else w1 + u * (float((p - w1) @ u) / uu)
    return float(np.linalg.norm(foot - p))


def bin_directions(params: FeatureParams) -> npt.NDArray[np.float64]:
    """(N·K, 3) unit vectors through the centre of each ``s_pc`` bin, {b}, sector-major."""
    az = (np.arange(params.sectors) + 0.5) * (2.0 * math.pi / params.sectors)
    width = (params.elevation_max_deg - params.elevation_min_deg) / params.stacks
    el = np.radians(params.elevation_max_deg - (np.arange(params.stacks) + 0.5) * width)
    azg, elg = np.meshgrid(az, el, indexing="ij")
    d = np.stack([np.cos(elg) * np.cos(azg), np.cos(elg) * np.sin(azg), np.sin(elg)], axis=-1)
    return d.reshape(-1, 3)


class BinGeometry:
    """Each bin's centre and edges in azimuth and elevation, radians, and its neighbours
    across each edge (−1 where there is none): (N·K, 3) angles [centre, lower edge, upper
    edge] and (N·K, 2) neighbours [across the lower, across the upper] per axis."""

    def __init__(self, features: FeatureParams) -> None:
        n_s, n_k = features.sectors, features.stacks
        step = 2.0 * np.pi / n_s
        width = np.radians(features.elevation_max_deg - features.elevation_min_deg) / n_k
        top = np.radians(features.elevation_max_deg)
        s, k = np.divmod(np.arange(n_s * n_k), n_k)  # sector-major, stack 0 the highest
        self.stack, self.stacks = k, n_k
        self.top_rad = float(top)
        self.bottom_rad = float(np.radians(features.elevation_min_deg))
        self.azimuth = np.stack([(s + 0.5) * step, s * step, (s + 1) * step], axis=1)
        el_upper = top - k * width
        self.elevation = np.stack([el_upper - 0.5 * width, el_upper - width, el_upper], axis=1)
        # With fewer than three sectors a sector's two neighbours are one and the same.
        ring = n_s >= 3
        self.az_neighbours = np.stack(
            [
                np.where(ring, ((s - 1) % n_s) * n_k + k, -1),
                np.where(ring, ((s + 1) % n_s) * n_k + k, -1),
            ],
            axis=1,
        )
        self.el_neighbours = np.stack(
            [np.where(k < n_k - 1, s * n_k + k + 1, -1), np.where(k > 0, s * n_k + k - 1, -1)],
            axis=1,
        )
        # An outer stack's bin, its inner neighbour, and the edges where each one's minimum
        # lies for a surface that comes nearer outwards: the band's edge, the shared edge.
        outer = (k == 0) | (k == n_k - 1) if n_k >= 2 else np.zeros(len(k), dtype=bool)
        self.outer = outer
        self.inner = np.where(k == 0, self.el_neighbours[:, 0], self.el_neighbours[:, 1])
        self.outer_edge = np.where(k == 0, self.elevation[:, 2], self.elevation[:, 1])
        self.shared_edge = np.where(k == 0, self.elevation[:, 1], self.elevation[:, 2])
