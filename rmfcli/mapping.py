"""Voxel maps from recordings, written as mesh worlds the simulator flies (docs/data.md).

``build_map`` brings every scan's SOR-kept points through its recorded pose into the
recording's world frame {w} and accumulates them into a sparse voxel map: one scan at a time,
in index order, the scan's points turned into integer voxel keys and reduced to one entry per
voxel — its point count, coordinate sum and the extent of its points — and those merged into
the map every million or so entries. No more than one scan's world-frame points are ever
held, so ``recording.clouds`` may stream.

``VoxelMap.mesh`` turns the occupied voxels into the closed surface of their union: every
square face between an occupied voxel and an empty one, two triangles each, wound
counter-clockwise seen from the empty side (normals into the air, as every mesh of a world
file: docs/worlds.md). Each voxel's six faces are either shared with a neighbour (and not
drawn) or drawn, and neighbouring faces share their corners, so the surface is closed: Embree
(the simulated LiDAR) and PyBullet (a static concave trimesh) see solid walls. The corners
are then moved in, by less than a voxel, onto the extent of the recorded points
(``_fit_vertices``): a ray grazing a floor one voxel thick otherwise meets the top of the
voxels, up to a voxel above the floor, and a few centimetres of height are decimetres of
range at a shallow angle.

**Decision — sparse, not a dense grid.** ``rmfcli.sim.voxel_mesh`` meshes dense boolean grids
(a generated mine of known extent). A recording's extent is whatever its LiDAR reached — a
100 m range at 0.1 m is 8·10⁹ cells — so the faces are found on the sorted voxel keys
(``np.searchsorted``), costing time in the occupied voxels only. Its face convention
(``boundary_quads``) is kept: same corners, same winding.

**Decision — numpy, not Open3D, for the voxels.** Open3D's ``VoxelGrid`` and
``voxel_down_sample`` take one point cloud whole; accumulating scan by scan with integer keys
is exact, incremental and as fast. Open3D (Embree) casts the fidelity rays
(``rmfcli.sim.raycast``).

``map_fidelity`` measures how well the map stands in for the recorded place: at every
recorded pose the map-simulated scan (the mesh cast along each recorded point's own ray) is
compared with the recorded scan.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import numpy.typing as npt

from rmfcli.errors import BagError, ConfigError
from rmfcli.polyline import length_m
from rmfcli.sim.clearance import RMF_CLEARANCE_M
from rmfcli.sim.mesh_io import MAX_COORDINATE_M, MAX_MESH_TRIANGLES

if TYPE_CHECKING:
    from rmfcli.recording import Recording
    from rmfcli.sor_cache import SorMasks

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

# Below 1 cm a voxel is finer than any LiDAR's range noise (±3 cm for a VLP-16); above 10 m
# it is coarser than a room and the map says nothing an RMF could fly by.
MIN_VOXEL_M = 0.01
MAX_VOXEL_M = 10.0
# Occupied voxels held in memory (≈ 90 bytes each while building, as much again in the map):
# the bundled 300-scan mine at 0.1 m has 70 thousand.
MAX_VOXELS = 10_000_000
# Scan voxels collected before they are merged into the map (bounds the pending memory).
_MERGE_AT = 1_000_000
# A voxel index lives in 21 bits per axis (±2²⁰ voxels from the origin: 10 km at 1 cm).
_BITS = 21
_OFFSET = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1
# Waypoints every this many metres along a moving sensor's trajectory (as ``rmfcli replay``).
DEFAULT_WAYPOINT_SPACING_M = 3.0
# Voxels nearer than this to the spawn or a waypoint are cleared (the world's clearance rule
# plus a margin for the float32 distance query that checks it).
CLEAR_RADIUS_M = RMF_CLEARANCE_M + 0.01


def _pack(ijk: IntArray) -> IntArray:
    """(N, 3) int64 voxel indices → (N,) int64 keys, sorted as the indices lexicographically."""
    u = ijk + _OFFSET
    return np.asarray((u[:, 0] << (2 * _BITS)) | (u[:, 1] << _BITS) | u[:, 2])


def _unpack(keys: IntArray) -> IntArray:
    """(N,) int64 keys → (N, 3) int64 voxel indices."""
    return (
        np.stack([(keys >> (2 * _BITS)) & _MASK, (keys >> _BITS) & _MASK, keys & _MASK], axis=1)
        - _OFFSET
    )


def check_voxel_size(voxel_m: float) -> float:
    """``voxel_m`` as a float, or a ``ConfigError`` that says which sizes make sense."""
    v = float(voxel_m)
    if not (math.isfinite(v) and MIN_VOXEL_M <= v <= MAX_VOXEL_M):
        raise ConfigError(
            f"--voxel must be a number of metres in [{MIN_VOXEL_M:g}, {MAX_VOXEL_M:g}], got "
            f"{voxel_m!r}"
        )
    return v


# -- the map ------------------------------------------------------------------------------------


class MapMesh(NamedTuple):
    """The triangle mesh of a voxel map (``VoxelMap.mesh``).

    Attributes:
        vertices: (V, 3) float64, metres, {w}.
        triangles: (T, 3) int32, counter-clockwise seen from free space.
        voxel_m: the side of the voxels meshed (the map's, or a multiple of it where the
            map's voxels would have made more than ``max_triangles`` triangles).
        voxels: occupied voxels meshed.
        cleared: voxels left out because they lay within ``CLEAR_RADIUS_M`` of a point
            that must stay clear (the spawn, the waypoints).
    """

    vertices: FloatArray
    triangles: npt.NDArray[np.int32]
    voxel_m: float
    voxels: int
    cleared: int


@dataclass(frozen=True, eq=False)
class VoxelMap:
    """Occupied voxels of a recording, in its world frame {w}.

    Voxel (i, j, k) spans ``origin + voxel_m·[i, i+1) × [j, j+1) × [k, k+1)``.

    Attributes:
        voxel_m: the voxels' side, metres.
        origin: (3,) float64, metres, {w}: the corner of voxel (0, 0, 0) (the first sensor
            position).
        indices: (M, 3) int64 voxel indices of the occupied voxels, sorted.
        counts: (M,) int64 recorded points in each.
        centroids: (M, 3) float64, metres, {w}: the mean of each voxel's points.
        extent_min, extent_max: (M, 3) float64, metres, {w}: the smallest and largest
            coordinates of each voxel's points (the box they fill).
        static: the recording had no poses (every scan seen from the identity).
        scans: scans that gave at least one kept point.
        points: kept points accumulated.
        points_dropped: kept points beyond the ``MAX_COORDINATE_M`` a world may span.
        sensor_positions: (S, 3) float64, metres, {w}: the recorded sensor trajectory.
        source: the recording's path.
        warnings: what the user should know (a static sensor, dropped points).
    """

    voxel_m: float
    origin: FloatArray
    indices: IntArray
    counts: IntArray
    centroids: FloatArray
    extent_min: FloatArray
    extent_max: FloatArray
    static: bool
    scans: int
    points: int
    points_dropped: int
    sensor_positions: FloatArray
    source: str
    warnings: tuple[str, ...] = field(default=())

    @property
    def voxels(self) -> int:
        """Occupied voxels."""
        return len(self.indices)

    @property
    def centres(self) -> FloatArray:
        """(M, 3) float64 the occupied voxels' centres, metres, {w}."""
        return np.asarray(self.origin + self.voxel_m * (self.indices + 0.5))

    @property
    def moves(self) -> bool:
        """Whether the sensor moved (more than 1 mm along its trajectory)."""
        p = self.sensor_positions
        return bool(len(p) > 1 and length_m(p) > 1e-3)

    def point_cloud(self) -> FloatArray:
        """(M, 3) float64 the voxel centroids, metres, {w}: the map to look at."""
        return self.centroids

    def mesh(
        self,
        *,
        clear_of: npt.ArrayLike | None = None,
        max_triangles: int = MAX_MESH_TRIANGLES,
        fit: bool = True,
    ) -> MapMesh:
        """The closed surface of the occupied voxels (see the module docstring).

        Args:
            clear_of: (K, 3) metres, {w}: points that must keep ``RMF_CLEARANCE_M`` from the
                mesh (the world file's rule for its spawn and waypoints); the voxels within
                ``CLEAR_RADIUS_M`` of one are left out.
            max_triangles: where the map's voxels would give more, voxels twice (four times, …)
                as large are meshed instead, each occupied where one of its voxels is.
            fit: move the surface's corners in onto the recorded points
                (``_fit_vertices``); False keeps the voxel cubes' corners.

        Raises:
            ConfigError: nothing left to mesh (an empty map, or every voxel cleared).
        """
        o = self.origin
        vox = _Voxels(
            _pack(self.indices),
            self.counts,
            (self.centroids - o) * self.counts[:, None],
            self.extent_min - o,
            self.extent_max - o,
        )
        voxel = self.voxel_m
        keep_clear = (
            np.zeros((0, 3)) if clear_of is None else np.asarray(clear_of, dtype=np.float64)
        ).reshape(-1, 3)
        cleared = 0
        while True:
            ijk = _unpack(vox.keys)
            keep, now = _clear(ijk, o, voxel, keep_clear)
            vox = vox.take(keep)
            cleared += now
            if not len(vox.keys):
                raise ConfigError(
                    f"{self.source}: the map has no voxel to mesh"
                    + (" left clear of the spawn and waypoints" if cleared else "")
                )
            faces = _missing_neighbours(vox.keys)
            if 2 * sum(len(f[2]) for f in faces) <= max_triangles:
                break
            vox = _reduce(_pack(np.floor_divide(ijk[keep], 2)), *vox[1:])
            voxel *= 2.0
        vertices, triangles = _faces_to_mesh(faces, vox, voxel, fit)
        return MapMesh(o + vertices, triangles, voxel, len(vox.keys), cleared)


def _clear(
    ijk: IntArray, origin: FloatArray, voxel: float, points: FloatArray
) -> tuple[npt.NDArray[np.bool_], int]:
    """(M,) True for the voxels whose cube lies at least ``CLEAR_RADIUS_M`` from every one
    of ``points``, and how many do not."""
    keep = np.ones(len(ijk), dtype=bool)
    if not len(points) or not len(ijk):
        return keep, 0
    from scipy.spatial import cKDTree

    centres = origin + voxel * (ijk + 0.5)
    half = 0.5 * voxel
    near = cKDTree(centres).query_ball_point(points, CLEAR_RADIUS_M + half * math.sqrt(3.0))
    for p, candidates in zip(points, near, strict=True):
        if not candidates:
            continue
        idx = np.asarray(candidates, dtype=np.int64)
        outside = np.maximum(np.abs(centres[idx] - p) - half, 0.0)
        keep[idx[np.linalg.norm(outside, axis=1) < CLEAR_RADIUS_M]] = False
    return keep, int((~keep).sum())


def _missing_neighbours(keys: IntArray) -> list[tuple[int, int, IntArray]]:
    """(axis, side, cells) for each of the six directions: the positions in ``keys`` (sorted)
    of the occupied voxels whose neighbour on that side is empty."""
    out = []
    for axis in range(3):
        step = 1 << (_BITS * (2 - axis))
        for side in (1, -1):
            # Indices stay well inside 21 bits (MAX_COORDINATE_M), so ±1 never carries over.
            nb = keys + side * step
            pos = np.minimum(np.searchsorted(keys, nb), len(keys) - 1)
            out.append((axis, side, np.flatnonzero(keys[pos] != nb)))
    return out


def _faces_to_mesh(
    faces: list[tuple[int, int, IntArray]], vox: _Voxels, voxel: float, fit: bool
) -> tuple[FloatArray, npt.NDArray[np.int32]]:
    """The squares of ``_missing_neighbours`` as a shared-vertex triangle mesh, vertices in
    metres from the map's origin.

    Corners and winding as ``rmfcli.sim.voxel_mesh.boundary_quads``: a face on the +axis side
    of its voxel lies on the plane at index + 1 with corners (0,0), (1,0), (1,1), (0,1) in the
    two other axes (counter-clockwise seen from +axis), a face on the −axis side on the plane
    at the index, the corners reversed; the normals point out of the occupied voxel.

    With ``fit`` the surface is shrunk onto the recorded points (``_fit_vertices``).
    """
    ijk = _unpack(vox.keys)
    quads, targets, axes, sides = [], [], [], []
    for axis, side, cells in faces:
        if not len(cells):
            continue
        b, c = (axis + 1) % 3, (axis + 2) % 3
        offsets = np.zeros((4, 3), dtype=np.int64)
        offsets[[1, 2], b] = 1
        offsets[[2, 3], c] = 1
        corner = ijk[cells]
        if side > 0:
            corner[:, axis] += 1
        else:
            offsets = offsets[::-1]
        quads.append(corner[:, None, :] + offsets[None])
        # How far the face may move in: to the outermost recorded point of its voxel.
        targets.append((vox.hi if side > 0 else vox.lo)[cells, axis])
        axes.append(np.full(len(cells), axis))
        sides.append(np.full(len(cells), side))
    corners = np.concatenate(quads).reshape(-1, 3)
    used, index = np.unique(_pack(corners), return_inverse=True)
    q = index.reshape(-1, 4)
    vertices = voxel * _unpack(used).astype(np.float64)
    triangles = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    if fit:
        vertices = _fit_vertices(
            vertices,
            q,
            np.concatenate(axes),
            np.concatenate(sides),
            np.concatenate(targets),
            triangles,
            voxel,
        )
    return vertices, triangles.astype(np.int32)


# A corner on an edge of the voxel staircase moves at most this share of a voxel on each
# axis: it stays inside the cube of the eight voxel centres around it (as a surface-nets vertex
# does), so such corners never pass each other.
FIT_REACH = 0.45


def _fit_vertices(
    vertices: FloatArray,
    quads: IntArray,
    axes: IntArray,
    sides: IntArray,
    targets: FloatArray,
    triangles: IntArray,
    voxel: float,
) -> FloatArray:
    """The voxel surface's corners moved in, axis by axis, onto the recorded points' extent.

    A face on the +k side of its voxel may come down, in k, to the largest k-coordinate of its
    voxel's points (a −k face up to the smallest). Each corner moves in k to the outermost
    such limit of the +k faces (or the −k faces) it belongs to — never out, and not at all in
    k where it belongs to faces of both sides (two voxels that touch along an edge) — by up to
    a voxel where all its faces face one way (inside a flat patch of the staircase: it moves
    along their normal only) and by up to ``FIT_REACH`` of a voxel on each axis elsewhere
    (on the staircase's edges, where the moves run across faces). A ray towards a recorded point then meets
    the surface near the outermost points of its voxel rather than up to a voxel before them:
    a floor one voxel thick is met near its highest point, which is what a ray grazing it
    sees. The connectivity is the voxel surface's, so the surface stays closed.

    Where corners moved across a face (along other faces' normals) a triangle could still
    turn over (its normal away from its face's); those moves of its corners are taken back,
    round after round, until none has — at worst the plain voxel surface.

    Args:
        vertices: (V, 3) the corners, metres from the origin.
        quads: (Q, 4) their indices per face; axes, sides, targets (Q,): each face's axis,
            side (±1) and the coordinate its points' extent allows.
        triangles: (2Q, 3) the faces' triangles: face q's are rows q and Q + q.
        voxel: the voxels' side, metres.
    """
    n = len(vertices)
    vid = quads.reshape(-1)
    ax, sd, tg = (np.repeat(a, 4) for a in (axes, sides, targets))
    kinds = np.zeros((n, 6), dtype=bool)
    kinds[vid, 2 * ax + (sd > 0)] = True
    # A corner whose faces all face one way moves along their common normal only, which can
    # neither turn a face over nor leave the layer of voxels the faces bound: it may go the
    # whole way to the points.
    reach = np.where(kinds.sum(axis=1) == 1, 1.0, FIT_REACH) * voxel
    fitted = vertices.copy()
    for k in range(3):
        plus = np.full(n, -np.inf)
        minus = np.full(n, np.inf)
        up, down = (ax == k) & (sd > 0), (ax == k) & (sd < 0)
        np.maximum.at(plus, vid[up], tg[up])
        np.minimum.at(minus, vid[down], tg[down])
        has_up, has_down = np.isfinite(plus), np.isfinite(minus)
        only_up, only_down = has_up & ~has_down, has_down & ~has_up
        fitted[only_up, k] = np.clip(
            plus[only_up], vertices[only_up, k] - reach[only_up], vertices[only_up, k]
        )
        fitted[only_down, k] = np.clip(
            minus[only_down], vertices[only_down, k], vertices[only_down, k] + reach[only_down]
        )
    face_normal = np.zeros((len(axes), 3))
    face_normal[np.arange(len(axes)), axes] = sides
    face_normal = np.concatenate([face_normal, face_normal])
    face_axis = np.concatenate([axes, axes])
    suspects = np.arange(len(triangles))
    for _ in range(100):
        t = triangles[suspects]
        a, b, c = fitted[t[:, 0]], fitted[t[:, 1]], fitted[t[:, 2]]
        normal = np.cross(b - a, c - a)
        folded = np.einsum("tk,tk->t", normal, face_normal[suspects]) <= 0.0
        if not folded.any():
            return fitted
        # Moves along a face's own normal cannot turn it over; its corners' moves across it
        # (which are other faces' moves along theirs) are taken back.
        touched = np.zeros(n, dtype=bool)
        for k in range(3):
            across = t[folded & (face_axis[suspects] != k)].reshape(-1)
            fitted[across, k] = vertices[across, k]
            touched[across] = True
        suspects = np.flatnonzero(touched[triangles].any(axis=1))
    return vertices


class _Voxels(NamedTuple):
    """Per-voxel statistics, sorted by key: (M,) keys and point counts, (M, 3) coordinate sums
    and the extent of the points (per-axis minimum and maximum), metres from the origin."""

    keys: IntArray
    counts: IntArray
    sums: FloatArray
    lo: FloatArray
    hi: FloatArray

    def take(self, rows: npt.NDArray[np.bool_]) -> _Voxels:
        """The voxels where ``rows`` is True."""
        return _Voxels(
            self.keys[rows], self.counts[rows], self.sums[rows], self.lo[rows], self.hi[rows]
        )


def _reduce(
    keys: IntArray, counts: IntArray, sums: FloatArray, lo: FloatArray, hi: FloatArray
) -> _Voxels:
    """Entries that share a key merged into one: counts and sums added, extents joined."""
    if not len(keys):
        return _Voxels(keys, counts, sums, lo, hi)
    order = np.argsort(keys, kind="stable")
    k = keys[order]
    starts = np.flatnonzero(np.concatenate([[True], k[1:] != k[:-1]]))
    return _Voxels(
        k[starts],
        np.add.reduceat(counts[order], starts),
        np.add.reduceat(sums[order], starts, axis=0),
        np.minimum.reduceat(lo[order], starts, axis=0),
        np.maximum.reduceat(hi[order], starts, axis=0),
    )


class _Accumulator:
    """The map's ``_Voxels``, with each scan's merged in batches."""

    def __init__(self) -> None:
        empty = np.zeros((0, 3))
        self.voxels = _Voxels(
            np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), empty, empty, empty
        )
        self._pending: list[_Voxels] = []
        self._pending_size = 0

    def add(self, keys: IntArray, rel: FloatArray) -> None:
        """One scan's voxel keys (N,) and its points (N, 3), metres from the map's origin."""
        scan = _reduce(keys, np.ones(len(keys), dtype=np.int64), rel, rel, rel)
        self._pending.append(scan)
        self._pending_size += len(scan.keys)
        if self._pending_size >= _MERGE_AT:
            self.merge()

    def merge(self) -> None:
        if not self._pending:
            return
        parts = [self.voxels, *self._pending]
        self._pending, self._pending_size = [], 0
        self.voxels = _reduce(
            np.concatenate([p.keys for p in parts]),
            np.concatenate([p.counts for p in parts]),
            np.concatenate([p.sums for p in parts]),
            np.concatenate([p.lo for p in parts]),
            np.concatenate([p.hi for p in parts]),
        )
        if len(self.voxels.keys) > MAX_VOXELS:
            raise ConfigError(
                f"the map holds more than {MAX_VOXELS:,} voxels; choose a larger --voxel"
            )


