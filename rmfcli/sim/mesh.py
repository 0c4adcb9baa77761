"""Triangle meshes of the world primitives, for ray casting and for recordings.

All vertices are metres in {w}; triangles wind counter-clockwise seen from outside.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from rmfcli.sim.world import Box, Cylinder, MeshSolid, Obstacle, Pyramid, World

Mesh = tuple[npt.NDArray[np.float64], npt.NDArray[np.int32]]

CYLINDER_SEGMENTS = 64
FLOOR_THICKNESS_M = 0.1

_BOX_CORNERS = np.array(
    [[x, y, z] for z in (-0.5, 0.5) for y in (-0.5, 0.5) for x in (-0.5, 0.5)], dtype=np.float64
)
# Corner index = 4·z + 2·y + x with each bit set for the + side.
_BOX_TRIANGLES = np.array(
    [
        [0, 2, 1],
        [1, 2, 3],  # bottom (−z)
        [4, 5, 6],
        [5, 7, 6],  # top (+z)
        [0, 1, 4],
        [1, 5, 4],  # −y
        [2, 6, 3],
        [3, 6, 7],  # +y
        [0, 4, 2],
        [2, 4, 6],  # −x
        [1, 3, 5],
        [3, 7, 5],  # +x
    ],
    dtype=np.int32,
)


def _yaw_matrix(yaw_deg: float) -> npt.NDArray[np.float64]:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_z_to(axis: tuple[float, float, float]) -> npt.NDArray[np.float64]:
    """(3, 3) the rotation that takes +z onto the unit vector ``axis`` (the shortest one).

    A cylinder along ``axis`` is the vertical cylinder rotated by it, in the mesh, in PyBullet
    and in the clearance checks alike.
    """
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ a)
    if c > 1.0 - 1e-12:
        return np.eye(3)
    if c < -1.0 + 1e-12:  # upside down: half a turn about x
        return np.diag([1.0, -1.0, -1.0])
    v = np.cross(z, a)
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.asarray(np.eye(3) + vx + vx @ vx / (1.0 + c))


def box_mesh(box: Box) -> Mesh:
    v = (_BOX_CORNERS * np.asarray(box.size)) @ _yaw_matrix(box.yaw_deg).T + np.asarray(box.center)
    return v, _BOX_TRIANGLES.copy()


def cylinder_mesh(cyl: Cylinder, segments: int = CYLINDER_SEGMENTS) -> Mesh:
    """A prism of ``segments`` sides.

    Its vertices lie at r·2/(1 + cos(π/n)), so the polygon's sides straddle the true circle:
    the largest radial error is ±r·(1 − cos(π/n))/(1 + cos(π/n)) (±0.6 mm at r = 1 m, n = 64)
    instead of the inscribed polygon's −1.2 mm.
    """
    n = segments
    r = cyl.radius * 2.0 / (1.0 + math.cos(math.pi / n))
    ang = np.arange(n) * (2.0 * math.pi / n)
    # Built vertical about the origin, then turned onto the axis and moved to the centre.
    cx, cy = 0.0, 0.0
    z0, z1 = -0.5 * cyl.height, 0.5 * cyl.height
    ring = np.stack([cx + r * np.cos(ang), cy + r * np.sin(ang)], axis=1)
    v = np.concatenate(
        [
            np.column_stack([ring, np.full(n, z0)]),
            np.column_stack([ring, np.full(n, z1)]),
            [[cx, cy, z0], [cx, cy, z1]],
        ]
    )
    i = np.arange(n)
    j = (i + 1) % n
    bottom_c, top_c = 2 * n, 2 * n + 1
    tris = np.concatenate(
        [
            np.stack([i, j, n + j], axis=1),
            np.stack([i, n + j, n + i], axis=1),
            np.stack([np.full(n, bottom_c), j, i], axis=1),
            np.stack([np.full(n, top_c), n + i, n + j], axis=1),
        ]
    ).astype(np.int32)
    v = v @ rotation_z_to(cyl.axis).T + np.asarray(cyl.center)
    return v, tris


def pyramid_vertices(pyr: Pyramid) -> npt.NDArray[np.float64]:
    """(5, 3): the four base corners counter-clockwise, then the apex."""
    h = 0.5 * pyr.base
    base = np.array(
        [[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0], [0.0, 0.0, pyr.height]]
    )
    return base @ _yaw_matrix(pyr.yaw_deg).T + np.asarray(pyr.center)


# Over ``pyramid_vertices``: the base (two triangles), then the four sides, outward-wound.
PYRAMID_TRIANGLES = np.array(
    [[0, 2, 1], [0, 3, 2], [0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]], dtype=np.int32
)


def pyramid_mesh(pyr: Pyramid) -> Mesh:
    return pyramid_vertices(pyr), PYRAMID_TRIANGLES.copy()


def floor_box(floor_size: tuple[float, float]) -> Box:
    """The floor as a slab whose top face is z = 0."""
    return Box(
        (0.0, 0.0, -0.5 * FLOOR_THICKNESS_M), (floor_size[0], floor_size[1], FLOOR_THICKNESS_M)
    )


def obstacle_mesh(obstacle: Obstacle) -> Mesh:
    if isinstance(obstacle, Box):
        return box_mesh(obstacle)
    if isinstance(obstacle, Cylinder):
        return cylinder_mesh(obstacle)
    if isinstance(obstacle, MeshSolid):
        return obstacle.vertices, obstacle.triangles
    return pyramid_mesh(obstacle)


def world_mesh(world: World) -> Mesh:
    """One mesh of every obstacle and the floor of ``world``."""
    parts = [obstacle_mesh(o) for o in world.obstacles]
    if world.floor_size is not None:
        parts.append(box_mesh(floor_box(world.floor_size)))
    if not parts:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int32)
    verts, tris, offset = [], [], 0
    for v, t in parts:
        verts.append(v)
        tris.append(t + offset)
        offset += len(v)
    return np.concatenate(verts), np.concatenate(tris).astype(np.int32)


def world_extent(world: World) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Axis-aligned bounds (lo, hi) of ``world``'s obstacles (their meshes), floor, spawn and
    waypoints, metres, {w}.

    Here rather than a ``World`` method: a world is a record of solids and knows nothing of
    their meshes (this module builds them from it, so the dependency runs one way).
    """
    pts = [np.asarray([world.spawn], dtype=np.float64), world.waypoint_array()]
    vertices, _ = world_mesh(world)
    if len(vertices):
        pts.append(vertices)
    allpts = np.concatenate([p for p in pts if len(p)])
    return allpts.min(axis=0), allpts.max(axis=0)
