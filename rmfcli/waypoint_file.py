"""Waypoint files (SPEC §10): the waypoints of a replay or a map, written by hand.

One ``x y z`` or ``x,y,z`` a line, ``#`` starts a comment, blank lines are skipped;
coordinates are metres in the frame of the recording's first sensor pose.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import numpy.typing as npt

from rmfcli.errors import ConfigError

# The limits of a world file (docs/worlds.md) hold for these waypoints too: no more than this
# many, none farther than this from the first recorded pose (their frame's origin) — a
# waypoint 10⁹ m off would give the flight a time limit of centuries.
MAX_WAYPOINTS = 10_000
MAX_WAYPOINT_DISTANCE_M = 1_000.0

FloatArray = npt.NDArray[np.float64]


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