def _kept_world_points(recording: Recording, masks: SorMasks, index: int) -> FloatArray:
    """(N, 3) float64 scan ``index``'s kept points, metres, {w}."""
    cloud = recording.clouds[index]
    pts = np.asarray(cloud[masks(index)], dtype=np.float64)
    T = recording.T_world_sensor[index]
    return np.asarray(pts @ T[:3, :3].T + T[:3, 3])


def build_map(recording: Recording, masks: SorMasks, voxel_m: float = 0.1) -> VoxelMap:
    """Accumulate the SOR-kept points of every scan, through its recorded pose, into voxels.

    Args:
        recording: the scans (``recording.clouds[i]``, sensor frame) and poses
            (``recording.T_world_sensor[i]``), read in index order, one at a time.
        masks: the SOR keep mask of each scan (``masks(i)``).
        voxel_m: the voxels' side, metres, in [``MIN_VOXEL_M``, ``MAX_VOXEL_M``].

    Raises:
        ConfigError: a voxel size outside those bounds, more than ``MAX_VOXELS`` voxels.
        BagError: no kept point in any scan, or a first sensor pose beyond the
            ``MAX_COORDINATE_M`` a world file may span.
    """
    voxel = check_voxel_size(voxel_m)
    positions = np.asarray(recording.sensor_positions, dtype=np.float64)
    origin = positions[0].copy()
    if float(np.abs(origin).max()) > MAX_COORDINATE_M:
        raise BagError(
            f"{recording.source}: the first sensor pose lies {np.abs(origin).max():,.0f} m from "
            f"the origin of {recording.world_frame or 'its world frame'}; a world file spans "
            f"≤ {MAX_COORDINATE_M:g} m (docs/worlds.md)"
        )
    # Corners of a voxel reach one voxel past its point; keep every vertex within the limit.
    limit = MAX_COORDINATE_M - 2.0 * voxel
    acc = _Accumulator()
    scans = points = dropped = 0
    for i in range(len(recording.clouds)):
        pw = _kept_world_points(recording, masks, i)
        inside = np.abs(pw).max(axis=1) <= limit if len(pw) else np.zeros(0, dtype=bool)
        dropped += int((~inside).sum())
        pw = pw[inside]
        if not len(pw):
            continue
        rel = pw - origin
        acc.add(_pack(np.floor(rel / voxel).astype(np.int64)), rel)
        scans += 1
        points += len(pw)
    acc.merge()
    v = acc.voxels
    if not len(v.keys):
        raise BagError(
            f"{recording.source}: no scan holds a point to map"
            + (" after SOR (try --no-filter)" if masks.sor is not None else "")
        )
    warnings = list(map_warnings(recording))
    if dropped:
        warnings.append(
            f"{dropped:,} points lie beyond the {MAX_COORDINATE_M:g} m a world file spans and "
            "are not in the map"
        )
    return VoxelMap(
        voxel_m=voxel,
        origin=origin,
        indices=_unpack(v.keys),
        counts=v.counts,
        centroids=origin + v.sums / v.counts[:, None],
        extent_min=origin + v.lo,
        extent_max=origin + v.hi,
        static=bool(recording.static),
        scans=scans,
        points=points,
        points_dropped=dropped,
        sensor_positions=positions,
        source=str(recording.source),
        warnings=tuple(warnings),
    )


