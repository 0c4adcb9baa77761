"""Collision-free waypoints: a route whose every straight leg keeps a clearance from all solids.

The tracking controller (SPEC §3, thesis §7.4) sees no LiDAR: it flies straight from waypoint
to waypoint. The thesis evaluates it in the worlds with its waypoints "placed collision-free"
(§7.5); ``collision_free_waypoints`` does that placement for any world. The route is the spawn
followed by the world's waypoints. A leg that passes closer than the clearance to a solid is
replaced by a detour through a few inserted waypoints:

1. a grid of cells over a box around the leg (spacing ``resolution_m``), a cell being free when
   its signed distance (``clearance.signed_distance``) leaves room for the clearance;
2. the shortest 26-connected path through free cells between the leg's ends (Dijkstra,
   ``scipy.sparse.csgraph``; deterministic);
3. line-of-sight shortcutting: from each kept point, jump to the farthest path point that a
   straight, checked leg reaches, so that a detour round one pillar costs one or two waypoints.
   Grid moves within ``COMFORT_BAND_M`` of the clearance cost extra, so the path keeps to the
   middle where there is room and the shortcuts have slack.

Each search tries a grid twice as coarse first (an eighth of the cells; it finds most
detours), then the fine one. When neither finds a path in the box, the box grows (twice the
margin, then the whole world, the grid coarsening to stay within ``max_cells``). Heights are bounded to ``max_climb_m`` above
the highest and below the lowest route point: detours never climb over the worlds' 8–10 m walls
(there is no ceiling) or dive under a floorless world.

**How a leg is checked.** Points every ``CHECK_STEP_M`` at most along the leg; the signed
distance is 1-Lipschitz, so between two samples i, i+1 a distance h apart it is at least
(d_i + d_{i+1} − h) / 2. A leg passes when that bound is ≥ the clearance everywhere: a leg of
the output provably keeps the clearance, not just at its samples.

All coordinates are metres, frame {w}.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from itertools import product

import numpy as np
import numpy.typing as npt

from rmfcli.errors import WorldError
from rmfcli.sim.clearance import obstacle_distance, signed_distance
from rmfcli.sim.mesh import world_extent
from rmfcli.sim.world import Obstacle, World

FloatArray = npt.NDArray[np.float64]

DEFAULT_CLEARANCE_M = 1.0
DEFAULT_RESOLUTION_M = 0.1
# Room round a blocked leg for the first search box; most detours (a pillar, a wall's end)
# fit in it, and a small box keeps the grid small.
DEFAULT_SEARCH_MARGIN_M = 2.0
DEFAULT_MAX_CLIMB_M = 2.0
# Bounds one search's grid (≈ 40 bytes a cell in the graph); the whole-world fallback coarsens.
DEFAULT_MAX_CELLS = 2_000_000
CHECK_STEP_M = 0.02
# Within this band beyond the clearance a grid move costs up to 1 + CROWDING_COST times its
# length (see _grid_path).
COMFORT_BAND_M = 0.5
CROWDING_COST = 3.0
COARSE_FACTOR = 2.0
# Signed distances are evaluated this many points at a time: box_distance holds (M, B, 3).
_SDF_CHUNK = 32_768
# Cells per side of the blocks that _grid_distance bounds before evaluating cell by cell.
_BLOCK = 4
# The 13 neighbour offsets with a positive first non-zero component: with their opposites,
# the 26-neighbourhood, each undirected edge once.
_HALF_OFFSETS = [
    off for off in product((-1, 0, 1), repeat=3) if next((c for c in off if c != 0), 0) > 0
]


class _Field:
    """Signed distance (metres) to a fixed set of solids, evaluated in chunks."""

    def __init__(self, obstacles: Sequence[Obstacle], floor_size: tuple[float, float] | None):
        self.obstacles = tuple(obstacles)
        self.floor_size = floor_size

    def __call__(self, points: FloatArray) -> FloatArray:
        """(M,) metres for (M, 3) points; +inf with no solid."""
        out = np.empty(len(points))
        for i in range(0, len(points), _SDF_CHUNK):
            out[i : i + _SDF_CHUNK] = signed_distance(
                points[i : i + _SDF_CHUNK], self.obstacles, self.floor_size
            )
        return out

    def near(self, center: FloatArray, radius_m: float) -> _Field:
        """The field of only the solids that can come within ``radius_m`` of ``center`` (3,).

        Exact inside that ball: a solid farther than ``radius_m`` from the centre is farther
        from every point of the ball than the distance the ball's points can need.
        """
        kept = [o for o in self.obstacles if float(obstacle_distance(center, o)[0]) <= radius_m]
        return _Field(kept, self.floor_size)


def leg_clearance_bounds(
    starts: npt.ArrayLike,
    ends: npt.ArrayLike,
    obstacles: Sequence[Obstacle],
    floor_size: tuple[float, float] | None = None,
    step_m: float = CHECK_STEP_M,
) -> FloatArray:
    """A lower bound (K,), metres, on the clearance of each straight leg from its solids.

    Args:
        starts, ends: (K, 3) leg end points, metres, {w}.
        obstacles, floor_size: the solids, as for ``clearance.signed_distance``.
        step_m: the largest spacing of the samples along a leg; the bound is within
            ``step_m / 2`` of the true smallest distance.

    Returns:
        (K,) metres; +inf with no solid; negative when a leg enters a solid.
    """
    return _leg_bounds(
        np.asarray(starts, dtype=np.float64).reshape(-1, 3),
        np.asarray(ends, dtype=np.float64).reshape(-1, 3),
        _Field(obstacles, floor_size),
        step_m,
    )


def route_leg_clearances(world: World, step_m: float = CHECK_STEP_M) -> FloatArray:
    """Lower bounds (M,), metres, on the clearance of each leg of spawn → waypoints."""
    route = _route(world)
    return leg_clearance_bounds(route[:-1], route[1:], world.obstacles, world.floor_size, step_m)


def _leg_bounds(starts: FloatArray, ends: FloatArray, field: _Field, step_m: float) -> FloatArray:
    if len(starts) == 0:
        return np.zeros(0)
    lengths = np.linalg.norm(ends - starts, axis=1)
    counts = np.maximum(2, np.ceil(lengths / step_m).astype(np.int64) + 1)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    leg = np.repeat(np.arange(len(starts)), counts)
    t = (np.arange(int(counts.sum())) - first[leg]) / (counts[leg] - 1)
    d = field(starts[leg] + t[:, None] * (ends - starts)[leg])
    if not np.isfinite(d).any():
        return np.full(len(starts), math.inf)
    # Pairs of neighbouring samples on one leg: the Lipschitz bound between them.
    spacing = lengths / (counts - 1)
    pair_leg = leg[:-1]
    same = leg[1:] == pair_leg
    pair = 0.5 * (d[:-1] + d[1:] - spacing[pair_leg])
    bounds = np.full(len(starts), math.inf)
    np.minimum.at(bounds, pair_leg[same], pair[same])
    return bounds


def _route(world: World) -> FloatArray:
    return np.vstack([np.asarray(world.spawn, dtype=np.float64)[None], world.waypoint_array()])


def _label(i: int) -> str:
    return "the spawn" if i == 0 else f"waypoints[{i - 1}]"


def _fmt(p: FloatArray) -> str:
    return "(" + ", ".join(f"{x:.2f}" for x in p) + ")"


def collision_free_waypoints(
    world: World,
    clearance_m: float = DEFAULT_CLEARANCE_M,
    *,
    resolution_m: float = DEFAULT_RESOLUTION_M,
    search_margin_m: float = DEFAULT_SEARCH_MARGIN_M,
    max_climb_m: float = DEFAULT_MAX_CLIMB_M,
    max_cells: int = DEFAULT_MAX_CELLS,
) -> World:
    """A copy of ``world`` whose waypoints keep ``clearance_m`` on every leg (see module doc).

    The result visits the original waypoints in order, each exactly as given, with waypoints
    inserted only into legs (spawn → first waypoint included) that pass too close to a solid.

    Args:
        world: the world; its spawn and waypoints must themselves keep ``clearance_m``.
        clearance_m: the smallest distance, metres, from any leg to any solid (the floor too).
        resolution_m: grid spacing of the detour search, metres.
        search_margin_m: room round a blocked leg for the first search box, metres.
        max_climb_m: how far, metres, a detour may rise above the highest route point or sink
            below the lowest (never below z = 0 over a floor).
        max_cells: the most grid cells one search may use; a larger box gets a coarser grid.

    Raises:
        WorldError: a route point closer than ``clearance_m`` to a solid, or a leg with no
            collision-free detour; the message names the points and what to change.
        ValueError: a non-positive clearance or resolution.
    """
    if not clearance_m > 0 or not resolution_m > 0:
        raise ValueError(
            f"clearance and resolution must be > 0 m, got {clearance_m} and {resolution_m}"
        )
    field = _Field(world.obstacles, world.floor_size)
    route = _route(world)
    name = world.source or world.name
    point_clearance = field(route)
    too_close = np.flatnonzero(point_clearance < clearance_m)
    if len(too_close):
        j = int(too_close[0])
        raise WorldError(
            f"{name}: {_label(j)} {_fmt(route[j])} is {point_clearance[j]:.2f} m from the "
            f"nearest solid, so no route past it keeps {clearance_m:g} m: lower the clearance "
            "or move the point"
        )
    z_lo = float(route[:, 2].min()) - max_climb_m
    if world.floor_size is not None:
        z_lo = max(z_lo, 0.0)
    z_hi = float(route[:, 2].max()) + max_climb_m
    if world.obstacles or world.floor_size is not None:
        ext_lo, ext_hi = world_extent(world)
    else:
        ext_lo, ext_hi = route.min(axis=0) - search_margin_m, route.max(axis=0) + search_margin_m
    bounds = (
        np.array([ext_lo[0], ext_lo[1], z_lo]),
        np.array([ext_hi[0], ext_hi[1], z_hi]),
    )

    clear = _leg_bounds(route[:-1], route[1:], field, CHECK_STEP_M) >= clearance_m
    waypoints: list[FloatArray] = []
    for i in range(len(route) - 1):
        a, b = route[i], route[i + 1]
        if not clear[i]:
            detour = _detour(
                a, b, field, bounds, clearance_m, resolution_m, search_margin_m, max_cells
            )
            if detour is None:
                raise WorldError(
                    f"{name}: no collision-free route from {_label(i)} {_fmt(a)} to "
                    f"{_label(i + 1)} {_fmt(b)} keeps {clearance_m:g} m from every solid "
                    f"(searched between z = {z_lo:.1f} and {z_hi:.1f} m): lower the clearance "
                    "or add a waypoint that leads round the obstacle"
                )
            waypoints += list(detour)
        waypoints.append(b)
    return replace(world, waypoints=tuple(_vec3(p) for p in waypoints))


def _vec3(p: FloatArray) -> tuple[float, float, float]:
    # Millimetres are plenty for a waypoint and keep reports readable; inserted points are
    # rounded before their legs are checked (_grid_path), so rounding cannot break a leg.
    return (round(float(p[0]), 3), round(float(p[1]), 3), round(float(p[2]), 3))


def _detour(
    a: FloatArray,
    b: FloatArray,
    field: _Field,
    bounds: tuple[FloatArray, FloatArray],
    clearance_m: float,
    resolution_m: float,
    margin_m: float,
    max_cells: int,
) -> list[FloatArray] | None:
    """Waypoints (each (3,)) strictly between ``a`` and ``b`` that make a clear route, or None."""
    tried: list[tuple[float, ...]] = []
    for margin in (margin_m, 2.0 * margin_m, math.inf):
        lo = np.maximum(np.minimum(a, b) - margin, bounds[0])
        hi = np.minimum(np.maximum(a, b) + margin, bounds[1])
        volume = float(np.prod(np.maximum(hi - lo, resolution_m)))
        finest = max(resolution_m, (volume / max_cells) ** (1.0 / 3.0))
        # A grid twice as coarse costs an eighth and finds most detours (round a pillar, over a
        # block); narrow passages need the fine one.
        for res in (COARSE_FACTOR * finest, finest):
            key = (*lo.round(6), *hi.round(6), round(res, 6))
            if key in tried:
                continue
            tried.append(key)
            path = _grid_path(a, b, lo, hi, res, field, clearance_m)
            kept = _shortcut(path, field, clearance_m) if path is not None else None
            if kept is not None:
                return list(kept[1:-1])
    return None


def _grid_path(
    a: FloatArray,
    b: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    res: float,
    field: _Field,
    clearance_m: float,
) -> FloatArray | None:
    """(P, 3) points a, grid cell centres …, b, or None when a and b are not connected."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    shape = tuple(int(n) for n in np.floor((hi - lo) / res).astype(np.int64) + 1)
    centre = 0.5 * (lo + hi)
    half_diag = 0.5 * float(np.linalg.norm(hi - lo))
    # Solids farther than this cannot change a decision below: the distances that matter are
    # below clearance + COMFORT_BAND_M, give or take a block's reach (< res · _BLOCK) in
    # _grid_distance.
    local = field.near(centre, half_diag + clearance_m + COMFORT_BAND_M + res * _BLOCK)
    # A move between neighbouring cells can pass nearer a solid than both its ends — at worst
    # by r − √(r² − (L/2)²) for ends at r and a move of L ≤ res·√3 — and the leg check is
    # conservative by half a sample spacing (and cells are rounded to 1 mm); free cells keep
    # enough extra for all three, so that
    # every move of the grid path passes the leg check and shortcutting cannot get stuck.
    need = math.sqrt((clearance_m + 0.5 * CHECK_STEP_M) ** 2 + 0.75 * res**2) + 1e-3
    dist = _grid_distance(local, lo, res, shape, need, clearance_m + COMFORT_BAND_M)
    free = dist >= need
    # Moves near the clearance cost more, so that the path keeps to the middle where there is
    # room: then the shortcut's straight legs have slack and few of them round an obstacle
    # (a path hugging a column at exactly the clearance needs a waypoint every ~0.4 m).
    crowding = np.clip((clearance_m + COMFORT_BAND_M - dist) / COMFORT_BAND_M, 0.0, 1.0)
    index = np.full(shape, -1, dtype=np.int64)
    index[free] = np.arange(int(free.sum()))
    n_free = int(free.sum())
    if n_free < 2:
        return None
    rows, cols, weights = [], [], []
    for off in _HALF_OFFSETS:
        src = tuple(slice(max(0, -o), n - max(0, o)) for o, n in zip(off, shape, strict=True))
        dst = tuple(slice(max(0, o), n - max(0, -o)) for o, n in zip(off, shape, strict=True))
        both = free[src] & free[dst]
        rows.append(index[src][both])
        cols.append(index[dst][both])
        length = res * math.sqrt(sum(o * o for o in off))
        penalty = 0.5 * (crowding[src][both] + crowding[dst][both])
        weights.append(length * (1.0 + CROWDING_COST * penalty))
    graph = coo_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
        shape=(n_free, n_free),
    ).tocsr()
    cell_xyz = lo + res * np.argwhere(free)
    start = _attach(a, cell_xyz, res, local, clearance_m)
    goal = _attach(b, cell_xyz, res, local, clearance_m)
    if start is None or goal is None:
        return None
    _, pred = dijkstra(graph, directed=False, indices=start, return_predecessors=True)
    if goal != start and pred[goal] < 0:
        return None
    chain = [goal]
    while chain[-1] != start:
        chain.append(int(pred[chain[-1]]))
    # Rounded as the output will be (_vec3), so that what the shortcut checks is what is kept.
    return np.vstack([a, cell_xyz[chain[::-1]].round(3), b])


