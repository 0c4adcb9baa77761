#!/usr/bin/env python3
"""Write the seven evaluation worlds of SPEC §7 (thesis §7.2, Figs 7.3–7.9) as bundled YAML.

Usage: .venv/bin/python scripts/make_worlds.py [--out rmfcli/worlds] [--check]

Deterministic: the same code writes the same files (random obstacles come from fixed seeds).
The thesis gives only lengths and widths, so the layouts are this project's (docs/worlds.md):

- passages are polygons of free space walled by boxes 0.3 m thick, ≥ 8 m tall, sunk
  ``FLOOR_SINK_M`` into a floor that covers everything, the world centred on the origin;
- waypoints lie on the passage centreline every 2–5 m (none inside a fork's junction, which
  is what the y-paths test), the spawn on the first of them;
- obstacles are placed at random but never closer than ``GAP_M`` to a wall or to each other
  (so there is always a way round) nor closer than ``WAYPOINT_CLEAR_M`` to a waypoint; they may
  stand on the straight line between two waypoints, since avoiding them is the point.

``--check`` writes nothing and fails when a bundled file differs from what would be written.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rmfcli.sim.clearance import signed_distance
from rmfcli.sim.world import FLOOR_SINK_M, Box, Cylinder, Obstacle, named_shape
from rmfcli.sim.world_file import format_world_yaml, parse_world

WALL_THICKNESS_M = 0.3
WALL_HEIGHT_LOW_M = 8.0  # worlds flown at z = 3
WALL_HEIGHT_HIGH_M = 10.0  # worlds with waypoints up to z = 6
FLOOR_MARGIN_M = 1.0
GAP_M = 1.5  # free space kept between obstacles, and between an obstacle and a wall
WAYPOINT_CLEAR_M = 1.2  # obstacle to waypoint, 3-D
PATH_CLEAR_M = 0.5  # the waypoint path of the obstacle-free worlds, sampled every 0.1 m
TALL_M = 10.0

Point = tuple[float, float]


# --- geometry helpers -----------------------------------------------------------------------


def _unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(v / np.linalg.norm(v))


def _left(d: np.ndarray) -> np.ndarray:
    return np.array([-d[1], d[0]])


def _intersect(p: np.ndarray, d: np.ndarray, q: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Intersection of the lines p + s·d and q + t·e (parallel lines: the midpoint of p, q)."""
    m = np.column_stack([d, -e])
    if abs(np.linalg.det(m)) < 1e-9:
        return np.asarray(0.5 * (p + q))
    s, _ = np.linalg.solve(m, q - p)
    return np.asarray(p + s * d)


def passage_polygon(centreline: Sequence[Point], widths: Sequence[float]) -> np.ndarray:
    """CCW polygon (N, 2) of a passage along ``centreline`` with one width per segment."""
    c = np.asarray(centreline, dtype=np.float64)
    if len(widths) != len(c) - 1:
        raise ValueError("one width per centreline segment")
    dirs = [_unit(c[i + 1] - c[i]) for i in range(len(c) - 1)]
    sides = []
    for sign in (-1.0, 1.0):  # right, then left
        pts = [c[0] + sign * 0.5 * widths[0] * _left(dirs[0])]
        for i in range(1, len(c) - 1):
            p = c[i] + sign * 0.5 * widths[i - 1] * _left(dirs[i - 1])
            q = c[i] + sign * 0.5 * widths[i] * _left(dirs[i])
            pts.append(_intersect(p, dirs[i - 1], q, dirs[i]))
        pts.append(c[-1] + sign * 0.5 * widths[-1] * _left(dirs[-1]))
        sides.append(pts)
    return np.array(sides[0] + sides[1][::-1])