def map_warnings(recording: Recording) -> list[str]:
    """The recording's warnings as a map words them (a static sensor's is the map's own)."""
    out = list(recording.warnings)
    if recording.static:
        why = "" if recording.pose_source in ("", "none") else f" ({recording.pose_source})"
        out.insert(
            0,
            f"{recording.source}: no sensor poses{why}: the map holds only what the sensor "
            "saw from one place, every scan at the identity pose (--poses lidar-odometry "
            "estimates a trajectory)",
        )
    return out


# -- the world file -----------------------------------------------------------------------------


def default_route(
    vmap: VoxelMap, spacing_m: float = DEFAULT_WAYPOINT_SPACING_M
) -> tuple[FloatArray, FloatArray]:
    """The spawn (3,) — the first sensor position — and the waypoints (W, 3), metres, {w}:
    every ``spacing_m`` along the recorded trajectory when the sensor moves, else the spawn
    itself (a world needs one waypoint; a static recording has no route to give)."""
    from rmfcli.polyline import waypoints_along
    from rmfcli.sim.world_file import MAX_WAYPOINTS

    spawn = vmap.sensor_positions[0].astype(np.float64)
    if vmap.moves:
        return spawn, waypoints_along(
            vmap.sensor_positions, spacing_m, MAX_WAYPOINTS, name="--waypoint-spacing"
        )
    return spawn, spawn[None].copy()