def _grid_distance(
    field: _Field,
    lo: FloatArray,
    res: float,
    shape: tuple[int, ...],
    low_m: float,
    high_m: float,
) -> FloatArray:
    """Signed distances (shape) at the cells ``lo + res · index``: exact where they lie in
    [low_m, high_m], else only known to lie below ``low_m`` or above ``high_m``.

    Most of a search box is deep inside a wall or well clear of everything, and the path search
    needs no more there; the signed distance at the centre of a block of cells bounds every
    cell of the block (1-Lipschitz), so only the blocks near the band are evaluated cell by
    cell — a several-fold saving, the distances being the search's main cost.
    """
    k = _BLOCK
    blocks = tuple(-(-n // k) for n in shape)
    block_index = np.argwhere(np.ones(blocks, dtype=bool))
    centres = lo + res * (k * block_index + 0.5 * (k - 1))
    # From a block's centre to its farthest cell centre.
    reach = res * 0.5 * (k - 1) * math.sqrt(3.0)
    d_block = field(centres)
    out = np.empty(shape)
    refine = (d_block + reach >= low_m) & (d_block - reach <= high_m)
    # Outside the band a block's cells all get the bound that puts them on the right side.
    coarse = np.where(d_block + reach < low_m, d_block + reach, d_block - reach)
    fill = np.repeat(np.repeat(np.repeat(coarse.reshape(blocks), k, 0), k, 1), k, 2)
    out[...] = fill[: shape[0], : shape[1], : shape[2]]
    inner = np.argwhere(np.ones((k, k, k), dtype=bool))
    cells = (k * block_index[refine][:, None, :] + inner[None]).reshape(-1, 3)
    cells = cells[np.all(cells < np.array(shape), axis=1)]
    out[cells[:, 0], cells[:, 1], cells[:, 2]] = field(lo + res * cells)
    return out


def _attach(
    p: FloatArray, cell_xyz: FloatArray, res: float, field: _Field, clearance_m: float
) -> int | None:
    """The nearest free cell that a clear straight leg joins to ``p``, or None."""
    near = np.flatnonzero(np.abs(cell_xyz - p).max(axis=1) <= 2.0 * res)
    if len(near) == 0:
        return None
    # Nearest first; a stable sort breaks ties by cell index, so the choice is deterministic.
    near = near[np.argsort(np.linalg.norm(cell_xyz[near] - p, axis=1), kind="stable")]
    ok = _leg_bounds(np.repeat(p[None], len(near), axis=0), cell_xyz[near], field, CHECK_STEP_M)
    hits = np.flatnonzero(ok >= clearance_m)
    return int(near[hits[0]]) if len(hits) else None


def _shortcut(path: FloatArray, field: _Field, clearance_m: float) -> FloatArray | None:
    """The points of ``path`` (P, 3) that greedy line of sight keeps: from each kept point, the
    farthest later point a clear leg reaches. None if some point reaches not even the next."""
    kept = [0]
    while kept[-1] < len(path) - 1:
        i = kept[-1]
        later = np.arange(i + 1, len(path))
        ok = _leg_bounds(
            np.repeat(path[i][None], len(later), axis=0), path[later], field, CHECK_STEP_M
        )
        reach = np.flatnonzero(ok >= clearance_m)
        if len(reach) == 0:
            return None
        kept.append(int(later[reach[-1]]))
    return path[kept]
