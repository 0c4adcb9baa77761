"""Polylines: arc length, the point at an arc length, resampling at a spacing.

One implementation for everything that walks along a path: the world generator's waypoint
candidates (``sim/generate.py``), the synthetic mine's flight (``dataset/mine.py``) and the
replay's waypoints along a recorded path (``waypoints_along``). Pure numpy, no I/O.

A polyline is a (P, D) float64 array of vertices, metres, P ≥ 1 (D is 3 for every caller, but
nothing here depends on it). Repeated vertices are allowed — a recorded trajectory repeats its
position while it hovers — and are skipped: a point at an arc length lies on the first segment
of non-zero length that covers it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from rmfcli.errors import ConfigError

FloatArray = npt.NDArray[np.float64]

# Repeated vertices: segments no longer than this are skipped.
_MIN_SEGMENT_M = 1e-9


class Samples(NamedTuple):
    """Points along a polyline.

    Attributes:
        points: (Q, D) metres.
        s_m: (Q,) arc length of each point from the polyline's start, metres.
        tangent: (Q, D) unit direction of the segment each point lies on (zeros on a polyline
            of zero length).
    """

    points: FloatArray
    s_m: FloatArray
    tangent: FloatArray


def as_polyline(points: npt.ArrayLike) -> FloatArray:
    """(P, D) float64 vertices; a (D,) point is a polyline of one vertex.

    Raises:
        ValueError: no vertex, or not a 1-D or 2-D array.
    """
    line = np.asarray(points, dtype=np.float64)
    if line.ndim == 1:
        line = line[None, :]
    if line.ndim != 2 or len(line) == 0:
        raise ValueError(f"a polyline is a (P, D) array with P ≥ 1, got shape {line.shape}")
    return line


def cumulative_length_m(polyline: npt.ArrayLike) -> FloatArray:
    """(P,) arc length of each vertex from the start, metres (0 first, the length last)."""
    line = as_polyline(polyline)
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def length_m(polyline: npt.ArrayLike) -> float:
    """The polyline's arc length, metres."""
    line = as_polyline(polyline)
    return float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum())


class _Segments(NamedTuple):
    """The segments of non-zero length: starts (K, D), vectors (K, D), lengths (K,), the arc
    length at each start and the total, (K + 1,)."""

    starts: FloatArray
    vectors: FloatArray
    lengths: FloatArray
    cum_m: FloatArray


def _segments(line: FloatArray) -> _Segments:
    vectors = np.diff(line, axis=0)
    lengths = np.linalg.norm(vectors, axis=1)
    keep = lengths > _MIN_SEGMENT_M
    starts, vectors, lengths = line[:-1][keep], vectors[keep], lengths[keep]
    return _Segments(starts, vectors, lengths, np.concatenate([[0.0], np.cumsum(lengths)]))


def _at(line: FloatArray, segs: _Segments, s_m: FloatArray) -> Samples:
    """Points at arc lengths ``s_m`` (which the callers keep within [0, length])."""
    if not len(segs.lengths):  # a polyline of zero length: every point is its start
        zeros = np.zeros((len(s_m), line.shape[1]))
        return Samples(np.repeat(line[:1], len(s_m), axis=0), s_m, zeros)
    idx = np.clip(np.searchsorted(segs.cum_m, s_m, side="right") - 1, 0, len(segs.lengths) - 1)
    frac = (s_m - segs.cum_m[idx]) / segs.lengths[idx]
    points = segs.starts[idx] + frac[:, None] * segs.vectors[idx]
    return Samples(points, s_m, segs.vectors[idx] / segs.lengths[idx, None])


def points_at(polyline: npt.ArrayLike, s_m: npt.ArrayLike) -> Samples:
    """The points at arc lengths ``s_m`` (any shape, flattened to (Q,)), metres from the
    start; arc lengths outside [0, length] give the end they pass."""
    line = as_polyline(polyline)
    segs = _segments(line)
    s = np.clip(np.asarray(s_m, dtype=np.float64).ravel(), 0.0, segs.cum_m[-1])
    return _at(line, segs, s)


def resample(polyline: npt.ArrayLike, spacing_m: float) -> Samples:
    """Points every ``spacing_m`` of arc length from the start, and the end last.

    The end is added unless the last multiple of the spacing lies within a micrometre of it
    (so a polyline of a whole number of spacings ends on that multiple, not twice).

    Raises:
        ValueError: a spacing that is not a positive finite number.
    """
    if not (spacing_m > 0 and math.isfinite(spacing_m)):
        raise ValueError(f"the spacing must be a finite number > 0 m, got {spacing_m}")
    line = as_polyline(polyline)
    segs = _segments(line)
    total = float(segs.cum_m[-1])
    s = np.arange(0.0, total + 1e-9, spacing_m)
    if total - s[-1] > 1e-6:
        s = np.append(s, total)
    return _at(line, segs, s)


def waypoint_count(total_m: float, spacing_m: float) -> int:
    """How many points ``waypoints_along`` puts along a polyline ``total_m`` long."""
    # A last interval shorter than half the spacing is merged into the one before it.
    return 1 + max(0, math.floor((total_m - 0.5 * spacing_m) / spacing_m + 1e-9))


def waypoints_along(
    polyline: npt.ArrayLike,
    spacing_m: float,
    max_waypoints: int | None = None,
    name: str = "the waypoint spacing",
) -> FloatArray:
    """Points every ``spacing_m`` of arc length along ``polyline`` after its start, its end
    last; a last interval shorter than half the spacing is merged into the one before it.

    Args:
        polyline: (P, D) metres.
        spacing_m: metres between waypoints.
        max_waypoints: refuse a spacing that gives more waypoints than this.
        name: what the messages call the spacing (a command names its option).

    Returns:
        (W, D) metres, W ≥ 1 (a polyline of zero length gives its start).

    Raises:
        ConfigError: a spacing that is not a positive finite number, or one that would give
            more than ``max_waypoints`` waypoints along this polyline.
    """
    if not (spacing_m > 0 and math.isfinite(spacing_m)):
        raise ConfigError(f"{name} must be a finite number > 0 m, got {spacing_m}")
    line = as_polyline(polyline)
    segs = _segments(line)
    total = float(segs.cum_m[-1])
    count = waypoint_count(total, spacing_m)
    if max_waypoints is not None and count > max_waypoints:
        raise ConfigError(
            f"{name} {spacing_m:g} m gives {count:,} waypoints along this {total:,.0f} m "
            f"path, more than {max_waypoints:,}; choose a larger spacing"
        )
    q = np.append(spacing_m * np.arange(1, count), total)
    return _at(line, segs, q).points


__all__ = [
    "Samples",
    "as_polyline",
    "cumulative_length_m",
    "length_m",
    "points_at",
    "resample",
    "waypoint_count",
    "waypoints_along",
]