def fork_polygon(
    trunk: tuple[Point, Point],
    left_end: Point,
    right_end: Point,
    widths: tuple[float, float, float],
) -> np.ndarray:
    """CCW polygon of a Y: a trunk from ``trunk[0]`` to the junction ``trunk[1]``, then two
    branches to ``left_end`` and ``right_end``; ``widths`` = (trunk, left, right)."""
    t0, j = np.asarray(trunk[0], float), np.asarray(trunk[1], float)
    le, re = np.asarray(left_end, float), np.asarray(right_end, float)
    wt, wl, wr = (0.5 * w for w in widths)
    dt, dl, dr = _unit(j - t0), _unit(le - j), _unit(re - j)
    nt, nl, nr = _left(dt), _left(dl), _left(dr)
    return np.array(
        [
            t0 - wt * nt,
            _intersect(t0 - wt * nt, dt, j - wr * nr, dr),
            re - wr * nr,
            re + wr * nr,
            _intersect(j + wr * nr, dr, j - wl * nl, dl),  # the crotch between the branches
            le - wl * nl,
            le + wl * nl,
            _intersect(j + wl * nl, dl, t0 + wt * nt, dt),
            t0 + wt * nt,
        ]
    )


def walls_around(polygon: np.ndarray, height: float) -> list[Box]:
    """Wall boxes outside every edge of a CCW ``polygon`` of free space.

    At a convex corner of the free space each wall runs on by t·tan(θ/2) (θ the turn), which
    closes the wedge between the two walls' outer faces; at a reflex corner the two walls
    already overlap. Nearly straight joins get 5 cm more either way so that rounding the
    file's numbers to the millimetre cannot open a slit between two walls.
    """
    t = WALL_THICKNESS_M
    n = len(polygon)
    ext = np.zeros(n)  # extension of the walls meeting at vertex i
    for i in range(n):
        a = polygon[i] - polygon[i - 1]
        b = polygon[(i + 1) % n] - polygon[i]
        cross = a[0] * b[1] - a[1] * b[0]
        turn = math.atan2(cross, float(np.dot(a, b)))
        if turn > 0:  # left turn of a CCW boundary: a convex corner of the free space
            ext[i] = max(t * math.tan(min(abs(turn), math.radians(150)) / 2), 0.05)
        elif abs(turn) < math.radians(20):
            ext[i] = 0.05
    boxes = []
    for i in range(n):
        p, q = polygon[i], polygon[(i + 1) % n]
        d = _unit(q - p)
        outward = -_left(d)
        e0, e1 = ext[i], ext[(i + 1) % n]
        length = float(np.linalg.norm(q - p)) + e0 + e1
        mid = 0.5 * (p + q) + 0.5 * (e1 - e0) * d + 0.5 * t * outward
        yaw = math.degrees(math.atan2(d[1], d[0]))
        boxes.append(
            Box(
                (float(mid[0]), float(mid[1]), 0.5 * (height - FLOOR_SINK_M)),
                (length, t, height + FLOOR_SINK_M),
                yaw,
            )
        )
    return boxes