def world_yaml(
    vmap: VoxelMap, mesh_name: str, spawn: npt.ArrayLike, waypoints: npt.ArrayLike, name: str
) -> str:
    """The world file's text: the mesh by file name, the spawn and the waypoints."""
    from rmfcli.sim.world_file import format_world_yaml

    doc: dict[str, Any] = {
        "name": name,
        "meshes": [{"file": mesh_name}],
        "spawn": [round(float(x), 4) for x in np.asarray(spawn).reshape(3)],
        "waypoints": [
            [round(float(x), 4) for x in w] for w in np.asarray(waypoints).reshape(-1, 3)
        ],
    }
    kind = "a static sensor (no poses)" if vmap.static else f"{vmap.scans} posed scans"
    header = (
        f"A voxel map of {vmap.source}: {vmap.voxels:,} voxels of {vmap.voxel_m:g} m from "
        f"{kind}, written by `rmfcli map`.\nFrame: the recording's world frame; spawn at the "
        "first sensor pose (docs/data.md, 'Maps from recordings')."
    )
    return format_world_yaml(doc, header=header)


def map_file_names(out_yaml: str | os.PathLike[str]) -> tuple[Path, Path]:
    """The mesh (``OUT.ply``, as ``save_world`` names a world's one mesh) and the point cloud
    (``OUT.points.ply``) written beside the world file ``OUT.yaml``."""
    p = Path(out_yaml)
    return p.with_suffix(".ply"), p.with_name(f"{p.stem}.points.ply")


