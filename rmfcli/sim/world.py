"""World geometry: obstacle primitives, the thesis' named shapes, and the ``World`` record.

Units are metres, frame {w}, z up. A world is immutable; re-shuffling builds a new one, and
every consumer (PyBullet bodies, the ray-casting scene, plots) is built from the same record,
so the physics and the LiDAR never see different obstacles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Box:
    """A solid box. ``center`` is its centroid; ``yaw_deg`` rotates it about z."""

    center: Vec3
    size: Vec3
    yaw_deg: float = 0.0


@dataclass(frozen=True)
class Cylinder:
    """A solid cylinder; ``center`` is its centroid, ``height`` its length along ``axis``.

    ``axis`` is a unit vector in {w}; the default (0, 0, 1) is the vertical cylinder of the
    thesis' worlds, any other direction a pipe, a cable or a prop lying at an angle.
    """

    center: Vec3
    radius: float
    height: float
    axis: Vec3 = (0.0, 0.0, 1.0)

    @property
    def vertical(self) -> bool:
        return self.axis == (0.0, 0.0, 1.0)


@dataclass(frozen=True)
class Pyramid:
    """A square pyramid standing on its base; ``center`` is the centre of the base face."""

    center: Vec3
    base: float
    height: float
    yaw_deg: float = 0.0


@dataclass(frozen=True, eq=False)
class MeshSolid:
    """A static triangle mesh: rock walls of a tunnel, a scanned room, a prop from a CAD file.

    Its faces wind counter-clockwise seen from free space (normals point into the air), so a
    closed mesh bounds a solid and the inner surface of a tunnel bounds the rock around it;
    the sign of a clearance distance comes from that winding (``clearance.mesh_distance``).

    Attributes:
        vertices: (V, 3) float64, metres, {w} (the world file's pose already applied).
        triangles: (T, 3) int32 vertex indices.
        name: where it came from, for messages (a file name or ``meshes[i]``).

    Two meshes are equal when their vertices and triangles are; the hash is the content's.
    """

    vertices: npt.NDArray[np.float64]
    triangles: npt.NDArray[np.int32]
    name: str = "mesh"

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        t = np.ascontiguousarray(self.triangles, dtype=np.int32).reshape(-1, 3)
        v.flags.writeable = False
        t.flags.writeable = False
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "triangles", t)
        object.__setattr__(self, "_key", hash((v.tobytes(), t.tobytes())))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MeshSolid):
            return NotImplemented
        return (
            self._key == other._key  # type: ignore[attr-defined]
            and np.array_equal(self.vertices, other.vertices)
            and np.array_equal(self.triangles, other.triangles)
        )

    def __hash__(self) -> int:
        return int(self._key)  # type: ignore[attr-defined]

    @property
    def center(self) -> Vec3:
        """Centre of its bounding box, metres, {w}."""
        c = 0.5 * (self.vertices.min(axis=0) + self.vertices.max(axis=0))
        return (float(c[0]), float(c[1]), float(c[2]))


# A runtime alias (isinstance-free unions need 3.10 syntax at run time, which we have).
Obstacle = Box | Cylinder | Pyramid | MeshSolid

# The thesis' named shapes (Fig. 6.8), defined once here. Heights are chosen for flight at
# z ≈ 0.5–6 m: a pillar is taller than any flight height, a t-block low enough to fly over,
# a u-block an arch to fly under, a pyramid a square pyramid on the floor.
PILLAR_SIDE_M = 1.0
PILLAR_HEIGHT_M = 10.0
T_BLOCK_LENGTH_M = 3.0
T_BLOCK_WIDTH_M = 0.8
T_BLOCK_HEIGHT_M = 1.5
U_BLOCK_SPAN_M = 3.0  # clear width between the legs
U_BLOCK_LEG_M = 0.8  # side of each square leg
U_BLOCK_CLEARANCE_M = 3.0  # height of the opening
U_BLOCK_BEAM_M = 0.8  # thickness of the top beam
PYRAMID_BASE_M = 3.0
PYRAMID_HEIGHT_M = 2.5
# Obstacles standing on the floor start this far below z = 0: rays cast at the joint between
# floor and wall slip through a few of PyBullet's contacts otherwise (MEASURED.md).
FLOOR_SINK_M = 0.1

SHAPE_TYPES = ("pillar", "t-block", "u-block", "pyramid")


def _rotate_xy(dx: float, dy: float, yaw_rad: float) -> tuple[float, float]:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * dx - s * dy, s * dx + c * dy


def named_shape(kind: str, x: float, y: float, yaw_deg: float = 0.0) -> tuple[Obstacle, ...]:
    """The primitives of one of the thesis' named shapes standing on the floor at (x, y).

    Raises:
        ValueError: for an unknown ``kind`` (the known ones are ``SHAPE_TYPES``).
    """
    yaw = math.radians(yaw_deg)

    def box(dx: float, dy: float, sx: float, sy: float, z0: float, z1: float) -> Box:
        ox, oy = _rotate_xy(dx, dy, yaw)
        return Box((x + ox, y + oy, 0.5 * (z0 + z1)), (sx, sy, z1 - z0), yaw_deg)

    if kind == "pillar":
        return (box(0, 0, PILLAR_SIDE_M, PILLAR_SIDE_M, -FLOOR_SINK_M, PILLAR_HEIGHT_M),)
    if kind == "t-block":
        bar = box(
            0,
            0.5 * (T_BLOCK_LENGTH_M - T_BLOCK_WIDTH_M),
            T_BLOCK_LENGTH_M,
            T_BLOCK_WIDTH_M,
            -FLOOR_SINK_M,
            T_BLOCK_HEIGHT_M,
        )
        stem = box(
            0,
            -0.5 * T_BLOCK_WIDTH_M,
            T_BLOCK_WIDTH_M,
            T_BLOCK_LENGTH_M - T_BLOCK_WIDTH_M,
            -FLOOR_SINK_M,
            T_BLOCK_HEIGHT_M,
        )
        return (bar, stem)
    if kind == "u-block":
        off = 0.5 * (U_BLOCK_SPAN_M + U_BLOCK_LEG_M)
        top = U_BLOCK_CLEARANCE_M + U_BLOCK_BEAM_M
        return (
            box(-off, 0, U_BLOCK_LEG_M, U_BLOCK_LEG_M, -FLOOR_SINK_M, top),
            box(off, 0, U_BLOCK_LEG_M, U_BLOCK_LEG_M, -FLOOR_SINK_M, top),
            box(0, 0, U_BLOCK_SPAN_M, U_BLOCK_LEG_M, U_BLOCK_CLEARANCE_M, top),
        )
    if kind == "pyramid":
        return (Pyramid((x, y, 0.0), PYRAMID_BASE_M, PYRAMID_HEIGHT_M, yaw_deg),)
    raise ValueError(f"unknown shape type {kind!r}; known: {', '.join(SHAPE_TYPES)}")


# Flying a world's waypoints (SPEC §7), in simulation and against recorded data alike: the
# next waypoint appears within δ_r; the last one also needs ‖v‖ < δ_v.
WAYPOINT_RADIUS_M = 0.45
GOAL_SPEED_MPS = 0.3


@dataclass(frozen=True)
class World:
    """A world: obstacles, an optional floor, a spawn and the waypoints to visit in order.

    Attributes:
        name: the world's name.
        obstacles: every solid primitive (named shapes already expanded).
        floor_size: (sx, sy) of the collidable floor at z = 0 centred on the origin, or None.
        spawn: where the RMF starts, metres, {w}; yaw 0.
        waypoints: (M, 3) waypoints, metres, {w}; the last is the goal.
        source: the file it was loaded from, if any.
    """

    name: str
    obstacles: tuple[Obstacle, ...] = ()
    floor_size: tuple[float, float] | None = (20.0, 20.0)
    spawn: Vec3 = (0.0, 0.0, 1.0)
    waypoints: tuple[Vec3, ...] = ()
    source: str | None = field(default=None, compare=False)

    def waypoint_array(self) -> npt.NDArray[np.float64]:
        """(M, 3) waypoints, metres, {w}."""
        return np.asarray(self.waypoints, dtype=np.float64).reshape(-1, 3)