def inside_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(M,) bool: which of ``points`` (M, 2) lie inside ``polygon`` (N, 2) (even-odd rule)."""
    x, y = points[:, 0:1], points[:, 1:2]
    x0, y0 = polygon[:, 0], polygon[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xs = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return np.asarray((crosses & (x < xs)).sum(axis=1) % 2 == 1)


def resample(polyline: Sequence[Point], step: float, keep_vertices: bool = True) -> np.ndarray:
    """Points (M, 2) along ``polyline`` at most ``step`` apart, from its start to its end.

    With ``keep_vertices`` every vertex is a point and each segment is cut into equal parts;
    without, the points are equally spaced in arc length.
    """
    c = np.asarray(polyline, dtype=np.float64)
    if keep_vertices:
        pts = [c[0]]
        for a, b in itertools.pairwise(c):
            k = max(1, math.ceil(np.linalg.norm(b - a) / step - 1e-9))
            pts.extend(a + (b - a) * (i / k) for i in range(1, k + 1))
        out = np.array(pts)
    else:
        seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        k = max(1, math.ceil(s[-1] / step - 1e-9))
        u = np.linspace(0.0, s[-1], k + 1)
        out = np.column_stack([np.interp(u, s, c[:, 0]), np.interp(u, s, c[:, 1])])
    return out


def path_length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


# --- obstacle placement ---------------------------------------------------------------------


def _surface_samples(obstacles: Sequence[Obstacle], spacing: float = 0.25) -> np.ndarray:
    """Points on the outline of each obstacle at a few heights, for gap checks."""
    from rmfcli.sim.mesh import obstacle_mesh

    pts = []
    for o in obstacles:
        v, tri = obstacle_mesh(o)
        for a, b in {
            tuple(sorted((int(e[0]), int(e[1]))))
            for t in tri
            for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))
        }:
            k = max(1, math.ceil(np.linalg.norm(v[b] - v[a]) / spacing))
            pts.append(v[a] + (v[b] - v[a]) * np.linspace(0, 1, k + 1)[:, None])
        lo, hi = v[:, 2].min(), v[:, 2].max()
        # Also rings at flight heights: tall walls and pillars have no edges there.
        for z in np.arange(max(lo, 0.3), hi, 1.0):
            ring = v[np.abs(v[:, 2] - lo) < 1e-9][:, :2] if isinstance(o, Box) else None
            if ring is not None and len(ring) == 4:
                ring = ring[[0, 1, 3, 2]]
                for a, b in zip(ring, np.roll(ring, -1, axis=0), strict=True):
                    k = max(1, math.ceil(np.linalg.norm(b - a) / spacing))
                    seg = a + (b - a) * np.linspace(0, 1, k + 1)[:, None]
                    pts.append(np.column_stack([seg, np.full(len(seg), z)]))
    return np.concatenate(pts)


@dataclass
class Layout:
    """A world under construction: primitives for checks, and the file's entries."""

    walls: list[Box] = field(default_factory=list)
    obstacles: list[Obstacle] = field(default_factory=list)  # walls excluded
    entries: dict[str, list[dict[str, Any]]] = field(default_factory=dict)

    def solids(self) -> list[Obstacle]:
        return [*self.walls, *self.obstacles]

    def add(self, key: str, entry: dict[str, Any], parts: Sequence[Obstacle]) -> None:
        self.entries.setdefault(key, []).append(entry)
        self.obstacles.extend(parts)


def _random_obstacle(
    rng: np.random.Generator, kinds: Sequence[str], x: float, y: float
) -> tuple[str, dict[str, Any], tuple[Obstacle, ...]]:
    kind = str(rng.choice(list(kinds)))
    yaw = round(float(rng.uniform(0, 180)), 1)
    if kind == "cylinder":
        r = round(float(rng.uniform(0.3, 0.7)), 2)
        cyl = Cylinder((x, y, 0.5 * (TALL_M - FLOOR_SINK_M)), r, TALL_M + FLOOR_SINK_M)
        return "cylinders", {"center": list(cyl.center), "radius": r, "height": cyl.height}, (cyl,)
    if kind == "box":
        sx, sy = (round(float(rng.uniform(0.8, 2.0)), 2) for _ in range(2))
        box = Box((x, y, 0.5 * (TALL_M - FLOOR_SINK_M)), (sx, sy, TALL_M + FLOOR_SINK_M), yaw)
        return "boxes", {"center": list(box.center), "size": list(box.size), "yaw": yaw}, (box,)
    return "shapes", {"type": kind, "position": [x, y], "yaw": yaw}, named_shape(kind, x, y, yaw)