def write_points_ply(path: str | os.PathLike[str], points: npt.ArrayLike, counts: Any) -> None:
    """A binary little-endian PLY point cloud: float32 x y z and the uint32 point count."""
    p = np.ascontiguousarray(points, dtype="<f4").reshape(-1, 3)
    rec = np.zeros(len(p), dtype=[("xyz", "<f4", (3,)), ("count", "<u4")])
    rec["xyz"] = p
    rec["count"] = np.minimum(np.asarray(counts), np.iinfo(np.uint32).max)
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment rmfcli map: voxel centroids\n"
        f"element vertex {len(p)}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uint count\nend_header\n"
    ).encode("ascii")
    Path(path).write_bytes(header + rec.tobytes())


def write_map(
    vmap: VoxelMap,
    out_yaml: Path,
    waypoints_world: npt.ArrayLike | None = None,
    spawn: npt.ArrayLike | None = None,
    *,
    mesh: MapMesh | None = None,
) -> list[Path]:
    """Write the world file ``out_yaml``, its mesh ``OUT.ply`` and the point cloud
    ``OUT.points.ply``; returns the three paths.

    Args:
        waypoints_world: (W, 3) metres, {w}; default ``default_route``'s.
        spawn: (3,) metres, {w}; default the first sensor position.
        mesh: the map's mesh, when already made (clear of this spawn and these waypoints);
            default ``vmap.mesh(clear_of=[spawn, *waypoints])``.

    All three are written as one set (``rmfcli.outputs.output_set``) and renamed only once
    the world file, read back by the world loader with its mesh, passes every check of
    ``load_world`` — so a world this writes always loads, and a stop or a failure at any
    moment leaves the three old files or the three new, never a new mesh beside an old world.

    Raises:
        WorldError: the world would not load (a waypoint beyond the limits, say).
        OutputError: a folder that does not exist or cannot be written.
    """
    from rmfcli.outputs import output_set
    from rmfcli.sim.mesh_io import write_mesh_file
    from rmfcli.sim.world_file import parse_world

    out_yaml = Path(out_yaml)
    start, route = default_route(vmap)
    spawn_w = start if spawn is None else np.asarray(spawn, dtype=np.float64).reshape(3)
    waypoints = route if waypoints_world is None else np.asarray(waypoints_world, dtype=np.float64)
    waypoints = waypoints.reshape(-1, 3)
    if mesh is None:
        mesh = vmap.mesh(clear_of=np.vstack([spawn_w[None], waypoints]))
    mesh_path, points_path = map_file_names(out_yaml)
    text = world_yaml(vmap, mesh_path.name, spawn_w, waypoints, f"map-{out_yaml.stem}")
    with output_set([out_yaml, mesh_path, points_path]) as (yaml_tmp, mesh_tmp, points_tmp):
        write_mesh_file(mesh_tmp, mesh.vertices, mesh.triangles)
        write_points_ply(points_tmp, vmap.point_cloud(), vmap.counts)
        yaml_tmp.write_text(text, encoding="utf-8")
        # The mesh's temporary file has the mesh's name: the world reads it from there.
        parse_world(text, source=str(out_yaml), base_dir=mesh_tmp.parent)
    return [out_yaml, mesh_path, points_path]


