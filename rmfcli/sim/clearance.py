"""Signed distances from points to the world's solids, for spawn rules and world validation.

Pure numpy, vectorised over points and over obstacles of one kind. Every distance is in metres,
{w}; it is negative inside a solid (minus the depth to its surface) and exact for all three
primitives: boxes (with yaw) and cylinders (along any axis) in closed form, square pyramids as
the distance to their triangles outside and to their face planes inside (exact for any convex
solid). The floor is the slab of ``mesh.floor_box``: top face at z = 0, 0.1 m thick.

Triangle meshes (``MeshSolid``) need not be closed — a tunnel is only the rock's surface — so
their sign cannot come from an inside/outside test: it comes from the winding. The distance is
to the nearest triangle (Embree's closest-point query), negative where the point lies behind
that triangle, on the side its normal turns away from (in the rock).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
import numpy.typing as npt

from rmfcli.sim.mesh import PYRAMID_TRIANGLES, floor_box, pyramid_vertices
from rmfcli.sim.world import Box, Cylinder, MeshSolid, Obstacle, Pyramid, World

FloatArray = npt.NDArray[np.float64]

# Centre of the RMF's 0.30 × 0.30 × 0.10 m collision box to its farthest corner is 0.218 m;
# a centre this far from every solid cannot touch one, whatever the attitude.
RMF_CLEARANCE_M = 0.25


def _as_points(points: npt.ArrayLike) -> FloatArray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim == 1:
        p = p.reshape(1, -1)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (M, 3), got {np.shape(points)}")
    return p


def _box_sdf_local(q: FloatArray, half: FloatArray) -> FloatArray:
    """Signed distance of local points ``q`` (..., 3) to boxes of half sizes ``half`` (..., 3)."""
    d = np.abs(q) - half
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
    inside = np.minimum(d.max(axis=-1), 0.0)
    return np.asarray(outside + inside)


def box_distance(points: npt.ArrayLike, boxes: list[Box] | tuple[Box, ...]) -> FloatArray:
    """Signed distance (M, B), metres, from each of ``points`` (M, 3), {w}, to each box."""
    p = _as_points(points)
    if not boxes:
        return np.zeros((len(p), 0))
    centers = np.array([b.center for b in boxes], dtype=np.float64)
    half = 0.5 * np.array([b.size for b in boxes], dtype=np.float64)
    yaw = np.radians([b.yaw_deg for b in boxes])
    c, s = np.cos(yaw), np.sin(yaw)
    rel = p[:, None, :] - centers[None, :, :]
    # Rotate {w} offsets into each box's frame: R(yaw)ᵀ · rel.
    qx = c * rel[..., 0] + s * rel[..., 1]
    qy = -s * rel[..., 0] + c * rel[..., 1]
    q = np.stack([qx, qy, rel[..., 2]], axis=-1)
    return _box_sdf_local(q, half[None, :, :])


def cylinder_distance(
    points: npt.ArrayLike, cylinders: list[Cylinder] | tuple[Cylinder, ...]
) -> FloatArray:
    """Signed distance (M, C), metres, from each of ``points`` (M, 3), {w}, to each cylinder."""
    p = _as_points(points)
    if not cylinders:
        return np.zeros((len(p), 0))
    centers = np.array([c.center for c in cylinders], dtype=np.float64)
    axes = np.array([c.axis for c in cylinders], dtype=np.float64)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    radius = np.array([c.radius for c in cylinders], dtype=np.float64)
    half_h = 0.5 * np.array([c.height for c in cylinders], dtype=np.float64)
    rel = p[:, None, :] - centers[None, :, :]
    along = np.einsum("mck,ck->mc", rel, axes)
    across = rel - along[..., None] * axes[None, :, :]
    d_radial = np.linalg.norm(across, axis=-1) - radius
    d_axial = np.abs(along) - half_h
    d = np.stack([d_radial, d_axial], axis=-1)
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
    inside = np.minimum(d.max(axis=-1), 0.0)
    return np.asarray(outside + inside)


def _closest_on_triangles(p: FloatArray, a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """Closest points (M, T, 3) on triangles (T, 3)×3 to points (M, 3) (Ericson, RTCD §5.1.5).

    Each point falls in one of seven Voronoi regions of the triangle (three vertices, three
    edges, the face); the masks below pick the region, tested in the book's order so that a
    point on a region boundary gets the first match.
    """
    P = p[:, None, :]
    ab, ac = (b - a)[None], (c - a)[None]
    ap, bp, cp = P - a[None], P - b[None], P - c[None]

    def dot(u: FloatArray, v: FloatArray) -> FloatArray:
        return np.asarray(
            np.einsum("mtk,mtk->mt", np.broadcast_to(u, ap.shape), np.broadcast_to(v, ap.shape))
        )

    d1, d2 = dot(ab, ap), dot(ac, ap)
    d3, d4 = dot(ab, bp), dot(ac, bp)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v_face = np.where(denom != 0, vb / denom, 0.0)
        w_face = np.where(denom != 0, vc / denom, 0.0)
        t_ab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        t_ac = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        t_bc = np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0)

    A = np.broadcast_to(a[None], ap.shape)
    B = np.broadcast_to(b[None], ap.shape)
    C = np.broadcast_to(c[None], ap.shape)
    face = A + ab * v_face[..., None] + ac * w_face[..., None]
    out = face.copy()
    # Assign from the last-tested region to the first, so that the first match wins.
    regions = [
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), B + (C - B) * t_bc[..., None]),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), A + ac * t_ac[..., None]),
        ((d6 >= 0) & (d5 <= d6), C),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), A + ab * t_ab[..., None]),
        ((d3 >= 0) & (d4 <= d3), B),
        ((d1 <= 0) & (d2 <= 0), A),
    ]
    for mask, value in regions:
        out = np.where(mask[..., None], value, out)
    return out


# Triangles of a pyramid over ``pyramid_vertices``' order: base (two), then the four sides.


def pyramid_distance(
    points: npt.ArrayLike, pyramids: list[Pyramid] | tuple[Pyramid, ...]
) -> FloatArray:
    """Signed distance (M, P), metres, from each of ``points`` (M, 3), {w}, to each pyramid.

    Outside: the distance to the nearest of its six triangles. Inside: minus the distance to
    the nearest face plane, which is the exact depth for a convex solid.
    """
    p = _as_points(points)
    out = np.zeros((len(p), len(pyramids)))
    for j, pyr in enumerate(pyramids):
        v = pyramid_vertices(pyr)
        tri = v[PYRAMID_TRIANGLES]
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        closest = _closest_on_triangles(p, a, b, c)
        unsigned = np.linalg.norm(closest - p[:, None, :], axis=-1).min(axis=1)
        # Outward unit normals of the five face planes: the base, then one per side triangle.
        normals = np.cross(b - a, c - a)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        plane = np.einsum("mtk,tk->mt", p[:, None, :] - a[None], normals)[:, 1:]
        depth = plane.max(axis=1)
        out[:, j] = np.where(depth < 0.0, depth, unsigned)
    return out


@functools.lru_cache(maxsize=8)
def _closest_point_scene(mesh: MeshSolid) -> Any:
    """An Embree scene of ``mesh`` for closest-point queries, kept for the next query: spawn
    sampling asks about the same world hundreds of times an epoch."""
    from rmfcli.quiet import quiet_import

    quiet_import("open3d")  # whole: a SIGTERM mid-import exits 1 (rmfcli.quiet)
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene(nthreads=1)
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(mesh.vertices, dtype=np.float32)),
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(mesh.triangles, dtype=np.uint32)),
    )
    return scene


def mesh_distance(
    points: npt.ArrayLike, meshes: list[MeshSolid] | tuple[MeshSolid, ...]
) -> FloatArray:
    """Signed distance (M, S), metres, from ``points`` (M, 3), {w}, to each triangle mesh.

    The magnitude is the distance to the nearest triangle. The sign says which side of the
    surface the point is on (faces wind counter-clockwise seen from free space): a ray from the
    point towards the nearest triangle's centroid meets a face first; the point is in free
    space when that face turns its front to it. (The nearest triangle's own normal is not
    enough: where the nearest point is an edge or a corner it can be the wrong face of two.)
    Where that ray meets nothing — an open mesh seen past its rim — the nearest face decides.
    """
    p = _as_points(points)
    out = np.zeros((len(p), len(meshes)))
    if not len(p) or not meshes:  # no Open3D import (a second) for worlds without meshes
        return out
    from rmfcli.quiet import quiet_import

    quiet_import("open3d")  # whole: a SIGTERM mid-import exits 1 (rmfcli.quiet)
    import open3d as o3d

    query = o3d.core.Tensor.from_numpy(np.ascontiguousarray(p, dtype=np.float32))
    for j, mesh in enumerate(meshes):
        if not len(mesh.triangles):
            out[:, j] = math.inf
            continue
        scene = _closest_point_scene(mesh)
        result = scene.compute_closest_points(query)
        offset = p - result["points"].numpy().astype(np.float64)
        side = np.einsum("mk,mk->m", offset, result["primitive_normals"].numpy())
        dist = np.linalg.norm(offset, axis=1)
        ids = result["primitive_ids"].numpy().astype(np.int64)
        toward = mesh.vertices[mesh.triangles[ids]].mean(axis=1) - p
        toward /= np.maximum(np.linalg.norm(toward, axis=1, keepdims=True), 1e-12)
        rays = np.ascontiguousarray(np.hstack([p, toward]), dtype=np.float32)
        hit = scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
        facing = np.einsum("mk,mk->m", hit["primitive_normals"].numpy(), toward)
        seen = np.isfinite(hit["t_hit"].numpy())
        inside = np.where(seen, facing > 0.0, side < 0.0)
        out[:, j] = np.where(inside, -dist, dist)
    return out


def obstacle_distance(points: npt.ArrayLike, obstacle: Obstacle) -> FloatArray:
    """Signed distance (M,), metres, from ``points`` (M, 3), {w}, to one obstacle."""
    if isinstance(obstacle, Box):
        return box_distance(points, [obstacle])[:, 0]
    if isinstance(obstacle, Cylinder):
        return cylinder_distance(points, [obstacle])[:, 0]
    if isinstance(obstacle, MeshSolid):
        return mesh_distance(points, [obstacle])[:, 0]
    return pyramid_distance(points, [obstacle])[:, 0]


def signed_distance(
    points: npt.ArrayLike,
    obstacles: tuple[Obstacle, ...] | list[Obstacle],
    floor_size: tuple[float, float] | None = None,
) -> FloatArray:
    """Signed distance (M,), metres, from ``points`` (M, 3), {w}, to the nearest solid.

    The solids are ``obstacles`` and, when ``floor_size`` is given, the floor slab (top at
    z = 0, 0.1 m thick, centred on the origin). Negative inside a solid; +inf with no solid.
    A point *below* a floor slab but outside it counts as free: callers that forbid being
    under the floor check z themselves.
    """
    p = _as_points(points)
    boxes = [o for o in obstacles if isinstance(o, Box)]
    if floor_size is not None:
        boxes.append(floor_box(floor_size))
    parts = [
        box_distance(p, boxes),
        cylinder_distance(p, [o for o in obstacles if isinstance(o, Cylinder)]),
        pyramid_distance(p, [o for o in obstacles if isinstance(o, Pyramid)]),
        mesh_distance(p, [o for o in obstacles if isinstance(o, MeshSolid)]),
    ]
    d = np.concatenate(parts, axis=1)
    if d.shape[1] == 0:
        return np.full(len(p), math.inf)
    return np.asarray(d.min(axis=1))


def world_distance(points: npt.ArrayLike, world: World) -> FloatArray:
    """Signed distance (M,), metres, from ``points`` (M, 3), {w}, to ``world``'s solids."""
    return signed_distance(points, world.obstacles, world.floor_size)


def is_free(point: npt.ArrayLike, world: World, clearance_m: float = RMF_CLEARANCE_M) -> bool:
    """True when ``point`` (3,), metres, {w}, is at least ``clearance_m`` from every solid."""
    return bool(world_distance(point, world)[0] >= clearance_m)