def scatter(
    layout: Layout,
    rng: np.random.Generator,
    count: int,
    kinds: Sequence[str],
    region: np.ndarray,
    waypoints: np.ndarray,
    sampler: Callable[[np.random.Generator], Point] | None = None,
    max_tries: int = 4000,
) -> int:
    """Place up to ``count`` random obstacles inside ``region`` (N, 2) by the gap rules, kept
    ``WAYPOINT_CLEAR_M`` from ``waypoints`` (M, 3, the spawn included); returns how many."""
    lo, hi = region.min(axis=0), region.max(axis=0)
    placed = 0
    for _ in range(max_tries):
        if placed == count:
            break
        if sampler is not None:
            x, y = sampler(rng)
        else:
            x, y = (float(v) for v in rng.uniform(lo, hi))
        x, y = round(x, 2), round(y, 2)
        key, entry, parts = _random_obstacle(rng, kinds, x, y)
        # Cheap tests first: the centre must be inside and at least the gap from every solid.
        centre = np.array([[x, y, 0.5], [x, y, 3.0]])
        if not inside_polygon(centre[:1, :2], region)[0]:
            continue
        if signed_distance(centre, layout.solids()).min() < GAP_M:
            continue
        if signed_distance(waypoints, parts).min() < WAYPOINT_CLEAR_M:
            continue
        samples = _surface_samples(parts)
        if not inside_polygon(samples[:, :2], region).all():
            continue
        if signed_distance(samples, layout.solids()).min() < GAP_M:
            continue
        layout.add(key, entry, parts)
        placed += 1
    return placed


# --- the worlds -----------------------------------------------------------------------------


@dataclass
class Built:
    name: str
    header: str
    layout: Layout
    waypoints: np.ndarray  # (M, 3)
    wall_height: float