# -- fidelity -----------------------------------------------------------------------------------

# Range errors are histogrammed in 1 mm bins up to this; larger ones are kept exactly.
_HIST_MAX_M = 50.0
_HIST_BIN_M = 1e-3


class _Quantiles:
    """Median and p95 of a stream of non-negative numbers, to 1 mm, in bounded memory."""

    def __init__(self) -> None:
        self.hist = np.zeros(round(_HIST_MAX_M / _HIST_BIN_M), dtype=np.int64)
        self.big: list[FloatArray] = []
        self.n = 0

    def add(self, x: FloatArray) -> None:
        small = x < _HIST_MAX_M
        bins = (x[small] / _HIST_BIN_M).astype(np.int64)
        self.hist += np.bincount(bins, minlength=len(self.hist))[: len(self.hist)]
        self.big.append(x[~small])
        self.n += len(x)

    def quantile(self, q: float) -> float | None:
        if not self.n:
            return None
        rank = q * (self.n - 1)
        cum = np.cumsum(self.hist)
        if rank < cum[-1]:
            b = int(np.searchsorted(cum, rank, side="right"))
            return (b + 0.5) * _HIST_BIN_M
        big = np.sort(np.concatenate(self.big))
        return float(big[min(int(rank - cum[-1]), len(big) - 1)])


