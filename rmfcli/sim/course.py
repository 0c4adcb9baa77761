"""The rules of a flight through waypoints (SPEC §7), written once for every environment —
an evaluation world, a map built from a recording, a replay of recorded scans.

The RMF flies the waypoints in order; one counts as passed within ``WAYPOINT_RADIUS_M`` of it,
the last as reached only when the RMF is also nearly at rest there (``GOAL_SPEED_MPS``). A
flight may take ``TIME_PER_M_S`` seconds per metre of its route, at least ``MIN_TIME_S``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from rmfcli.polyline import length_m
from rmfcli.sim.world import GOAL_SPEED_MPS, WAYPOINT_RADIUS_M

TIME_PER_M_S = 3.0
MIN_TIME_S = 60.0

FloatArray = npt.NDArray[np.float64]


def route_length_m(start: npt.ArrayLike, waypoints: npt.ArrayLike) -> float:
    """Length of the polyline start → waypoints, metres."""
    return length_m(np.vstack([np.reshape(start, (1, 3)), np.reshape(waypoints, (-1, 3))]))


def time_limit_s(start: npt.ArrayLike, waypoints: npt.ArrayLike) -> float:
    """How long a flight from ``start`` through ``waypoints`` may take, seconds."""
    return max(MIN_TIME_S, TIME_PER_M_S * route_length_m(start, waypoints))


def near(goal: FloatArray, position: FloatArray) -> bool:
    """Within the waypoint radius of ``goal``: a waypoint is passed."""
    return float(np.linalg.norm(goal - position)) < WAYPOINT_RADIUS_M


def at_rest(velocity: FloatArray) -> bool:
    """Slow enough for the last waypoint to count as reached."""
    return float(np.linalg.norm(velocity)) < GOAL_SPEED_MPS