def _z_profile(
    xy: np.ndarray, lo: float = 3.0, hi: float = 6.0, period: float = 24.0
) -> np.ndarray:
    """Waypoint heights that swing between ``lo`` and ``hi`` along the path (thesis: z 3–6)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    return np.asarray(0.5 * (lo + hi) - 0.5 * (hi - lo) * np.cos(2 * math.pi * s / period))


def straight() -> Built:
    # ≈ 90 m of centreline (with 1.5 m before the spawn and after the goal), 90° corners,
    # widths 2.5–2.7 m.
    line = [(0, 0), (20, 0), (20, 10), (38, 10), (38, 0), (50, 0), (50, -12), (62, -12)]
    widths = [2.6, 2.5, 2.7, 2.6, 2.5, 2.7, 2.6]
    poly = passage_polygon(line, widths)
    inner = [(1.5, 0), *line[1:-1], (60.5, -12)]
    wp = resample(inner, 4.0)
    return Built(
        "straight",
        "Straight path (thesis Fig. 7.3): ≈ 90 m, 2.5–2.7 m wide, "
        "90° corners, no obstacles, z = 3.",
        Layout(walls=walls_around(poly, WALL_HEIGHT_LOW_M)),
        np.column_stack([wp, np.full(len(wp), 3.0)]),
        WALL_HEIGHT_LOW_M,
    )


def turtle(pieces: Sequence[tuple[float, float]], step: float = 1.0) -> list[Point]:
    """A centreline from (0, 0) heading +x: each piece is (arc length m, turn deg), a straight
    for turn 0 and a circular arc otherwise, sampled every ≈ ``step`` metres."""
    x, y, h = 0.0, 0.0, 0.0
    pts: list[Point] = [(x, y)]
    for length, turn in pieces:
        k = max(1, math.ceil(length / step))
        dh = math.radians(turn) / k
        ds = length / k
        for _ in range(k):
            # Chord of each sub-arc, along the mean heading.
            x += ds * math.cos(h + 0.5 * dh)
            y += ds * math.sin(h + 0.5 * dh)
            h += dh
            pts.append((x, y))
    return pts


def twisty() -> Built:
    # Straights and arcs of radius ≥ 3 m (the inner wall is then ≥ 1.6 m from the centre of
    # its bend, so it never folds onto itself), winding left and right; ≈ 70 m.
    pieces = [
        (5, 0),
        (5.5, 90),
        (3, 0),
        (8.4, -160),
        (3, 0),
        (7.3, 140),
        (2, 0),
        (6.3, -90),
        (4, 0),
        (5.2, 75),
        (3, 0),
        (7.9, -150),
        (4, 0),
        (5.5, 75),
    ]
    line = turtle(pieces)
    n = len(line) - 1
    widths = [2.65 + 0.15 * math.sin(2 * math.pi * i / 17.0) for i in range(n)]  # 2.5–2.8 m
    poly = passage_polygon(line, widths)
    # Waypoints every ≈ 3 m of arc, 1.5 m clear of the caps at either end.
    full = resample(line, 0.05, keep_vertices=False)
    sf = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(full, axis=0), axis=1))])
    u = np.linspace(1.5, sf[-1] - 1.5, math.ceil((sf[-1] - 3.0) / 3.0) + 1)
    wp = np.column_stack([np.interp(u, sf, full[:, 0]), np.interp(u, sf, full[:, 1])])
    return Built(
        "twisty",
        "Twisty path (thesis Fig. 7.4): ≈ 70 m winding passage, "
        "2.5–2.8 m wide, no obstacles, z = 3.",
        Layout(walls=walls_around(poly, WALL_HEIGHT_LOW_M)),
        np.column_stack([wp, np.full(len(wp), 3.0)]),
        WALL_HEIGHT_LOW_M,
    )


def _fork(
    trunk_len: float, branch_len: float, angle_deg: float
) -> tuple[Point, Point, Point, Point]:
    a = math.radians(angle_deg)
    j = (0.0, trunk_len)
    left = (-branch_len * math.sin(a), trunk_len + branch_len * math.cos(a))
    right = (branch_len * math.sin(a), trunk_len + branch_len * math.cos(a))
    return (0.0, 0.0), j, left, right


def fork_waypoints(
    t0: Point, j: Point, left: Point, right: Point, margin: float, skip: float, step: float
) -> np.ndarray:
    """Waypoints (M, 2) up the trunk and the left branch, back down it, up the right branch,
    back down it and the trunk: each branch flown up and down, the junction crossed three
    times. No waypoint lies within ``skip`` of the junction ``j``: the nearest ones sit at
    exactly ``skip`` on each arm, so the chord across the junction keeps clear of the crotch.
    """
    J = np.asarray(j, dtype=np.float64)

    def arm(end: Point) -> tuple[np.ndarray, np.ndarray]:
        d = _unit(np.asarray(end, dtype=np.float64) - J)
        far = np.asarray(end, dtype=np.float64) - margin * d
        return J + skip * d, far

    trunk_near, trunk_far = arm(t0)
    left_near, left_far = arm(left)
    right_near, right_far = arm(right)
    legs = [
        (trunk_far, trunk_near),
        (left_near, left_far),
        (left_far, left_near),
        (right_near, right_far),
        (right_far, right_near),
        (trunk_near, trunk_far),
    ]
    pts: list[np.ndarray] = []
    for a, b in legs:
        leg = resample([tuple(a), tuple(b)], step)
        # A leg that starts where the last one ended (a U-turn) would repeat that point.
        if pts and np.allclose(pts[-1], leg[0]):
            leg = leg[1:]
        pts.extend(leg)
    return np.array(pts)


def y_path() -> Built:
    t0, j, left, right = _fork(14.0, 12.0, 32.0)
    poly = fork_polygon((t0, j), left, right, (2.6, 2.7, 2.5))
    wp = fork_waypoints(t0, j, left, right, margin=1.5, skip=2.0, step=3.5)
    return Built(
        "y-path",
        "Y-path (thesis Fig. 7.5): 2.5–2.8 m wide passage with a fork; "
        "the waypoints go up the trunk and the left branch, back down, up the right "
        "branch and back down the trunk, never inside the junction; z = 3.",
        Layout(walls=walls_around(poly, WALL_HEIGHT_LOW_M)),
        np.column_stack([wp, np.full(len(wp), 3.0)]),
        WALL_HEIGHT_LOW_M,
    )


def _obstacles_along(
    layout: Layout,
    rng: np.random.Generator,
    poly: np.ndarray,
    line: Sequence[Point],
    count: int,
    kinds: Sequence[str],
    wp: np.ndarray,
    half_width: float,
) -> int:
    """Scatter obstacles near the centreline, so that they stand in the way."""
    c = np.asarray(line, dtype=np.float64)
    seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])

    def sampler(r: np.random.Generator) -> Point:
        u = float(r.uniform(0.0, s[-1]))
        i = min(int(np.searchsorted(s, u, side="right")) - 1, len(seg) - 1)
        d = _unit(c[i + 1] - c[i])
        p = c[i] + d * (u - s[i]) + _left(d) * float(r.uniform(-half_width, half_width))
        return (float(p[0]), float(p[1]))

    return scatter(layout, rng, count, kinds, poly, wp, sampler=sampler)


def path_obstacles() -> Built:
    # ≈ 41 m of centreline, widths 3.7–8 m, waypoints at z 3–6.
    line = [(0, 0), (9, 0), (9, 10), (21, 10), (21, 20)]
    widths = [3.7, 6.0, 8.0, 5.0]
    poly = passage_polygon(line, widths)
    inner = [(1.5, 0), *line[1:-1], (21, 18.5)]
    xy = resample(inner, 3.5)
    wp = np.column_stack([xy, _z_profile(xy, period=20.0)])
    layout = Layout(walls=walls_around(poly, WALL_HEIGHT_HIGH_M))
    rng = np.random.default_rng(741)
    _obstacles_along(layout, rng, poly, line, 12, ("pillar", "cylinder", "box"), wp, half_width=2.5)
    return Built(
        "path-obstacles",
        "Path with obstacles (thesis Fig. 7.6): ≈ 41 m passage, "
        "3.7–8 m wide, pillars, columns and boxes; waypoints at z 3–6.",
        layout,
        wp,
        WALL_HEIGHT_HIGH_M,
    )


def _field_walls(half: float) -> tuple[np.ndarray, list[Box]]:
    poly = np.array([(-half, -half), (half, -half), (half, half), (-half, half)], dtype=float)
    return poly, walls_around(poly, WALL_HEIGHT_HIGH_M)


def field_obstacles() -> Built:
    poly, walls = _field_walls(18.0)
    route = [(-15, -15), (11, -11), (14, 2), (-2, 4), (-13, 13), (13, 15)]
    xy = resample(route, 4.0)
    wp = np.column_stack([xy, _z_profile(xy, period=30.0)])
    layout = Layout(walls=walls)
    rng = np.random.default_rng(777)
    scatter(layout, rng, 45, ("pillar", "pillar", "cylinder"), poly, wp)
    return Built(
        "field-obstacles",
        "Large confined field with random pillars (thesis "
        "Fig. 7.7): 36 × 36 m inside the walls; waypoints at z 3–6.",
        layout,
        wp,
        WALL_HEIGHT_HIGH_M,
    )


def field_shapes() -> Built:
    poly, walls = _field_walls(18.0)
    route = [(-15, -14), (12, -12), (14, 1), (-3, 3), (-12, 13), (13, 14)]
    xy = resample(route, 4.0)
    z = _z_profile(xy, period=30.0)
    layout = Layout(walls=walls)

    def heading(i: int) -> float:
        d = xy[min(i + 1, len(xy) - 1)] - xy[max(i - 1, 0)]
        return math.degrees(math.atan2(d[1], d[0]))

    # Shapes set on the route: an arch to fly under, a t-block and a pyramid to fly over.
    # Each waypoint sits in the middle of the opening or 1.5 m above the top.
    def on_route(kind: str, i: int, yaw: float, wz: float) -> None:
        x, y = round(float(xy[i, 0]), 2), round(float(xy[i, 1]), 2)
        yaw = round((yaw + 180.0) % 360.0 - 180.0, 1)
        layout.add(
            "shapes", {"type": kind, "position": [x, y], "yaw": yaw}, named_shape(kind, x, y, yaw)
        )
        z[i] = wz

    arches = [4, 17]
    for i in arches:
        # The arch's opening runs along its local y, so yaw = heading − 90°.
        on_route("u-block", i, heading(i) - 90.0, 1.5)
        z[i - 1] = z[i + 1] = 2.2
    on_route("t-block", 9, heading(9), 3.0)
    on_route("pyramid", 13, heading(13), 4.0)
    on_route("t-block", 22, heading(22) + 90.0, 3.0)
    wp = np.column_stack([xy, z])
    rng = np.random.default_rng(4242)
    scatter(layout, rng, 26, ("pillar", "t-block", "pyramid", "u-block", "pillar"), poly, wp)
    return Built(
        "field-shapes",
        "Large confined field with t-blocks, pyramids, u-blocks and "
        "pillars (thesis Fig. 7.8): 36 × 36 m inside the walls; the route flies under "
        "two arches (z = 1.5) and over two t-blocks and a pyramid; other waypoints at "
        "z 3–6.",
        layout,
        np.asarray(wp),
        WALL_HEIGHT_HIGH_M,
    )


def y_path_obstacles() -> Built:
    t0, j, left, right = _fork(18.0, 16.0, 32.0)
    poly = fork_polygon((t0, j), left, right, (5.7, 5.8, 5.6))
    xy = fork_waypoints(t0, j, left, right, margin=2.0, skip=2.5, step=3.5)
    wp = np.column_stack([xy, _z_profile(xy, period=22.0)])
    layout = Layout(walls=walls_around(poly, WALL_HEIGHT_HIGH_M))
    rng = np.random.default_rng(5757)
    lines = [[t0, j], [j, left], [j, right]]
    for line, count in zip(lines, (6, 5, 5), strict=True):
        _obstacles_along(
            layout, rng, poly, line, count, ("pillar", "cylinder", "box"), wp, half_width=2.0
        )
    return Built(
        "y-path-obstacles",
        "Y-path with obstacles (thesis Fig. 7.9): 5.6–5.8 m wide "
        "fork with pillars, columns and boxes; the tour of y-path, waypoints at "
        "z 3–6, none inside the junction.",
        layout,
        wp,
        WALL_HEIGHT_HIGH_M,
    )


WORLDS: dict[str, Callable[[], Built]] = {
    "straight": straight,
    "twisty": twisty,
    "y-path": y_path,
    "path-obstacles": path_obstacles,
    "field-obstacles": field_obstacles,
    "field-shapes": field_shapes,
    "y-path-obstacles": y_path_obstacles,
}


# --- writing --------------------------------------------------------------------------------


def _r(x: float, nd: int = 3) -> float:
    v = round(float(x), nd)
    return 0.0 if v == 0 else v  # no "-0.0" in the files


def _shift_entry(key: str, entry: dict[str, Any], dx: float, dy: float) -> dict[str, Any]:
    e = dict(entry)
    if key == "shapes":
        e["position"] = [_r(e["position"][0] + dx), _r(e["position"][1] + dy)]
    else:
        cx, cy, cz = e["center"]
        e["center"] = [_r(cx + dx), _r(cy + dy), _r(cz)]
    for k in ("size",):
        if k in e:
            e[k] = [_r(v) for v in e[k]]
    for k in ("radius", "height", "base", "yaw"):
        if k in e:
            e[k] = _r(e[k])
    return e


def document(built: Built) -> tuple[dict[str, Any], dict[str, str]]:
    """The world file's dict, centred on the origin, and its comments."""
    lay = built.layout
    from rmfcli.sim.mesh import obstacle_mesh

    verts = np.concatenate([obstacle_mesh(w)[0] for w in lay.walls])
    lo, hi = verts[:, :2].min(axis=0), verts[:, :2].max(axis=0)
    centre = np.round(0.5 * (lo + hi), 1)
    dx, dy = -float(centre[0]), -float(centre[1])
    half = np.maximum(np.abs(lo - centre), np.abs(hi - centre)) + FLOOR_MARGIN_M
    floor = [float(2 * math.ceil(h)) for h in half]
    walls = [{"center": list(w.center), "size": list(w.size), "yaw": w.yaw_deg} for w in lay.walls]
    boxes = [_shift_entry("boxes", e, dx, dy) for e in walls + lay.entries.get("boxes", [])]
    doc: dict[str, Any] = {"name": built.name, "floor": {"size": floor}, "boxes": boxes}
    for key in ("cylinders", "pyramids", "shapes"):
        if lay.entries.get(key):
            doc[key] = [_shift_entry(key, e, dx, dy) for e in lay.entries[key]]
    wp = [[_r(p[0] + dx, 2), _r(p[1] + dy, 2), _r(p[2], 2)] for p in built.waypoints]
    doc["spawn"] = list(wp[0])
    doc["waypoints"] = wp[1:]
    n_walls = len(walls)
    comments = {
        "boxes": f"{n_walls} walls ({WALL_THICKNESS_M} m thick, {built.wall_height:g} m tall, "
        f"sunk {FLOOR_SINK_M} m into the floor)"
        + (", then the obstacles" if lay.entries.get("boxes") else ""),
        "spawn": "the RMF starts on the first point of the route",
        "waypoints": f"{len(wp) - 1} waypoints, {path_length(np.asarray(wp)):.1f} m from the "
        "spawn to the goal",
    }
    if lay.entries.get("shapes"):
        comments["shapes"] = "named shapes (sizes in docs/worlds.md)"
    return doc, comments


