"""A privileged expert for confined worlds: shortest paths on a voxel grid of the known world.

The LiDAR-only vortex field (``rmfcli.controllers``) cannot fly a tunnel with a roof, a
doorway in a wall or a mine: it sees eight sectors and slides around what it sees. This
expert knows the world's geometry instead. It is for labelling only (DAgger-style): the
environment calls it on the true state at every step, the learned policy never sees it.

Three parts, all in metres, frame {w}, z up:

* ``PassageGrid`` — a voxel grid over the world. Each cell keeps its clearance (the signed
  distance from its centre to the nearest solid, ``clearance.world_distance``, clipped at
  ``CLEARANCE_CAP_M``); a cell is free when the clearance is at least the margin.
* ``CostToGo`` — Dijkstra from one goal over the free cells (26-connectivity), with edges
  that cost more near walls, so paths keep to the middle of passages.
* ``PrivilegedExpert`` — follows the path to the current waypoint: a carrot ~1.2 m ahead on
  it, a desired velocity towards the carrot, and a velocity-tracking acceleration law. Its
  output is the policy's action, a ∈ [−1, 1]³ m/s² in {w} (the low-level controller
  compensates gravity, so a = 0 hovers).

Only ``clearance.world_distance`` touches the geometry, so any solid it can measure (boxes,
cylinders, pyramids, triangle meshes) is planned around.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from rmfcli.sim.clearance import world_distance
from rmfcli.sim.mesh import world_extent
from rmfcli.sim.world import World

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

DEFAULT_RESOLUTION_M = 0.2
# A centre 0.45 m from every solid leaves 0.23 m for tracking error around the RMF's 0.218 m
# half-diagonal (clearance.RMF_CLEARANCE_M), and a 1.2 m doorway still has a 0.3 m wide slot.
DEFAULT_MARGIN_M = 0.45
# The grid reaches this far beyond the world's extent sideways (and below it without a floor),
# so a path can go round an obstacle standing at the edge.
BOUNDS_PAD_M = 1.0
# Clearance is exact up to here and clipped above it: farther from a wall no path cares.
CLEARANCE_CAP_M = 2.0
# k of the wall penalty: a metre of path with clearance c costs 1 + k·(1/c − 1/CLEARANCE_CAP_M),
# so 1.75 at 0.5 m from a wall, 1.25 at 1 m, 1 in the open (``PassageGrid._graph``).
WALL_COST_M = 0.5
# world_distance is evaluated this many points at a time, to bound its (M, solids, 3) temporaries.
CHUNK_POINTS = 50_000
# The grid is evaluated in cubes of this many cells a side; each cube asks only the solids
# that can be nearest to one of its cells (see ``_clearance_field``).
TILE_CELLS = 8
# Cost-to-go fields kept per grid (12 bytes a free cell each), the least recently used dropped.
COST_CACHE_SIZE = 16

# The 26 neighbours of a cell (index offsets).
_NEIGHBOURS = np.array(
    [
        (i, j, k)
        for i in (-1, 0, 1)
        for j in (-1, 0, 1)
        for k in (-1, 0, 1)
        if (i, j, k) != (0, 0, 0)
    ]
)


def _grid_bounds(world: World, resolution_m: float) -> tuple[FloatArray, FloatArray]:
    """(lo, hi) of the grid, metres, {w}: the extent padded sideways, cut at the floor and at
    the extent's top (nothing is gained by flying above everything, and a roofed tunnel would
    otherwise get a path over its roof)."""
    extent_lo, extent_hi = world_extent(world)
    lo = extent_lo - BOUNDS_PAD_M
    hi = extent_hi + BOUNDS_PAD_M
    if world.floor_size is not None:
        lo[2] = 0.0
    hi[2] = max(float(extent_hi[2]), lo[2] + resolution_m)
    return lo, hi


def _world_parts(world: World) -> list[World]:
    """``world`` as one-solid worlds (every obstacle, then the floor), for per-tile culling."""
    parts = [World(name=world.name, obstacles=(o,), floor_size=None) for o in world.obstacles]
    if world.floor_size is not None:
        parts.append(World(name=world.name, obstacles=(), floor_size=world.floor_size))
    return parts


def _distance_chunked(points: FloatArray, world: World) -> FloatArray:
    out = np.empty(len(points))
    for start in range(0, len(points), CHUNK_POINTS):
        out[start : start + CHUNK_POINTS] = world_distance(
            points[start : start + CHUNK_POINTS], world
        )
    return out


def _clearance_field(
    world: World, origin: FloatArray, shape: tuple[int, int, int], resolution_m: float, cap: float
) -> npt.NDArray[np.float32]:
    """min(signed distance, ``cap``) at every cell centre, (nx, ny, nz) float32, metres.

    Evaluating every solid at every cell is the cost (1.3 M cells × 35 boxes ≈ 10 s on one
    core), and most pairs cannot matter. The grid is cut into cubes of ``TILE_CELLS``³ cells;
    each solid is measured once from each cube's centre c, and since a distance changes by at
    most the distance moved, solid j can be the nearest (or nearer than ``cap``) to a cell of
    the cube only when d_j(c) − r ≤ min(min_k d_k(c) + r, cap), r the cube's half-diagonal.
    Cubes that share the same set of such solids are evaluated together against a world of
    just those. The result is exact (given a true distance from ``world_distance``).
    """
    T = TILE_CELLS
    n = np.asarray(shape)
    tiles = -(-n // T)
    tile_ijk = np.stack(
        np.meshgrid(*(np.arange(t) for t in tiles), indexing="ij"), axis=-1
    ).reshape(-1, 3)
    tile_centres = origin + (tile_ijk * T + 0.5 * T) * resolution_m
    radius = 0.5 * (T - 1) * resolution_m * math.sqrt(3.0)
    parts = _world_parts(world)
    n_tiles = len(tile_ijk)
    values = np.full((n_tiles, T**3), cap, dtype=np.float32)
    if parts:
        d_part = np.stack([world_distance(tile_centres, w) for w in parts], axis=1)
        bound = np.minimum(d_part.min(axis=1) + radius, cap)
        relevant = d_part - radius <= bound[:, None]
        keys, group_of_tile = np.unique(np.packbits(relevant, axis=1), axis=0, return_inverse=True)
        offsets = np.stack(np.meshgrid(*(np.arange(T),) * 3, indexing="ij"), axis=-1).reshape(-1, 3)
        for g in range(len(keys)):
            members = np.flatnonzero(group_of_tile.ravel() == g)
            which = np.flatnonzero(relevant[members[0]])
            if not len(which):
                continue
            obstacles = tuple(o for w in (parts[j] for j in which) for o in w.obstacles)
            floor = next((parts[j].floor_size for j in which if parts[j].floor_size), None)
            sub = World(name=world.name, obstacles=obstacles, floor_size=floor)
            cells = tile_ijk[members][:, None, :] * T + offsets[None, :, :]
            inside = np.all(cells < n, axis=-1)
            pts = origin + (cells[inside] + 0.5) * resolution_m
            block = values[members]
            block[inside] = np.minimum(_distance_chunked(pts, sub), cap)
            values[members] = block
    full = values.reshape(*tiles, T, T, T).transpose(0, 3, 1, 4, 2, 5).reshape(tiles * T)
    return np.ascontiguousarray(full[: shape[0], : shape[1], : shape[2]])


@dataclass(frozen=True, eq=False)
class PassageGrid:
    """A voxel grid of the known world: clearance per cell and which cells the RMF may use.

    Cell (i, j, k) is the cube [origin + (i, j, k)·res, origin + (i+1, j+1, k+1)·res), its
    centre origin + (i + ½, j + ½, k + ½)·res. Build it with ``PassageGrid.build``. The free
    cells are the nodes of the path graph, numbered in C order of the grid.

    Attributes:
        origin: (3,) float64, metres, {w}, the lower corner of cell (0, 0, 0).
        resolution_m: side of a cell, metres.
        margin_m: a cell is free when its clearance is at least this, metres.
        clearance: (nx, ny, nz) float32, metres, signed distance from each centre to the nearest
            solid (negative inside), clipped at ``CLEARANCE_CAP_M`` (or just above the margin).
        free: (nx, ny, nz) bool, clearance ≥ margin_m.
    """

    origin: FloatArray
    resolution_m: float
    margin_m: float
    clearance: npt.NDArray[np.float32]
    free: npt.NDArray[np.bool_]
    # Flat cell index → node (−1 where blocked), node → flat cell index, and lazily built parts
    # (the graph, the nearest-free-cell table, cost-to-go fields).
    _node_of: npt.NDArray[np.int32] = field(init=False, repr=False)
    _flat_of_node: IntArray = field(init=False, repr=False)
    # Plain floats and ints for the per-call scalar paths (numpy scalars cost µs each).
    _origin_tuple: tuple[float, float, float] = field(init=False, repr=False)
    _shape_tuple: tuple[int, int, int] = field(init=False, repr=False)
    _cache: dict[str, Any] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("origin", "clearance", "free"):
            arr = np.array(getattr(self, name), copy=True, order="C")
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        if self.free.shape != self.clearance.shape or self.free.ndim != 3:
            raise ValueError("free and clearance must be (nx, ny, nz) arrays of one shape")
        node_of = np.full(self.free.size, -1, dtype=np.int32)
        flat_of_node = np.flatnonzero(self.free.ravel())
        node_of[flat_of_node] = np.arange(len(flat_of_node), dtype=np.int32)
        node_of.flags.writeable = False
        flat_of_node.flags.writeable = False
        object.__setattr__(self, "_node_of", node_of)
        object.__setattr__(self, "_flat_of_node", flat_of_node)
        object.__setattr__(self, "_origin_tuple", tuple(float(x) for x in self.origin))
        object.__setattr__(self, "_shape_tuple", tuple(int(x) for x in self.free.shape))

    # ------------------------------------------------------------------------------ building
    @classmethod
    def build(
        cls,
        world: World,
        resolution_m: float = DEFAULT_RESOLUTION_M,
        margin_m: float = DEFAULT_MARGIN_M,
        bounds: tuple[npt.ArrayLike, npt.ArrayLike] | None = None,
    ) -> PassageGrid:
        """The grid of ``world``.

        Args:
            world: its solids are measured with ``clearance.world_distance`` only.
            resolution_m: cell side, metres.
            margin_m: the clearance a free cell needs, metres.
            bounds: (lo, hi) corners, metres, {w}; by default the world's extent padded by
                ``BOUNDS_PAD_M`` sideways (and downwards without a floor), from z = 0 with a
                floor, up to the extent's top.

        Raises:
            ValueError: for a non-positive resolution, a negative margin or empty bounds.
        """
        if not resolution_m > 0:
            raise ValueError(f"resolution_m must be > 0, got {resolution_m}")
        if not margin_m >= 0:
            raise ValueError(f"margin_m must be ≥ 0, got {margin_m}")
        if bounds is None:
            lo, hi = _grid_bounds(world, resolution_m)
        else:
            lo = np.asarray(bounds[0], dtype=np.float64).reshape(3)
            hi = np.asarray(bounds[1], dtype=np.float64).reshape(3)
        if not np.all(hi > lo):
            raise ValueError(f"bounds must have hi > lo on every axis, got lo={lo}, hi={hi}")
        n = np.maximum(np.ceil((hi - lo) / resolution_m - 1e-9), 1).astype(int)
        shape = (int(n[0]), int(n[1]), int(n[2]))
        clearance = _clearance_field(world, lo, shape, resolution_m, _cap(margin_m, resolution_m))
        return cls(lo, float(resolution_m), float(margin_m), clearance, clearance >= margin_m)

    # ------------------------------------------------------------------------------ cells
    @property
    def shape(self) -> tuple[int, int, int]:
        return self._shape_tuple

    @property
    def free_count(self) -> int:
        return len(self._flat_of_node)

    def cell_index(self, points: npt.ArrayLike) -> IntArray:
        """(M, 3) int64 index of the cell holding each of ``points`` (M, 3), {w}; points outside
        the grid get the nearest cell on its boundary."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        idx = np.floor((p - self.origin) / self.resolution_m).astype(np.int64)
        return np.clip(idx, 0, np.asarray(self.shape) - 1)

    def cell_center(self, index: npt.ArrayLike) -> FloatArray:
        """(M, 3) centres, metres, {w}, of the cells ``index`` (M, 3)."""
        i = np.asarray(index, dtype=np.float64).reshape(-1, 3)
        return np.asarray(self.origin + (i + 0.5) * self.resolution_m)

    def clearance_at(self, points: npt.ArrayLike) -> npt.NDArray[np.float32]:
        """(M,) clearance, metres, of the cell holding each of ``points`` (M, 3), {w}."""
        i = self.cell_index(points)
        return np.asarray(self.clearance[i[:, 0], i[:, 1], i[:, 2]])

    def is_free(self, points: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """(M,) whether the cell holding each of ``points`` (M, 3), {w}, is free."""
        i = self.cell_index(points)
        return np.asarray(self.free[i[:, 0], i[:, 1], i[:, 2]])

    def _flat_at(self, point: Sequence[float]) -> int:
        """Flat index of the (clamped) cell holding one point: the per-call path, in floats."""
        ox, oy, oz = self._origin_tuple
        nx, ny, nz = self.shape
        r = self.resolution_m
        i = min(max(math.floor((point[0] - ox) / r), 0), nx - 1)
        j = min(max(math.floor((point[1] - oy) / r), 0), ny - 1)
        k = min(max(math.floor((point[2] - oz) / r), 0), nz - 1)
        return (i * ny + j) * nz + k

    def _clearance_at_point(self, point: Sequence[float]) -> float:
        return float(self.clearance.reshape(-1)[self._flat_at(point)])

    def _center_of_flat(self, flat: int) -> FloatArray:
        ox, oy, oz = self._origin_tuple
        _, ny, nz = self.shape
        i, rest = divmod(flat, ny * nz)
        j, k = divmod(rest, nz)
        r = self.resolution_m
        return np.array([ox + (i + 0.5) * r, oy + (j + 0.5) * r, oz + (k + 0.5) * r])

    def _nearest_free_flat(self) -> IntArray:
        """(nx·ny·nz,) for every cell the flat index of the nearest free cell (itself if free).

        One Euclidean distance transform, made on first use: only an RMF that strays out of
        the free set, or a goal inside the margin, needs it.
        """
        if "nearest" not in self._cache:
            if self.free_count == 0:
                raise ValueError("the grid has no free cell: lower margin_m or widen the bounds")
            idx = ndimage.distance_transform_edt(
                ~self.free, return_distances=False, return_indices=True
            )
            flat = np.ravel_multi_index(tuple(idx.reshape(3, -1)), self.shape)
            self._cache["nearest"] = np.asarray(flat, dtype=np.int64)
        return self._cache["nearest"]

    def free_node_at(self, point: Sequence[float]) -> tuple[int, bool]:
        """The graph node for ``point`` (3,), {w}: its own cell when free, else the nearest free
        cell; and whether its own cell was free."""
        flat = self._flat_at(point)
        node = int(self._node_of[flat])
        if node >= 0:
            return node, True
        return int(self._node_of[self._nearest_free_flat()[flat]]), False

    def node_center(self, node: int) -> FloatArray:
        """(3,) centre, metres, {w}, of graph node ``node``."""
        return self._center_of_flat(int(self._flat_of_node[node]))

    def line_of_sight(self, a: npt.ArrayLike, b: npt.ArrayLike, min_clearance_m: float) -> bool:
        """True when the segment from ``a`` to ``b`` (3,), {w}, stays in cells whose clearance
        is at least ``min_clearance_m``; sampled every half cell."""
        a = np.asarray(a, dtype=np.float64)
        b = np.asarray(b, dtype=np.float64)
        steps = max(2, math.ceil(2.0 * float(np.linalg.norm(b - a)) / self.resolution_m) + 1)
        t = np.linspace(0.0, 1.0, steps)[:, None]
        return bool(self.clearance_at(a + t * (b - a)).min() >= min_clearance_m)

    # ------------------------------------------------------------------------------ paths
    def _graph(self) -> sparse.csr_matrix:
        """The free cells' 26-neighbour graph, both directions of every edge, as CSR.

        Edge weight = length · (1 + π_a + π_b), π = ½k·(1/c − 1/c_cap)₊ the wall penalty of each
        end (k = ``WALL_COST_M``, c the cell's clearance, c_cap the clipping cap): one per metre
        in the open, growing as 1/c near a wall, so of two routes the one through the middle of
        a passage wins, and a detour for clearance pays only where clearance is scarce. The
        weight is symmetric, so one directed search from the goal gives the cost-to-go.

        Every row holds exactly 26 entries: a neighbour that is blocked or off the grid is a
        self-loop, which no search can take. Fixed-width rows need no COO sort and no mask, and
        are filled a block of nodes at a time in buffers that stay in cache (a 26-pass column
        fill of the whole array was 4× slower). Built on first use and kept: 26 × 12 bytes a
        free cell (0.3 GB for 10⁶).
        """
        if "graph" not in self._cache:
            _, ny, nz = self.shape
            # One cell of blocked padding: a neighbour off the grid reads "blocked", no bounds test.
            node_pad = np.pad(self._node_of.reshape(self.shape), 1, constant_values=-1).ravel()
            flat_pad = np.flatnonzero(node_pad >= 0)
            n = len(flat_pad)
            c = np.maximum(self.clearance.ravel()[self._flat_of_node].astype(np.float64), 1e-3)
            cap = _cap(self.margin_m, self.resolution_m)
            penalty = 0.5 * WALL_COST_M * np.maximum(1.0 / c - 1.0 / cap, 0.0)
            d = _NEIGHBOURS
            offsets = ((d[:, 0] * (ny + 2) + d[:, 1]) * (nz + 2) + d[:, 2]).tolist()
            lengths = self.resolution_m * np.sqrt(np.abs(d).sum(axis=1))[:, None]
            width = len(d)
            indices = np.empty((n, width), dtype=np.int32)
            data = np.empty((n, width))
            block = 8192
            nb = np.empty((width, block), dtype=np.int32)
            wt = np.empty((width, block))
            for start in range(0, n, block):
                stop = min(n, start + block)
                m = stop - start
                here = flat_pad[start:stop]
                for col, offset in enumerate(offsets):
                    np.take(node_pad, here + offset, out=nb[col, :m])
                own = np.arange(start, stop, dtype=np.int32)
                np.copyto(nb[:, :m], own, where=nb[:, :m] < 0)
                np.take(penalty, nb[:, :m], out=wt[:, :m])
                wt[:, :m] += penalty[start:stop] + 1.0
                wt[:, :m] *= lengths
                indices[start:stop] = nb[:, :m].T
                data[start:stop] = wt[:, :m].T
            index_type = np.int32 if n * width < 2**31 else np.int64
            indptr = np.arange(0, n * width + 1, width, dtype=index_type)
            self._cache["graph"] = sparse.csr_matrix(
                (data.ravel(), indices.ravel().astype(index_type, copy=False), indptr),
                shape=(n, n),
            )
        return self._cache["graph"]

    def cost_to_go(self, goal_xyz: npt.ArrayLike) -> CostToGo:
        """Cost-to-go to ``goal_xyz`` (3,), metres, {w}, from every free cell.

        Dijkstra (``scipy.sparse.csgraph.dijkstra``) from the goal's cell over ``_graph``; a
        goal outside the free set starts from the nearest free cell. Results are cached per
        goal cell (the ``COST_CACHE_SIZE`` most recently used).

        Raises:
            ValueError: when the grid has no free cell.
        """
        goal = np.asarray(goal_xyz, dtype=np.float64).reshape(3)
        node, _ = self.free_node_at(goal.tolist())
        cache: OrderedDict[int, CostToGo] = self._cache.setdefault("cost", OrderedDict())
        if node in cache:
            cache.move_to_end(node)
            hit = cache[node]
            return hit if np.array_equal(hit.goal_xyz, goal) else replace(hit, goal_xyz=goal)
        dist, pred = csgraph.dijkstra(
            self._graph(), directed=True, indices=node, return_predecessors=True
        )
        result = CostToGo(self, goal, node, dist, pred.astype(np.int32))
        cache[node] = result
        while len(cache) > COST_CACHE_SIZE:
            cache.popitem(last=False)
        return result


def _cap(margin_m: float, resolution_m: float) -> float:
    """The clearance cap: above the margin, or clipping would turn free cells into blocked ones."""
    return max(CLEARANCE_CAP_M, margin_m + resolution_m)


@dataclass(frozen=True, eq=False)
class CostToGo:
    """Dijkstra from one goal over a ``PassageGrid``'s free cells.

    Attributes:
        grid: the grid it was computed on.
        goal_xyz: (3,) the goal asked for, metres, {w}.
        goal_node: the free cell the search started from (the goal's, or the nearest free one).
        cost: (free_count,) float64 cost-to-go of every free cell in penalised metres (metres
            of path weighted by the wall penalty, ``PassageGrid._graph``); inf where the goal
            cannot be reached.
        next_node: (free_count,) int32, the next cell towards the goal; negative at the goal
            and where it cannot be reached.
    """

    grid: PassageGrid
    goal_xyz: FloatArray
    goal_node: int
    cost: FloatArray
    next_node: npt.NDArray[np.int32]

    def cost_at(self, points: npt.ArrayLike) -> FloatArray:
        """(M,) cost-to-go of the cell holding each of ``points`` (M, 3), {w}; inf where the
        cell is not free or the goal cannot be reached from it."""
        g = self.grid
        idx = g.cell_index(points)
        node = g._node_of[np.ravel_multi_index(tuple(idx.T), g.shape)]
        return np.where(node >= 0, self.cost[np.maximum(node, 0)], np.inf)

    def path(self, start_xyz: npt.ArrayLike, max_length_m: float = math.inf) -> FloatArray:
        """(K, 3) cell centres, metres, {w}, from the start's (nearest free) cell along the
        shortest path towards the goal cell, until ``max_length_m`` of path is covered.

        Empty when the goal cannot be reached from the start.
        """
        g = self.grid
        node, _ = g.free_node_at(np.asarray(start_xyz, dtype=np.float64).reshape(3).tolist())
        if not self.cost[node] < math.inf:
            return np.zeros((0, 3))
        centre = g.node_center(node)
        points = [centre]
        length = 0.0
        # A walk of a few cells per call; the whole path (max_length_m = inf) only in tests.
        while length < max_length_m:
            node = int(self.next_node[node])
            if node < 0:
                break
            following = g.node_center(node)
            length += math.dist(following, centre)
            centre = following
            points.append(centre)
        return np.stack(points)


@dataclass(frozen=True)
class ExpertGains:
    """Gains of the privileged expert.

    Attributes:
        max_speed_mps: cap on the desired speed, m/s (at a_max = 1 m/s² it stops in 0.5 m).
        lookahead_m: path length from the RMF's cell to the carrot.
        position: desired speed per metre to the last waypoint, 1/s (the stop: 0.8/s needs at
            most 0.8 m/s² of braking, within a_max = 1 m/s²).
        velocity: acceleration per m/s of velocity error, 1/s.
        slow_clearance_m / fast_clearance_m: the speed cap falls linearly from full at
            fast_clearance_m to ``min_speed_fraction`` of it at slow_clearance_m of clearance
            (a doorway is flown slowly, so the tracking error stays small there).
        min_speed_fraction: the lowest speed cap, as a fraction of ``max_speed_mps``.
        sight_clearance_m: a straight line to the carrot or the waypoint must keep this clearance
            (or that of its ends, when lower) at every cell it crosses.
        push: desired speed per metre towards the nearest free cell when the RMF is outside the
            free set, 1/s.
    """

    max_speed_mps: float = 1.0
    lookahead_m: float = 1.2
    position: float = 0.8
    velocity: float = 2.0
    slow_clearance_m: float = 0.3
    fast_clearance_m: float = 1.0
    min_speed_fraction: float = 0.3
    sight_clearance_m: float = 0.3
    push: float = 1.0


class PrivilegedExpert:
    """Follows the grid's shortest path through the episode's waypoints.

    It knows the world (never the LiDAR) and is meant to label a learner's states. One call of
    ``action`` costs tens of microseconds once the waypoint's cost-to-go exists; the first call
    for a waypoint runs its Dijkstra search (``prepare`` runs them all up front).
    """

    def __init__(
        self,
        world: World | PassageGrid,
        waypoints: npt.ArrayLike,
        gains: ExpertGains | None = None,
    ) -> None:
        """Args:
        world: the world (a ``PassageGrid`` is built with the defaults) or a ready grid.
        waypoints: (M, 3) metres, {w}, visited in order; the last is the goal.
        gains: the tracking law's gains.
        """
        self.grid = world if isinstance(world, PassageGrid) else PassageGrid.build(world)
        self.waypoints = np.asarray(waypoints, dtype=np.float64).reshape(-1, 3)
        if len(self.waypoints) == 0:
            raise ValueError("the expert needs at least one waypoint")
        self.gains = gains or ExpertGains()
        self._cost: dict[int, CostToGo] = {}

    def reset(self) -> None:
        """Stateless between calls; cost-to-go fields are kept (the waypoints do not change)."""

    def prepare(self) -> None:
        """Runs the Dijkstra search of every waypoint now instead of at its first call."""
        for i in range(len(self.waypoints)):
            self._cost_to_go(i)

    def _cost_to_go(self, index: int) -> CostToGo:
        if index not in self._cost:
            self._cost[index] = self.grid.cost_to_go(self.waypoints[index])
        return self._cost[index]

    def _index(self, waypoint_index: int) -> int:
        return min(max(int(waypoint_index), 0), len(self.waypoints) - 1)

    def carrot(self, position: npt.ArrayLike, waypoint_index: int) -> FloatArray:
        """(3,) the point the RMF steers to, metres, {w} (see ``action``)."""
        return self._plan(np.asarray(position, dtype=np.float64).reshape(3), waypoint_index)[0]

    def _plan(
        self, p: FloatArray, waypoint_index: int
    ) -> tuple[FloatArray, FloatArray | None, float]:
        """The carrot; the nearest free cell's centre when the RMF is outside the free set (else
        None); the clearance of the RMF's cell, metres."""
        g, gains = self.grid, self.gains
        index = self._index(waypoint_index)
        target = self.waypoints[index]
        ctg = self._cost_to_go(index)
        here = p.tolist()
        node, own_free = g.free_node_at(here)
        outside = None if own_free else g.node_center(node)
        c_here = g._clearance_at_point(here)
        if not ctg.cost[node] < math.inf:
            # The goal lies in another part of the free set: nothing better than a straight line.
            return target, outside, c_here
        # Straight to the waypoint when it is near and nothing stands between. A line may not
        # pass closer to a wall than sight_clearance_m, or than its own ends are.
        if math.dist(here, target.tolist()) <= gains.lookahead_m:
            c_goal = g._clearance_at_point(target.tolist())
            if g.line_of_sight(p, target, min(gains.sight_clearance_m, c_here, c_goal)):
                return target, outside, c_here
        chain = ctg.path(p, gains.lookahead_m)
        # The farthest chain point in sight: the chord of a bend that would clip the corner is
        # replaced by a nearer one (the first point, the RMF's own cell, is the last resort).
        for point in chain[:0:-1][:3]:
            c_end = g._clearance_at_point(point.tolist())
            if g.line_of_sight(p, point, min(gains.sight_clearance_m, c_here, c_end)):
                return point, outside, c_here
        return chain[min(1, len(chain) - 1)], outside, c_here

    def action(
        self, position: npt.ArrayLike, velocity: npt.ArrayLike, waypoint_index: int
    ) -> npt.NDArray[np.float32]:
        """Commanded acceleration, (3,) float32 in [−1, 1], m/s², {w}, for the true state.

        Desired velocity: towards the carrot (the point ``lookahead_m`` ahead on the shortest
        path to waypoint ``waypoint_index``, or the waypoint itself when it is nearer and in
        sight), at up to ``max_speed_mps``, slower where clearance is small, and slowing to a
        stop at the last waypoint; plus a push back into the free set when the RMF is outside
        it. Then a = velocity·(v_des − v), clipped per axis (a = 0 holds a hover: the low-level
        controller compensates gravity).

        Args:
            position: (3,) metres, {w}.
            velocity: (3,) m/s, {w}.
            waypoint_index: the current waypoint (the environment's ``info["waypoint_index"]``).
        """
        gains = self.gains
        p = np.asarray(position, dtype=np.float64).reshape(3)
        v = np.asarray(velocity, dtype=np.float64).reshape(3)
        carrot, outside, c_here = self._plan(p, waypoint_index)
        span = gains.fast_clearance_m - gains.slow_clearance_m
        fraction = (c_here - gains.slow_clearance_m) / span if span > 0 else 1.0
        speed = gains.max_speed_mps * min(max(fraction, gains.min_speed_fraction), 1.0)
        index = self._index(waypoint_index)
        # Only the last waypoint is stopped at; the others are flown through at speed.
        if index == len(self.waypoints) - 1:
            speed = min(
                speed, gains.position * math.dist(self.waypoints[index].tolist(), p.tolist())
            )
        offset = carrot - p
        dist = math.sqrt(float(offset @ offset))
        v_des = offset * (speed / dist) if dist > 1e-6 else np.zeros(3)
        if outside is not None:
            v_des = v_des + gains.push * (outside - p)
        return np.clip(gains.velocity * (v_des - v), -1.0, 1.0).astype(np.float32)