def map_fidelity(
    recording: Recording,
    masks: SorMasks,
    mesh_vertices: npt.ArrayLike,
    mesh_triangles: npt.ArrayLike,
    voxel_m: float,
    every: int = 1,
) -> dict[str, Any]:
    """The map-simulated scan at every ``every``-th recorded pose against the recorded scan.

    For each SOR-kept recorded point p (sensor frame, range r = |p|) the mesh is cast from the
    recorded sensor origin along p's own direction; the simulated hit h lies at range r̂ on
    that ray (a miss where the ray meets nothing).

    Returns:
        ``scans`` (scans compared), ``points`` (recorded points compared), ``every``,
        ``voxel_m``, ``share_within_voxel`` (of the recorded points, those whose nearest
        simulated hit of the same scan — any ray's, a KD-tree over the scan's hits — lies
        within ``voxel_m``), ``range_error_m`` (``median`` and ``p95`` of |r̂ − r| over the
        rays that hit; None where none did), ``miss_share`` (rays that met nothing).
    """
    from scipy.spatial import cKDTree

    from rmfcli.sim.raycast import MeshRaycaster

    if every < 1:
        raise ConfigError(f"every must be ≥ 1, got {every}")
    voxel = float(voxel_m)
    caster = MeshRaycaster(
        np.asarray(mesh_vertices, dtype=np.float64), np.asarray(mesh_triangles, dtype=np.int64)
    )
    errors = _Quantiles()
    scans = points = within = misses = 0
    for i in range(0, len(recording.clouds), every):
        pts = np.asarray(recording.clouds[i][masks(i)], dtype=np.float64)
        r = np.linalg.norm(pts, axis=1)
        pts, r = pts[r > 0], r[r > 0]
        if not len(pts):
            continue
        T = recording.T_world_sensor[i]
        R, origin = T[:3, :3], T[:3, 3]
        d_world = (pts / r[:, None]) @ R.T
        t_hit = caster.cast(np.broadcast_to(origin, d_world.shape), d_world).astype(np.float64)
        hit = np.isfinite(t_hit)
        scans += 1
        points += len(pts)
        misses += int((~hit).sum())
        err = np.abs(t_hit[hit] - r[hit])
        errors.add(err)
        # A point within a voxel of its own ray's hit needs no search; the rest look for the
        # nearest hit of any ray of the scan.
        near_own = np.zeros(len(pts), dtype=bool)
        near_own[np.flatnonzero(hit)[err <= voxel]] = True
        within += int(near_own.sum())
        rest = ~near_own
        if rest.any() and hit.any():
            hits_world = origin + t_hit[hit, None] * d_world[hit]
            dist, _ = cKDTree(hits_world).query(
                pts[rest] @ R.T + origin, distance_upper_bound=voxel * (1.0 + 1e-9)
            )
            within += int((dist <= voxel).sum())
    median, p95 = errors.quantile(0.5), errors.quantile(0.95)
    return {
        "scans": scans,
        "points": points,
        "every": every,
        "voxel_m": voxel,
        "share_within_voxel": within / points if points else None,
        "range_error_m": {
            "median": None if median is None else round(median, 4),
            "p95": None if p95 is None else round(p95, 4),
        },
        "miss_share": misses / points if points else None,
    }


def load_map(path: str | os.PathLike[str]) -> tuple[FloatArray, npt.NDArray[np.int32]]:
    """The triangles of a map to fly: a world file (``rmfcli map`` writes one; every solid of
    it) or a PLY/OBJ/STL mesh file, metres, in the recording's world frame.

    Raises:
        WorldError: a missing or unreadable file, a world file that is not valid or holds no
            mesh, a file that is no mesh.
    """
    from rmfcli.errors import WorldError
    from rmfcli.sim.mesh import world_mesh
    from rmfcli.sim.mesh_io import read_mesh_file
    from rmfcli.sim.world import MeshSolid
    from rmfcli.sim.world_file import WORLD_SUFFIXES, load_world_file

    p = Path(path)
    if p.suffix.lower() in WORLD_SUFFIXES:
        world = load_world_file(p)
        if not any(isinstance(o, MeshSolid) for o in world.obstacles):
            raise WorldError(
                f"{p}: the world holds no mesh; a map is a mesh world (`rmfcli map` writes one) "
                "or a PLY/OBJ/STL mesh file"
            )
        vertices, triangles = world_mesh(world)
    else:
        vertices, triangles = read_mesh_file(p)
    return np.asarray(vertices, dtype=np.float64), np.asarray(triangles, dtype=np.int32)