def render(built: Built) -> str:
    doc, comments = document(built)
    header = (
        f"{built.header}\nGenerated by scripts/make_worlds.py; edit that and rerun it "
        "rather than this file.\nUnits: metres, frame {w}, z up; yaw in degrees."
    )
    return format_world_yaml(doc, comments, header=_wrap(header))


def _wrap(text: str, width: int = 96) -> str:
    import textwrap

    return "\n".join(textwrap.fill(p, width) for p in text.split("\n"))


def _path_clearance(world_text: str, name: str) -> float:
    world = parse_world(world_text, name)
    pts = np.vstack([np.asarray(world.spawn)[None], world.waypoint_array()])
    dense = [pts[:1]]
    for a, b in itertools.pairwise(pts):
        k = max(1, math.ceil(np.linalg.norm(b - a) / 0.1))
        dense.append(a + (b - a) * np.linspace(0, 1, k + 1)[1:, None])
    return float(signed_distance(np.concatenate(dense), world.obstacles, world.floor_size).min())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "rmfcli" / "worlds"))
    ap.add_argument("--check", action="store_true", help="compare with the files, write nothing")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stale = []
    for name, make in WORLDS.items():
        built = make()
        text = render(built)
        world = parse_world(text, f"{name}.yaml")  # raises on any invalid world
        wp = np.vstack([np.asarray(world.spawn)[None], world.waypoint_array()])
        steps = np.linalg.norm(np.diff(wp, axis=0), axis=1)
        clear_wp = signed_distance(wp, world.obstacles, world.floor_size).min()
        clear_path = _path_clearance(text, name)
        obstacle_free = name in ("straight", "twisty", "y-path")
        if clear_wp < 0.5 or (obstacle_free and clear_path < PATH_CLEAR_M):
            raise SystemExit(
                f"{name}: waypoint clearance {clear_wp:.2f} m, "
                f"path clearance {clear_path:.2f} m: fix the layout"
            )
        print(
            f"{name:17s} {len(world.obstacles):4d} primitives {len(world.waypoints):3d} "
            f"waypoints  path {steps.sum():5.1f} m  steps {steps.min():.1f}–{steps.max():.1f} m"
            f"  clearance: waypoints {clear_wp:.2f} m, path {clear_path:.2f} m  "
            f"({text.count(chr(10))} lines)"
        )
        path = out / f"{name}.yaml"
        if args.check:
            if not path.is_file() or path.read_text(encoding="utf-8") != text:
                stale.append(name)
            continue
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(path)
    if stale:
        print(f"out of date: {', '.join(stale)}; run scripts/make_worlds.py", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