# -- the whole command ---------------------------------------------------------------------


def mesh_warnings(vmap: VoxelMap, mesh: MapMesh) -> list[str]:
    """What meshing did that the user should know: coarser voxels than asked, voxels left
    out around the route."""
    out = []
    if mesh.voxel_m != vmap.voxel_m:
        out.append(
            f"the mesh is made of {mesh.voxel_m:g} m voxels: {vmap.voxel_m:g} m ones give "
            "more triangles than a world file takes (docs/worlds.md); the fidelity is "
            f"measured at {mesh.voxel_m:g} m"
        )
    if mesh.cleared:
        out.append(
            f"{mesh.cleared} voxels within {CLEAR_RADIUS_M:g} m of the spawn or a waypoint "
            "are left out of the mesh (a world needs that clearance)"
        )
    return out


def map_recording(
    bag: Path,
    output: Path,
    *,
    voxel_m: float = 0.1,
    sor: Any = None,
    topics: tuple[str | None, str | None] = (None, None),
    waypoint_spacing: float = 3.0,
    waypoint_file: Path | None = None,
    fidelity_every: int = 1,
    use_cache: bool = True,
    poses_mode: str = "recorded",
    options: Any = None,
    workers: int | None = None,
    warn: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """``rmfcli map``: load a recording, map, mesh, measure and write the world; return the
    summary (the ``--json`` content). ``warn`` hears each warning as it comes; the SOR of the
    scans runs on ``workers`` cores (None: every one) and goes into the mask cache unless
    ``use_cache`` is False.

    Raises:
        BagError, ConfigError, WorldError: an unreadable recording, a bad setting, nothing
            to mesh.
    """
    from rmfcli.recording import load_recording
    from rmfcli.sor_cache import SorMasks
    from rmfcli.waypoint_file import read_waypoint_file

    warn = warn or (lambda _message: None)

    t0 = time.perf_counter()
    recording = load_recording(
        bag, cloud_topic=topics[0], pose_topic=topics[1], poses_mode=poses_mode, options=options
    )
    masks = SorMasks.of(recording, sor, cached=use_cache)
    try:
        if use_cache:
            masks.fill(workers)
        vmap = build_map(recording, masks, voxel_m)
        warnings = list(vmap.warnings)
        for warning in warnings:
            warn(warning)
        t_map = time.perf_counter()
        spawn, waypoints = default_route(vmap, waypoint_spacing)
        route = "along the recorded trajectory" if vmap.moves else "the spawn: a static sensor"
        if waypoint_file is not None:
            T0 = recording.T_world_sensor[0]
            waypoints = read_waypoint_file(waypoint_file) @ T0[:3, :3].T + T0[:3, 3]
            route = f"waypoint file {waypoint_file}"
        mesh = vmap.mesh(clear_of=np.vstack([spawn[None], waypoints]))
        warnings += mesh_warnings(vmap, mesh)
        for warning in warnings[len(vmap.warnings) :]:
            warn(warning)
        t_mesh = time.perf_counter()
        fidelity = map_fidelity(
            recording, masks, mesh.vertices, mesh.triangles, mesh.voxel_m, fidelity_every
        )
        t_fid = time.perf_counter()
        files = write_map(vmap, output, waypoints, spawn, mesh=mesh)
        t_end = time.perf_counter()
    finally:
        masks.save()
        recording.close()
    return {
        "source": str(bag),
        "note": recording.note,
        "cloud_topic": recording.cloud_topic,
        "pose_source": recording.pose_source,
        "static_sensor": vmap.static,
        "scans": len(recording.clouds),
        "scans_mapped": vmap.scans,
        "points": vmap.points,
        "points_dropped": vmap.points_dropped,
        "sor": None if sor is None else sor.to_dict(),
        "voxel_m": vmap.voxel_m,
        "voxels": vmap.voxels,
        "mesh": {
            "voxel_m": mesh.voxel_m,
            "voxels": mesh.voxels,
            "vertices": len(mesh.vertices),
            "triangles": len(mesh.triangles),
            "cleared_voxels": mesh.cleared,
        },
        "spawn": np.round(spawn, 4).tolist(),
        "waypoints": np.round(waypoints, 4).tolist(),
        "route": route,
        "fidelity": fidelity,
        "seconds": {
            "read_and_map": round(t_map - t0, 3),
            "mesh": round(t_mesh - t_map, 3),
            "fidelity": round(t_fid - t_mesh, 3),
            "write": round(t_end - t_fid, 3),
            "total": round(t_end - t0, 3),
        },
        "files": [str(p) for p in files],
        "warnings": warnings,
    }


__all__ = [
    "MAX_VOXEL_M",
    "MIN_VOXEL_M",
    "MapMesh",
    "VoxelMap",
    "build_map",
    "check_voxel_size",
    "default_route",
    "load_map",
    "map_fidelity",
    "map_file_names",
    "map_recording",
    "map_warnings",
    "mesh_warnings",
    "write_map",
]
