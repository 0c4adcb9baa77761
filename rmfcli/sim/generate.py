"""Generated confined worlds: rock tunnels, mines and shafts, for training and benchmarks.

``generate_world(kind, seed, difficulty)`` builds a ``World`` in four steps:

1. **Layout.** A passage graph for the kind (``KINDS``): straight pieces of passage
   (``Passage``: a centreline segment with a half width and half height at each end),
   rooms (``Chamber``) and rock left standing or hanging (``Lump``: pillars, hanging rocks).
   Passages that do not meet keep ``ROCK_GAP_M`` of rock between them.
2. **Rock.** Free space is carved into an occupancy grid of ``CELL_M`` cells: a cell is
   air where some passage's or room's superellipse cross-section, pushed in or out by up to
   its roughness (smooth value noise), contains it. The boundary between air and rock becomes
   one closed triangle mesh (``voxel_mesh``) smoothed into rounded rock, its faces wound
   counter-clockwise seen from the air: a ``MeshSolid`` whose normals point into the passage.
   Nothing outside the carved space is air, so the mesh has no opening to the outside.
3. **Clutter**, more of it with ``difficulty`` (0 clean … 1 hard): hanging rocks (part of the
   rock mesh), fallen blocks (boxes), thin props (vertical cylinders floor to roof), pipes
   along the walls and cables across the passage (axis cylinders), narrowings, and doorways
   (a wall of boxes across the passage with an opening of at least ``MIN_OPENING_M``). After
   placing it, a flood fill checks that the RMF still has a way from the spawn to every
   waypoint with ``PASSABLE_M`` of clearance; clutter that blocks it is removed again.
4. **Waypoints** as a planner gives them: sparse, every 5–10 m of arc length along the
   route through the centrelines (``WAYPOINT_SPACING_M``; the last leg may be shorter),
   straight legs that may cut corners, each waypoint and the spawn at least
   ``WAYPOINT_CLEARANCE_M`` from every solid (clutter included).

Everything is metres, frame {w}, z up; there is no floor slab (the rock has its own floor).
The world is a pure function of (kind, seed, difficulty): the random generator is seeded
from a SHA-256 of the three (and an attempt number, for the rare layout that fails a check
and is drawn again), never from global state. One world takes 0.1–0.4 s (tunnel, shaft) or
0.4–0.8 s (mine) on one core; the rock mesh has 10,000–100,000 triangles.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from rmfcli.errors import ConfigError, WorldError
from rmfcli.polyline import resample
from rmfcli.sim import voxel_mesh
from rmfcli.sim.world import Box, Cylinder, MeshSolid, Obstacle, Vec3, World

FloatArray = npt.NDArray[np.float64]

KINDS = ("tunnel", "mine", "shaft")
CELL_M = 0.25
# A waypoint or the spawn is at least this far from every solid (clutter included).
WAYPOINT_CLEARANCE_M = 0.6
# Selection keeps this margin above the clearance: the world is checked in float32 (Embree).
_SELECTION_MARGIN_M = 0.03
WAYPOINT_SPACING_M = (5.0, 10.0)
# Target spacing: legs are the route's length split evenly into pieces of at most this.
WAYPOINT_TARGET_SPACING_M = 8.0
# The flood fill's criterion: a cell centre this far from the nearest cell of rock or clutter
# (a cell within half a cell of a clutter primitive counts as clutter). The middle of an
# opening W wide is about W/2 ± CELL_M/2 from such a cell, so this lets through openings of
# about 1.0 m and more: a safety net under the clutter's design, which leaves MIN_OPENING_M.
PASSABLE_M = 0.5
MIN_OPENING_M = 1.3
# Rock between passages that do not meet, metres.
ROCK_GAP_M = 2.5
# No clutter closer than this to the spawn or the goal, metres.
CLUTTER_FREE_ENDS_M = 2.5
# Clutter items keep this far apart along the passages, metres.
CLUTTER_SPACING_M = 1.5
GRID_MARGIN_CELLS = 4
MAX_ATTEMPTS = 12
# Cross-section exponents of a superellipse: flat floor and straight walls below the
# centreline, an arched roof above it; steep passages (raises) are rounded squares.
FLOOR_EXPONENT = 4.0
ROOF_EXPONENT = 2.2
STEEP_EXPONENT = 3.0
# A passage steeper than this (sine of its slope) has no floor and roof but four walls.
STEEP_SINE = 0.5
# Octaves of the rock noise: (lattice spacing m, weight); weights sum to 1.
NOISE_OCTAVES = ((2.0, 0.65), (0.7, 0.35))
SMOOTHING_ITERATIONS = 2
# Clutter at difficulty 1, items per 10 m of passage (scaled linearly with difficulty; a
# doorway more from difficulty 0.5 on); each carved passage gets a pipe with PIPE_CHANCE.
CLUTTER_PER_10M = {"hanging_rock": 1.0, "doorway": 0.2, "block": 1.0, "prop": 0.5, "cable": 0.7}
PIPE_CHANCE = 0.5
NARROWINGS_PER_10M = 0.3
# Cables cross passages, not rooms.
MAX_CABLE_SPAN_M = 6.0
# Doorways and hanging rocks keep this far from a passage's ends: a wall reaching into the
# rock beside a bend would reach into the next passage.
STRAIGHT_MARGIN_M = 3.0


@dataclass(frozen=True)
class Passage:
    """A straight piece of passage: its centreline from ``start`` to ``end`` (metres, {w}),
    the half width and half height of its cross-section at each end (linear in between),
    and the amplitude of its rock's irregularity, metres.

    The cross-section is a superellipse about the centreline: half width across, half height
    up (perpendicular to the passage in its vertical plane). Its ends are rounded, so that
    pieces meeting at a node make a bend or a junction without a seam. ``carved`` False
    marks a guide line through a room: clutter and the route use it, the rock does not.
    """

    start: Vec3
    end: Vec3
    half_width: tuple[float, float]
    half_height: tuple[float, float]
    roughness_m: float
    carved: bool = True

    def direction(self) -> tuple[FloatArray, float]:
        """(unit direction (3,), length m) of the centreline."""
        d = np.subtract(self.end, self.start)
        n = float(np.linalg.norm(d))
        return d / n, n

    @property
    def steep(self) -> bool:
        return abs(float(self.direction()[0][2])) > STEEP_SINE

    def point(self, t: float) -> FloatArray:
        """The centreline point at fraction ``t`` of the length, metres, {w}."""
        return np.asarray(self.start) + t * np.subtract(self.end, self.start)

    def half_sizes(self, t: float) -> tuple[float, float]:
        return (
            self.half_width[0] + t * (self.half_width[1] - self.half_width[0]),
            self.half_height[0] + t * (self.half_height[1] - self.half_height[0]),
        )


@dataclass(frozen=True)
class Chamber:
    """A room: a box-like superellipsoid with a flat floor and an arched roof, ``center`` at
    mid-height, ``half_size`` (x, y, z) in its own frame (turned by ``yaw_deg`` about z)."""

    center: Vec3
    half_size: Vec3
    yaw_deg: float
    roughness_m: float


@dataclass(frozen=True)
class Lump:
    """Rock left in the air: a pillar of a room-and-pillar room or a rock hanging from the
    roof. A superellipsoid of ``half_size`` (x, y, z) turned by ``yaw_deg`` about z."""

    center: Vec3
    half_size: Vec3
    yaw_deg: float
    exponent: float
    roughness_m: float


@dataclass
class Layout:
    """What a kind's layout step draws: the solids to carve and the route through them.

    ``route`` is the polyline (K, 3), metres, {w}, the waypoints are picked along, from the
    spawn to the goal, through the passages' centrelines (and a room's guide lines).
    """

    passages: list[Passage]
    chambers: list[Chamber] = field(default_factory=list)
    pillars: list[Lump] = field(default_factory=list)
    route: list[FloatArray] = field(default_factory=list)


class GeneratedWorld(NamedTuple):
    """A generated world and how it was made.

    Attributes:
        world: the world: the clutter's boxes and cylinders, then the rock (``rock``).
        rock: the rock around the passages (a ``MeshSolid`` whose normals point into them).
        route: (K, 3) the centreline polyline the waypoints were picked on, metres, {w}.
        route_s: (1 + M,) arc length along ``route`` of the spawn and each waypoint, metres.
        layout: the passages, rooms and pillars that were carved.
        clutter: counts of the clutter placed, by kind.
        attempt: which draw of the generator passed every check (0 mostly).
        seconds: wall-clock time the generation took.
    """

    world: World
    rock: MeshSolid
    route: FloatArray
    route_s: FloatArray
    layout: Layout
    clutter: dict[str, int]
    attempt: int
    seconds: float


class _RetryError(Exception):
    """This draw of the layout failed a check; draw again with the next attempt number."""


def check_generate_args(kind: str, difficulty: float) -> None:
    """Raise ``ConfigError`` for an unknown ``kind`` or a ``difficulty`` outside [0, 1]."""
    if kind not in KINDS:
        raise ConfigError(f"unknown world kind {kind!r}; kinds: {', '.join(KINDS)}")
    if not (isinstance(difficulty, (int, float)) and math.isfinite(difficulty)):
        raise ConfigError(f"difficulty must be a number in [0, 1], got {difficulty!r}")
    if not 0.0 <= difficulty <= 1.0:
        raise ConfigError(f"difficulty must be in [0, 1] (0 clean, 1 hard), got {difficulty:g}")


def world_rng(kind: str, seed: int, difficulty: float, attempt: int = 0) -> np.random.Generator:
    """The generator of one draw: seeded from SHA-256 of (kind, seed, difficulty, attempt),
    so that equal inputs give equal worlds in any process (``hash()`` of a str is salted)."""
    # + 0.0 makes −0.0 the same difficulty as 0.0.
    key = f"{kind}|{int(seed)}|{(float(difficulty) + 0.0).hex()}|{attempt}".encode()
    return np.random.default_rng(int.from_bytes(hashlib.sha256(key).digest()[:16], "little"))


def generate_world(kind: str, seed: int, difficulty: float = 0.5) -> World:
    """A generated confined world of ``kind`` ("tunnel", "mine", "shaft").

    Args:
        kind: one of ``KINDS``.
        seed: any integer; with ``kind`` and ``difficulty`` it fixes the world.
        difficulty: 0 (no clutter, wider passages) … 1 (narrower, much clutter).

    Raises:
        ConfigError: for an unknown kind or a difficulty outside [0, 1].
    """
    return generate(kind, seed, difficulty).world


def generate(kind: str, seed: int, difficulty: float = 0.5) -> GeneratedWorld:
    """``generate_world`` with the route, the waypoints' arc lengths and the clutter counts.

    Raises:
        ConfigError: for an unknown kind or a difficulty outside [0, 1].
        RuntimeError: if ``MAX_ATTEMPTS`` draws all fail their checks (never seen).
    """
    check_generate_args(kind, difficulty)
    t0 = time.perf_counter()
    reasons = []
    for attempt in range(MAX_ATTEMPTS):
        rng = world_rng(kind, seed, difficulty, attempt)
        try:
            return _build(kind, int(seed), float(difficulty), attempt, rng, t0)
        except _RetryError as err:
            reasons.append(str(err))
    raise RuntimeError(
        f"no valid {kind} world for seed {seed}, difficulty {difficulty:g} in "
        f"{MAX_ATTEMPTS} draws: {'; '.join(reasons)}"
    )


# --- geometry helpers -----------------------------------------------------------------------


def _unit(v: npt.ArrayLike) -> FloatArray:
    a = np.asarray(v, dtype=np.float64)
    return a / np.linalg.norm(a)


def _frame(d: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(across, up) unit vectors perpendicular to the unit direction ``d``: ``across`` is
    horizontal (to the right of a horizontal passage), ``up`` completes the frame; for a
    vertical ``d`` they are +x and −y."""
    vertical = abs(d[2]) > 0.999
    e1 = np.array([1.0, 0.0, 0.0]) if vertical else _unit(np.cross(d, [0.0, 0.0, 1.0]))
    return e1, np.cross(e1, d)


def _axis(v: npt.ArrayLike) -> Vec3:
    """``v`` as a unit vector whose norm, sqrt(x² + y² + z²), is exactly 1.0 in floating
    point, so that normalising it again (the world-file reader does) leaves it unchanged and
    a world written and read back is the same world to the last bit."""
    x, y, z = _vec3(v)
    n = math.sqrt(x * x + y * y + z * z)
    c = [x / n, y / n, z / n]
    k = int(np.argmax(np.abs(c)))  # nudging the largest component moves the norm most finely
    for _ in range(64):
        n = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
        if n == 1.0:
            break
        c[k] = math.nextafter(c[k], 0.0 if n > 1.0 else math.copysign(2.0, c[k]))
    return (c[0], c[1], c[2])


def _heading(angle: float) -> FloatArray:
    return np.array([math.cos(angle), math.sin(angle), 0.0])


def _vec3(p: npt.ArrayLike) -> Vec3:
    a = np.asarray(p, dtype=np.float64)
    return (float(a[0]), float(a[1]), float(a[2]))


def _roughness(half_width: float, half_height: float) -> float:
    """Amplitude of a passage's rock irregularity, metres: small in a narrow passage, so that
    noise never closes it below ``MIN_OPENING_M``."""
    return float(np.clip(0.2 * min(half_width, half_height) - 0.08, 0.05, 0.3))


def _passage(
    a: FloatArray, b: FloatArray, hw: tuple[float, float], hh: tuple[float, float]
) -> Passage:
    return Passage(_vec3(a), _vec3(b), hw, hh, _roughness(min(hw), min(hh)))


def _segment_samples(a: FloatArray, b: FloatArray, step: float = 0.5) -> FloatArray:
    n = max(2, math.ceil(np.linalg.norm(b - a) / step) + 1)
    return np.asarray(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))


class _Footprints:
    """Sample points of what the layout has carved so far, with their radii and where they lie
    in the passage graph, so that a new passage or room keeps ``ROCK_GAP_M`` of rock from
    everything it does not join.

    The graph is a main chain (branch 0) with branches joined to it: a point is (branch,
    geo), geo its distance from the main chain's start along the graph. Two points conflict
    when the rock between them is thinner than the gap *and* the way between them through
    the graph is much longer than the straight line: points either side of a bend or a
    junction are close in both and never conflict; two passages that come back alongside
    each other do.
    """

    def __init__(self) -> None:
        self.points = np.zeros((0, 3))
        self.radii = np.zeros(0)
        self.branch = np.zeros(0, dtype=np.int64)
        self.geo = np.zeros(0)
        self.attach: dict[int, float] = {0: 0.0}

    def add(self, points: FloatArray, radius: float, branch: int, geo: FloatArray) -> None:
        self.points = np.vstack([self.points, points])
        self.radii = np.concatenate([self.radii, np.full(len(points), radius)])
        self.branch = np.concatenate([self.branch, np.full(len(points), branch)])
        self.geo = np.concatenate([self.geo, geo])

    def _graph_distance(self, branch: int, geo: FloatArray) -> FloatArray:
        a_new = self.attach[branch]
        a_old = np.array([self.attach[int(b)] for b in self.branch])
        same = self.branch == branch
        if branch == 0:
            # Old points on branches: up their branch to the main chain, then along it.
            d = (self.geo - a_old)[None, :] + np.abs(geo[:, None] - a_old[None, :])
        else:
            up = (geo - a_new)[:, None]
            on_main = self.branch == 0
            d = np.where(
                on_main[None, :],
                up + np.abs(self.geo[None, :] - a_new),
                up + np.abs(a_new - a_old)[None, :] + (self.geo - a_old)[None, :],
            )
        return np.where(same[None, :], np.abs(geo[:, None] - self.geo[None, :]), d)

    def clear(self, points: FloatArray, radius: float, branch: int, geo: FloatArray) -> bool:
        if not len(self.points) or not len(points):
            return True
        eucl = np.linalg.norm(points[:, None, :] - self.points[None, :, :], axis=-1)
        thin = eucl - self.radii[None, :] - radius < ROCK_GAP_M
        far = self._graph_distance(branch, geo) > 2.1 * eucl + 1.0
        return not bool((thin & far).any())


def _passage_samples(p: Passage, geo0: float) -> tuple[FloatArray, float, FloatArray]:
    """(points (N, 3), radius, geo (N,)) of a passage starting ``geo0`` m into the graph."""
    pts = _segment_samples(np.asarray(p.start), np.asarray(p.end))
    geo = geo0 + np.linalg.norm(pts - np.asarray(p.start), axis=1)
    return pts, max(*p.half_width, *p.half_height), geo


def _chamber_samples(c: Chamber) -> FloatArray:
    hx, hy, _ = c.half_size
    xs = np.arange(-hx + 0.5, hx, 1.0)
    ys = np.arange(-hy + 0.5, hy, 1.0)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    yaw = math.radians(c.yaw_deg)
    cs, sn = math.cos(yaw), math.sin(yaw)
    x = c.center[0] + cs * gx - sn * gy
    y = c.center[1] + sn * gx + cs * gy
    return np.column_stack([x.ravel(), y.ravel(), np.full(x.size, c.center[2])])


# --- layouts --------------------------------------------------------------------------------


def _tunnel_layout(rng: np.random.Generator, difficulty: float) -> Layout:
    """An irregular rock tube 30–60 m long with bends (a third of them about 90°), 1.5–4 m
    wide and 1.5–3.5 m high (narrower with difficulty), gently rising and falling."""
    width = (2.4 - 0.9 * difficulty, 4.0 - 1.0 * difficulty)
    height = (2.3 - 0.8 * difficulty, 3.5 - 0.8 * difficulty)
    target = rng.uniform(30.0, 60.0)

    def size() -> tuple[float, float]:
        return 0.5 * rng.uniform(*width), 0.5 * rng.uniform(*height)

    chain = _Chain(rng, size, _Footprints())
    while chain.length < target:
        seg = min(rng.uniform(4.0, 10.0), max(target - chain.length, 4.0))
        if not chain.extend(seg, big_turns=bool(chain.passages)):
            break
    if chain.length < 30.0 - 1e-6:
        raise _RetryError(f"tunnel only {chain.length:.0f} m long")
    chain.commit()
    return Layout(chain.passages, route=list(chain.nodes))


class _Chain:
    """A chain of passages grown piece by piece from a start node, each new piece kept clear
    of everything in ``seen`` (the pieces before it included, once committed)."""

    def __init__(
        self,
        rng: np.random.Generator,
        size: Callable[[], tuple[float, float]],
        seen: _Footprints,
        start: FloatArray | None = None,
        start_size: tuple[float, float] | None = None,
        heading: float | None = None,
        branch: int = 0,
        geo0: float = 0.0,
    ) -> None:
        self.rng, self.size, self.seen, self.branch = rng, size, seen, branch
        first = start_size if start_size is not None else size()
        self.nodes = [np.array([0.0, 0.0, first[1]]) if start is None else np.array(start)]
        self.sizes = [first]
        self.heading = rng.uniform(0.0, 2.0 * math.pi) if heading is None else heading
        self.passages: list[Passage] = []
        self.geo0 = geo0
        self.length = 0.0
        self._committed = 0

    def floor(self) -> float:
        return float(self.nodes[-1][2] - self.sizes[-1][1])

    def extend(
        self,
        length: float,
        big_turns: bool = True,
        max_turn_deg: float = 40.0,
        climb_sd: float = 0.3,
        tries: int = 30,
    ) -> bool:
        """Add a piece ``length`` m long after a random turn; False if none fits."""
        for _ in range(tries):
            if big_turns and self.rng.random() < 0.35:
                turn = math.radians(self.rng.uniform(80.0, 100.0)) * self.rng.choice([-1.0, 1.0])
            else:
                turn = math.radians(self.rng.uniform(-max_turn_deg, max_turn_deg))
            if self.add(length, self.heading + turn, climb_sd):
                return True
        return False

    def add(self, length: float, heading: float, climb_sd: float = 0.3) -> bool:
        """Add a piece ``length`` m long heading ``heading`` rad; False if it does not fit."""
        nhw, nhh = self.size()
        floor = self.floor() + float(
            np.clip(self.rng.normal(0.0, climb_sd), -2 * climb_sd, 2 * climb_sd)
        )
        b = self.nodes[-1] + length * _heading(heading)
        b[2] = floor + nhh
        p = _passage(self.nodes[-1], b, (self.sizes[-1][0], nhw), (self.sizes[-1][1], nhh))
        if not self._fits(p):
            return False
        self.commit()
        self.passages.append(p)
        self.nodes.append(b)
        self.sizes.append((nhw, nhh))
        self.heading = heading
        self.length += length
        return True

    def add_passage(self, p: Passage, top_size: tuple[float, float]) -> bool:
        """Add a given piece (a raise) starting at the last node; False if it does not fit."""
        if not self._fits(p):
            return False
        self.commit()
        self.passages.append(p)
        self.nodes.append(np.asarray(p.end))
        self.sizes.append(top_size)
        self.length += p.direction()[1]
        return True

    def _fits(self, p: Passage) -> bool:
        pts, r, geo = _passage_samples(p, self.geo0 + self.length)
        return self.seen.clear(pts, r, self.branch, geo)

    def commit(self) -> None:
        """Put the pieces not yet in ``seen`` there (the newest one is checked against the
        older pieces only when the next one is added, so that a bend is not a conflict)."""
        geo = self.geo0
        for i, p in enumerate(self.passages):
            if i >= self._committed:
                pts, r, pgeo = _passage_samples(p, geo)
                self.seen.add(pts, r, self.branch, pgeo)
            geo += p.direction()[1]
        self._committed = len(self.passages)


def _mine_layout(rng: np.random.Generator, difficulty: float) -> Layout:
    """Drifts 2.5–4.5 m wide and 2.5–4 m high: a main drift 28–50 m long ending in a room,
    branches off it at junctions (dead ends, some with a bend), and one branch leading to a
    room-and-pillar section (2–3 × 2–3 pillars of rock between 3–4 m streets).

    The route: along the main drift, into the room-and-pillar section and round at least
    one pillar, back out, into a dead end and back (sometimes), and on to the room at the end.
    """
    width = (2.5, 4.5 - 1.0 * difficulty)
    height = (2.5, 4.0 - 0.5 * difficulty)

    def size() -> tuple[float, float]:
        return 0.5 * rng.uniform(*width), 0.5 * rng.uniform(*height)

    seen = _Footprints()
    main = _Chain(rng, size, seen, heading=0.0)
    n_main = int(rng.integers(4, 6))
    for _ in range(n_main):
        heading = float(np.clip(main.heading + math.radians(rng.uniform(-10.0, 10.0)), -0.3, 0.3))
        if not main.add(rng.uniform(7.0, 10.0), heading, climb_sd=0.2):
            raise _RetryError("the main drift does not fit")
    main.commit()
    main_geo = np.concatenate([[0.0], np.cumsum([p.direction()[1] for p in main.passages])])
    main_dir = _unit(main.nodes[-1] - main.nodes[0])
    passages = list(main.passages)
    chambers: list[Chamber] = []
    pillars: list[Lump] = []
    guides: list[Passage] = []

    # The room at the end of the main drift.
    c_half = (rng.uniform(3.5, 5.0), rng.uniform(3.0, 4.5), 0.5 * rng.uniform(3.2, 4.4))
    end_dir = _unit(main.nodes[-1] - main.nodes[-2])
    c_center = main.nodes[-1] + end_dir * (c_half[0] - 1.0)
    c_center[2] = main.floor() + c_half[2]
    end_room = Chamber(
        _vec3(c_center), c_half, math.degrees(math.atan2(end_dir[1], end_dir[0])), 0.25
    )
    chambers.append(end_room)
    pts = _chamber_samples(end_room)
    seen.add(pts, 0.71, 0, main_geo[-1] + np.linalg.norm(pts - main.nodes[-1], axis=1))

    side = float(rng.choice([-1.0, 1.0]))
    interior = list(range(1, n_main))
    k_pillar = int(rng.choice(interior))

    # The room-and-pillar section, off node k_pillar on one side.
    node = main.nodes[k_pillar]
    node_size = main.sizes[k_pillar]
    node_floor = float(node[2] - node_size[1])
    seen.attach[1] = float(main_geo[k_pillar])
    for _ in range(12):
        ang = math.atan2(main_dir[1], main_dir[0]) + side * math.pi / 2
        ang += math.radians(rng.uniform(-8.0, 8.0))
        bdir = _heading(ang)
        across = np.array([-bdir[1], bdir[0], 0.0])
        nx, ny = int(rng.integers(2, 4)), int(rng.integers(2, 4))
        ps, sw = rng.uniform(2.5, 3.5), rng.uniform(3.0, 4.0)
        hz = 0.5 * rng.uniform(2.8, 3.8)
        hx, hy = 0.5 * (nx * ps + (nx + 1) * sw), 0.5 * (ny * ps + (ny + 1) * sw)
        street_y = -hy + 0.5 * sw + np.arange(ny + 1) * (ps + sw)
        street_x = -hx + 0.5 * sw + np.arange(nx + 1) * (ps + sw)
        k_in = int(np.argmin(np.abs(street_y)))
        length_b = rng.uniform(6.0, 9.0)
        bhw, bhh = size()
        b_end = node + bdir * length_b
        b_end[2] = node_floor + bhh
        center = b_end + bdir * (hx - 0.5) - across * street_y[k_in]
        center[2] = node_floor + hz
        room = Chamber(_vec3(center), (hx, hy, hz), math.degrees(ang), 0.25)
        branch = _passage(node, b_end, (node_size[0], bhw), (node_size[1], bhh))
        bpts, br, bgeo = _passage_samples(branch, seen.attach[1])
        rpts = _chamber_samples(room)
        rgeo = bgeo[-1] + np.linalg.norm(rpts - b_end, axis=1)
        if seen.clear(bpts, br, 1, bgeo) and seen.clear(rpts, 0.71, 1, rgeo):
            break
    else:
        raise _RetryError("no room for the room-and-pillar section")
    passages.append(branch)
    chambers.append(room)
    seen.add(bpts, br, 1, bgeo)
    seen.add(rpts, 0.71, 1, rgeo)

    def local(x: float, y: float, z: float = 0.0) -> FloatArray:
        return center + bdir * x + across * y + np.array([0.0, 0.0, z])

    for ix in range(nx):
        for iy in range(ny):
            px = street_x[ix] + 0.5 * (ps + sw)
            py = street_y[iy] + 0.5 * (ps + sw)
            half = (0.5 * ps * rng.uniform(0.85, 1.1), 0.5 * ps * rng.uniform(0.85, 1.1), 3 * hz)
            yaw = math.degrees(ang) + rng.uniform(-6.0, 6.0)
            pillars.append(Lump(_vec3(local(px, py)), half, yaw, 4.0, 0.15))
    # Round the pillars: in along the entry street, across the far street to another street,
    # back along it, and across the near street to the way out.
    k_back = int(rng.choice([k for k in range(ny + 1) if k != k_in]))
    zr = node_floor + min(hz, bhh) - center[2]
    loop = [
        local(street_x[0], street_y[k_in], zr),
        local(street_x[-1], street_y[k_in], zr),
        local(street_x[-1], street_y[k_back], zr),
        local(street_x[0], street_y[k_back], zr),
        local(street_x[0], street_y[k_in], zr),
    ]
    pillar_route = [b_end, *loop, b_end]
    guides = [
        Passage(_vec3(a), _vec3(b), (0.5 * sw, 0.5 * sw), (hz, hz), 0.0, carved=False)
        for a, b in itertools.pairwise(loop)
    ]

    # Dead ends on the other side, some with a bend.
    dead_ends: dict[int, list[FloatArray]] = {}
    for k in interior:
        if k == k_pillar or rng.random() < 0.25:
            continue
        branch_id = len(seen.attach)
        seen.attach[branch_id] = float(main_geo[k])
        for _ in range(10):
            ang = math.atan2(main_dir[1], main_dir[0]) - side * math.radians(rng.uniform(60, 120))
            chain = _Chain(
                rng, size, seen, main.nodes[k], main.sizes[k], ang, branch_id, float(main_geo[k])
            )
            ok = chain.add(rng.uniform(5.0, 8.0), ang, climb_sd=0.1)
            if ok and rng.random() < 0.5:
                chain.extend(
                    rng.uniform(4.0, 7.0), big_turns=False, max_turn_deg=50.0, climb_sd=0.1
                )
            if ok:
                break
            chain.passages.clear()
        else:
            continue
        chain.commit()
        passages.extend(chain.passages)
        dead_ends[k] = chain.nodes
    if not dead_ends:
        raise _RetryError("no dead end fits")

    # The route: main drift, the detours, and the room at the end.
    route: list[FloatArray] = [main.nodes[0]]
    after = [k for k in sorted(dead_ends) if k > k_pillar]
    visit = after[0] if after and rng.random() < 0.7 else None
    for k in range(1, n_main + 1):
        route.append(main.nodes[k])
        if k == k_pillar:
            route.extend(pillar_route)
            route.append(main.nodes[k])
        if k == visit:
            route.extend(dead_ends[k][1:])
            route.extend(dead_ends[k][-2::-1])
    goal = np.array(end_room.center)
    goal[2] = main.nodes[-1][2]
    route.append(goal)
    layout = Layout(passages + guides, chambers, pillars, route)
    return _turned(layout, rng.uniform(0.0, 360.0))


def _shaft_layout(rng: np.random.Generator, difficulty: float) -> Layout:
    """A drift 8–15 m long, a raise (vertical, or 60–80° steep) 6–15 m high, a drift
    8–15 m long at the top; sometimes a second raise 6–10 m high and a short drift above."""
    width = (2.2, 3.5 - 0.6 * difficulty)
    height = (2.2, 3.2 - 0.5 * difficulty)

    def size() -> tuple[float, float]:
        return 0.5 * rng.uniform(*width), 0.5 * rng.uniform(*height)

    chain = _Chain(rng, size, _Footprints())

    def drift(length: float, pieces: int) -> None:
        for i in range(pieces):
            ok = (
                chain.extend(length / pieces, big_turns=False, max_turn_deg=50.0, climb_sd=0.15)
                if i
                else chain.add(length / pieces, chain.heading, climb_sd=0.15)
            ) or chain.extend(length / pieces, big_turns=False, max_turn_deg=180.0, climb_sd=0.15)
            if not ok:
                raise _RetryError("a drift of the shaft does not fit")

    def raise_(rise: float, vertical: bool) -> None:
        rhw = 0.5 * rng.uniform(2.2, 3.2 - 0.4 * difficulty)
        rhh = 0.5 * rng.uniform(2.2, 3.0)
        for _ in range(10):
            if vertical:
                d = np.array([0.0, 0.0, 1.0])
            else:
                el = math.radians(rng.uniform(60.0, 80.0))
                d = math.cos(el) * _heading(chain.heading + math.radians(rng.uniform(-30, 30)))
                d[2] = math.sin(el)
            a = chain.nodes[-1]
            p = _passage(a, a + d * (rise / d[2]), (rhw, rhw), (rhh, rhh))
            if chain.add_passage(p, size()):
                # The drift above leaves the raise in a new direction.
                chain.heading += math.radians(rng.uniform(90.0, 270.0))
                return
        raise _RetryError("the raise does not fit")

    drift(rng.uniform(8.0, 15.0), int(rng.integers(1, 3)))
    raise_(rng.uniform(6.0, 15.0), bool(rng.random() < 0.5))
    drift(rng.uniform(8.0, 15.0), int(rng.integers(1, 3)))
    if rng.random() < 0.4:
        raise_(rng.uniform(6.0, 10.0), bool(rng.random() < 0.5))
        drift(rng.uniform(5.0, 9.0), 1)
    chain.commit()
    return Layout(chain.passages, route=list(chain.nodes))


def _turned(layout: Layout, yaw_deg: float) -> Layout:
    """``layout`` turned by ``yaw_deg`` about the z axis through the origin."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def r(p: npt.ArrayLike) -> Vec3:
        return _vec3(rot @ np.asarray(p, dtype=np.float64))

    return Layout(
        [
            Passage(r(p.start), r(p.end), p.half_width, p.half_height, p.roughness_m, p.carved)
            for p in layout.passages
        ],
        [
            Chamber(r(c.center), c.half_size, c.yaw_deg + yaw_deg, c.roughness_m)
            for c in layout.chambers
        ],
        [
            Lump(r(q.center), q.half_size, q.yaw_deg + yaw_deg, q.exponent, q.roughness_m)
            for q in layout.pillars
        ],
        [rot @ p for p in layout.route],
    )


LAYOUTS: dict[str, Callable[[np.random.Generator, float], Layout]] = {
    "tunnel": _tunnel_layout,
    "mine": _mine_layout,
    "shaft": _shaft_layout,
}


def _add_narrowings(
    layout: Layout, rng: np.random.Generator, difficulty: float
) -> list[FloatArray]:
    """Split some passages at a narrowed node (1.5–1.8 m wide, at least 1.6 m high); returns
    the narrowed nodes (3,), metres, {w}."""
    carved = [i for i, p in enumerate(layout.passages) if p.carved and not p.steep]
    total = sum(layout.passages[i].direction()[1] for i in carved)
    n = min(_count(rng, NARROWINGS_PER_10M * difficulty * total / 10.0), len(carved))
    chosen = [i for i in rng.permutation(carved)[:n] if layout.passages[i].direction()[1] >= 5.0]
    out: list[Passage] = []
    nodes = []
    for i, p in enumerate(layout.passages):
        if i not in chosen:
            out.append(p)
            continue
        t = rng.uniform(0.35, 0.65)
        hw, hh = p.half_sizes(t)
        nhw = max(0.75, min(hw * rng.uniform(0.5, 0.75), 0.9))
        nhh = max(0.8, min(hh * rng.uniform(0.6, 0.85), hh))
        m = p.point(t)
        m[2] -= hh - nhh  # the floor stays where it is; the roof comes down
        nodes.append(m)
        out.append(
            _passage(np.asarray(p.start), m, (p.half_width[0], nhw), (p.half_height[0], nhh))
        )
        out.append(_passage(m, np.asarray(p.end), (nhw, p.half_width[1]), (nhh, p.half_height[1])))
    layout.passages = out
    return nodes


# --- the occupancy grid ---------------------------------------------------------------------


class _Grid:
    """A grid of cubic cells of side ``cell``; cell (i, j, k) spans origin + cell·[i, i+1) …"""

    def __init__(self, lo: FloatArray, hi: FloatArray, cell: float = CELL_M) -> None:
        self.cell = cell
        self.origin = np.floor(lo / cell) * cell - GRID_MARGIN_CELLS * cell
        top = np.ceil(hi / cell) * cell + GRID_MARGIN_CELLS * cell
        nx, ny, nz = (round(float(x)) for x in (top - self.origin) / cell)
        self.shape: tuple[int, int, int] = (nx, ny, nz)

    def slices(self, lo: FloatArray, hi: FloatArray) -> tuple[slice, slice, slice]:
        i0 = np.clip(np.floor((lo - self.origin) / self.cell).astype(int), 0, self.shape)
        i1 = np.clip(np.ceil((hi - self.origin) / self.cell).astype(int) + 1, 0, self.shape)
        return (slice(i0[0], i1[0]), slice(i0[1], i1[1]), slice(i0[2], i1[2]))

    def axes(self, sl: tuple[slice, slice, slice]) -> tuple[npt.NDArray[np.float32], ...]:
        """Cell-centre coordinates of a block, broadcastable: (n, 1, 1), (1, m, 1), (1, 1, k)."""
        out = []
        for axis, s in enumerate(sl):
            c = self.origin[axis] + (np.arange(s.start, s.stop) + 0.5) * self.cell
            shape = [1, 1, 1]
            shape[axis] = len(c)
            out.append(c.astype(np.float32).reshape(shape))
        return tuple(out)

    def index(self, points: FloatArray) -> npt.NDArray[np.int64]:
        """(N, 3) cell indices of ``points`` (N, 3), clipped to the grid."""
        i = np.floor((np.asarray(points).reshape(-1, 3) - self.origin) / self.cell).astype(np.int64)
        return np.clip(i, 0, np.asarray(self.shape) - 1)

    def lookup(self, grid: npt.NDArray[np.bool_], points: FloatArray) -> npt.NDArray[np.bool_]:
        i = self.index(points)
        return np.asarray(grid[i[:, 0], i[:, 1], i[:, 2]])


def _superellipse(
    a: npt.NDArray[np.float32],
    b: npt.NDArray[np.float32],
    c: npt.NDArray[np.float32],
    exponent: float | npt.NDArray[np.float32],
) -> npt.NDArray[np.float32]:
    return np.asarray((a**exponent + b**exponent + c**exponent) ** (1.0 / exponent))


def _passage_field(
    p: Passage, grid: _Grid, noise: npt.NDArray[np.float32]
) -> tuple[tuple[slice, slice, slice], npt.NDArray[np.float32]]:
    """The carving field of one passage on its block of the grid: < 1 is air."""
    a = np.asarray(p.start)
    d, length = p.direction()
    e1, e2 = _frame(d)
    reach = max(*p.half_width, *p.half_height) + 2.0 * p.roughness_m + 2.0 * grid.cell
    sl = grid.slices(np.minimum(a, p.end) - reach, np.maximum(a, p.end) + reach)
    X, Y, Z = grid.axes(sl)
    rx, ry, rz = X - np.float32(a[0]), Y - np.float32(a[1]), Z - np.float32(a[2])
    t = np.clip((rx * d[0] + ry * d[1] + rz * d[2]) / length, 0.0, 1.0).astype(np.float32)
    qx, qy, qz = rx - t * (length * d[0]), ry - t * (length * d[1]), rz - t * (length * d[2])
    u = np.abs(qx * e1[0] + qy * e1[1] + qz * e1[2])
    v = qx * e2[0] + qy * e2[1] + qz * e2[2]
    w = np.abs(qx * d[0] + qy * d[1] + qz * d[2])
    hw = p.half_width[0] + t * (p.half_width[1] - p.half_width[0])
    hh = p.half_height[0] + t * (p.half_height[1] - p.half_height[0])
    au, av, aw = u / hw, np.abs(v) / hh, w / hw
    if p.steep:
        g = _superellipse(au, av, aw, STEEP_EXPONENT)
    else:
        g = _superellipse(
            au, av, aw, np.where(v < 0, FLOOR_EXPONENT, ROOF_EXPONENT).astype(np.float32)
        )
    # The rock moves by up to roughness metres along the point's own direction from the axis.
    r_dir = (u + np.abs(v) + w + 1e-3) / (au + av + aw + 1e-3 / hw)
    return sl, np.asarray(g + p.roughness_m * noise[sl] / r_dir, dtype=np.float32)


def _box_like_field(
    center: Vec3,
    half: Vec3,
    yaw_deg: float,
    exponents: tuple[float, float, float],
    roughness: float,
    grid: _Grid,
    noise: npt.NDArray[np.float32],
) -> tuple[tuple[slice, slice, slice], npt.NDArray[np.float32]]:
    """The superellipsoid field (< 1 inside) of a room or a lump on its block of the grid.

    ``exponents`` = (horizontal, below centre, above centre).
    """
    c = np.asarray(center)
    reach_xy = math.hypot(half[0], half[1]) + 2.0 * roughness + 2.0 * grid.cell
    reach = np.array([reach_xy, reach_xy, half[2] + 2.0 * roughness + 2.0 * grid.cell])
    sl = grid.slices(c - reach, c + reach)
    X, Y, Z = grid.axes(sl)
    cs, sn = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    rx, ry, rz = X - np.float32(c[0]), Y - np.float32(c[1]), Z - np.float32(c[2])
    qx = np.abs(cs * rx + sn * ry)
    qy = np.abs(-sn * rx + cs * ry)
    ax, ay, az = qx / half[0], qy / half[1], np.abs(rz) / half[2]
    e_h, e_lo, e_hi = exponents
    gh = (ax**e_h + ay**e_h) ** (1.0 / e_h)
    ev = np.where(rz < 0, e_lo, e_hi).astype(np.float32)
    g = (gh**ev + az**ev) ** (1.0 / ev)
    r_dir = (qx + qy + np.abs(rz) + 1e-3) / (ax + ay + az + 1e-3 / max(half))
    return sl, np.asarray(g + roughness * noise[sl] / r_dir, dtype=np.float32)


def _carve(layout: Layout, grid: _Grid, noise: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """The carving field over the whole grid: < 1 is air, rooms and passages united, then the
    pillars taken out again."""
    f = np.full(grid.shape, 3.0, dtype=np.float32)
    for p in layout.passages:
        if p.carved:
            sl, g = _passage_field(p, grid, noise)
            np.minimum(f[sl], g, out=f[sl])
    for c in layout.chambers:
        sl, g = _box_like_field(
            c.center, c.half_size, c.yaw_deg, (6.0, 8.0, 2.5), c.roughness_m, grid, noise
        )
        np.minimum(f[sl], g, out=f[sl])
    _add_lumps(f, layout.pillars, grid, noise)
    return f


def _add_lumps(
    f: npt.NDArray[np.float32], lumps: Sequence[Lump], grid: _Grid, noise: npt.NDArray[np.float32]
) -> None:
    for q in lumps:
        e = q.exponent
        sl, g = _box_like_field(
            q.center, q.half_size, q.yaw_deg, (e, e, e), q.roughness_m, grid, noise
        )
        np.maximum(f[sl], 2.0 - g, out=f[sl])


def _layout_bounds(layout: Layout) -> tuple[FloatArray, FloatArray]:
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for p in layout.passages:
        r = max(*p.half_width, *p.half_height) + 2.0 * p.roughness_m + CELL_M
        lo = np.minimum(lo, np.minimum(p.start, p.end) - r)
        hi = np.maximum(hi, np.maximum(p.start, p.end) + r)
    for c in layout.chambers:
        reach = np.array([math.hypot(*c.half_size[:2])] * 2 + [c.half_size[2]])
        reach += 2.0 * c.roughness_m
        lo = np.minimum(lo, np.asarray(c.center) - reach)
        hi = np.maximum(hi, np.asarray(c.center) + reach)
    return lo, hi


def _probe(
    free: npt.NDArray[np.bool_],
    grid: _Grid,
    p: FloatArray,
    direction: FloatArray,
    max_m: float = 8.0,
) -> float:
    """Distance from ``p`` along the unit ``direction`` to the first rock cell, metres."""
    s = np.arange(0.0, max_m, 0.25 * grid.cell)
    hit = ~grid.lookup(free, p[None, :] + s[:, None] * direction[None, :])
    i = int(np.argmax(hit))
    return float(s[i]) if hit[i] else max_m


# --- clutter --------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Station:
    """A place on a passage's centreline where a piece of clutter may go."""

    point: FloatArray
    d: FloatArray
    e1: FloatArray
    e2: FloatArray
    steep: bool
    straight: bool  # STRAIGHT_MARGIN_M or more from the passage's ends (for doorways)


def _stations(layout: Layout, rng: np.random.Generator, keep_clear: FloatArray) -> list[_Station]:
    """Stations every metre along every passage and guide, shuffled; none within
    ``CLUTTER_FREE_ENDS_M`` of ``keep_clear`` (K, 3) (the spawn, the goal, narrowings)."""
    out = []
    for p in layout.passages:
        d, length = p.direction()
        e1, e2 = _frame(d)
        for s in np.arange(1.0, length - 0.5, 1.0):
            pt = p.point(s / length)
            if np.linalg.norm(keep_clear - pt, axis=1).min() < CLUTTER_FREE_ENDS_M:
                continue
            straight = bool(p.carved and STRAIGHT_MARGIN_M <= s <= length - STRAIGHT_MARGIN_M)
            out.append(_Station(pt, d, e1, e2, p.steep, straight))
    order = rng.permutation(len(out))
    return [out[i] for i in order]


class _StationPicker:
    """Hands out stations in their shuffled order, each at most once and none within
    ``CLUTTER_SPACING_M`` of one already handed out."""

    def __init__(self, stations: list[_Station]) -> None:
        self.stations = stations
        self.used: list[FloatArray] = []

    def take(self, want: Callable[[_Station], bool]) -> _Station | None:
        for i, st in enumerate(self.stations):
            if not want(st):
                continue
            if (
                self.used
                and np.linalg.norm(np.asarray(self.used) - st.point, axis=1).min()
                < CLUTTER_SPACING_M
            ):
                continue
            self.used.append(st.point)
            del self.stations[i]
            return st
        return None


class _Probes(NamedTuple):
    left: float  # along −e1
    right: float  # along +e1
    down: float  # along −z (or −e2 in a steep passage)
    up: float


def _probes(
    free: npt.NDArray[np.bool_], grid: _Grid, st: _Station, p: FloatArray | None = None
) -> _Probes:
    q = st.point if p is None else p
    vert = st.e2 if st.steep else np.array([0.0, 0.0, 1.0])
    return _Probes(
        _probe(free, grid, q, -st.e1),
        _probe(free, grid, q, st.e1),
        _probe(free, grid, q, -vert),
        _probe(free, grid, q, vert),
    )


def _hanging_rock(
    free: npt.NDArray[np.bool_], grid: _Grid, st: _Station, rng: np.random.Generator
) -> Lump | None:
    """A rock hanging 0.3–0.8 m from the roof, leaving ≥ 1.5 m beneath it."""
    pr = _probes(free, grid, st)
    height = pr.up + pr.down
    if height < 2.0:
        return None
    u = rng.uniform(-0.6, 0.6) * min(pr.left, pr.right)
    p = st.point + u * st.e1
    roof = p[2] + _probe(free, grid, p, np.array([0.0, 0.0, 1.0]))
    floor = p[2] - _probe(free, grid, p, np.array([0.0, 0.0, -1.0]))
    room = min(0.8, roof - floor - 1.5)  # it leaves 1.5 m beneath it
    if room < 0.3:
        return None
    drop = rng.uniform(0.3, room)
    hz = drop + 0.35
    center = (p[0], p[1], roof - drop + hz)
    half = (rng.uniform(0.3, 0.6), rng.uniform(0.3, 0.6), hz)
    return Lump(_vec3(center), half, rng.uniform(0.0, 180.0), 2.0, 0.06)


def _gaps_ok(left: float, right: float, lo: float, hi: float) -> bool:
    """Whether an object across [lo, hi] of the lateral interval [−left, right] leaves
    ``MIN_OPENING_M`` free on one side."""
    return max(lo + left, right - hi) >= MIN_OPENING_M + 0.1


def _fallen_block(
    free: npt.NDArray[np.bool_], grid: _Grid, st: _Station, rng: np.random.Generator
) -> list[Obstacle]:
    """A block of rock fallen to the floor, against a wall or in the middle."""
    pr = _probes(free, grid, st)
    sx, sy, sz = rng.uniform(0.4, 1.0), rng.uniform(0.4, 1.0), rng.uniform(0.3, 0.7)
    r = 0.5 * math.hypot(sx, sy)
    if pr.left + pr.right < r:
        return []
    for _ in range(4):
        u = rng.uniform(-pr.left + 0.5 * r, pr.right - 0.5 * r)
        above = pr.up + pr.down - sz
        if _gaps_ok(pr.left, pr.right, u - r, u + r) or above >= MIN_OPENING_M + 0.3:
            break
    else:
        return []
    p = st.point + u * st.e1
    floor = p[2] - _probe(free, grid, p, np.array([0.0, 0.0, -1.0]))
    sink = 0.15
    return [
        Box((p[0], p[1], floor - sink + 0.5 * (sz + sink)), (sx, sy, sz + sink), rng.uniform(0, 90))
    ]


def _prop(
    free: npt.NDArray[np.bool_], grid: _Grid, st: _Station, rng: np.random.Generator
) -> list[Obstacle]:
    """A thin vertical prop (r 0.08–0.12 m) from the floor to the roof."""
    pr = _probes(free, grid, st)
    radius = rng.uniform(0.08, 0.12)
    if pr.left + pr.right < 0.4 + 2 * radius:
        return []
    for _ in range(4):
        u = rng.uniform(-pr.left + 0.2, pr.right - 0.2)
        if _gaps_ok(pr.left, pr.right, u - radius, u + radius):
            break
    else:
        return []
    p = st.point + u * st.e1
    top = p[2] + _probe(free, grid, p, np.array([0.0, 0.0, 1.0])) + 0.3
    bottom = p[2] - _probe(free, grid, p, np.array([0.0, 0.0, -1.0])) - 0.3
    return [Cylinder((p[0], p[1], 0.5 * (top + bottom)), radius, top - bottom)]


def _cable(
    free: npt.NDArray[np.bool_], grid: _Grid, st: _Station, rng: np.random.Generator
) -> list[Obstacle]:
    """A cable (r 1.5–3 cm) across the passage, slanted, high up or at a height the RMF has to
    fly over or under; its ends are in the rock."""
    pr = _probes(free, grid, st)
    radius = rng.uniform(0.015, 0.03)
    if st.steep:
        # Across a raise: the RMF passes beside it.
        if pr.down + pr.up < 0.4:
            return []
        v = rng.uniform(-pr.down + 0.2, pr.up - 0.2)
        if not _gaps_ok(pr.down, pr.up, v - radius, v + radius):
            return []
        center = st.point + v * st.e2 + 0.5 * (pr.right - pr.left) * st.e1
        axis = st.e1
        length = pr.left + pr.right + 1.2
        return [Cylinder(_vec3(center), radius, length, _axis(axis))]
    height = pr.up + pr.down
    floor = st.point[2] - pr.down
    if height < MIN_OPENING_M + 0.45 or pr.left + pr.right > MAX_CABLE_SPAN_M:
        return []
    z = floor + rng.uniform(0.4, height - 0.2)
    if max(z - floor, floor + height - z) < MIN_OPENING_M + 0.2:
        z = floor + height - 0.25
    yaw = math.radians(rng.uniform(-25.0, 25.0))
    tilt = math.radians(rng.uniform(-8.0, 8.0))
    d_h = _unit([st.d[0], st.d[1], 0.0])
    across = _unit([st.e1[0], st.e1[1], 0.0])
    axis = math.cos(yaw) * across + math.sin(yaw) * d_h
    axis = _unit(axis * math.cos(tilt) + np.array([0.0, 0.0, math.sin(tilt)]))
    center = st.point + 0.5 * (pr.right - pr.left) * st.e1
    center[2] = z
    length = (pr.left + pr.right + 1.2) / max(math.cos(yaw), 0.5)
    # Its lowest end must stay clear of a path under it (the tilt brings one end down).
    return [Cylinder(_vec3(center), radius, length, _axis(axis))]


def _pipe(
    free: npt.NDArray[np.bool_], grid: _Grid, p: Passage, rng: np.random.Generator
) -> list[Obstacle]:
    """A pipe (r 8–20 cm) along one wall of a passage, at a height between floor and roof."""
    d, length = p.direction()
    if length < 4.0:
        return []
    e1, e2 = _frame(d)
    side = float(rng.choice([-1.0, 1.0]))
    radius = rng.uniform(0.08, 0.2)
    hh = min(p.half_height)
    v = rng.uniform(-0.6, 0.5) * hh
    walls = [_probe(free, grid, p.point(t) + v * e2, side * e1) for t in np.linspace(0.1, 0.9, 7)]
    offset = float(np.percentile(walls, 25)) - radius - 0.03
    if offset < 0.5:
        return []
    mid = p.point(0.5) + v * e2 + side * offset * e1
    return [Cylinder(_vec3(mid), radius, 0.9 * length, _axis(d))]


def _doorway(
    free: npt.NDArray[np.bool_], grid: _Grid, st: _Station, rng: np.random.Generator
) -> list[Obstacle]:
    """A wall across a horizontal passage, 0.2–0.35 m thick, with an opening at least
    ``MIN_OPENING_M`` wide and 1.6 m high standing on the floor; the wall's edges are in the
    rock."""
    if st.steep or not st.straight or abs(st.d[2]) > 0.15:
        return []
    pr = _probes(free, grid, st)
    width, height = pr.left + pr.right, pr.up + pr.down
    ow = min(rng.uniform(MIN_OPENING_M, 1.8), width - 0.5)
    oh = min(rng.uniform(1.7, 2.2), height - 0.25)
    if ow < MIN_OPENING_M or oh < 1.6:
        return []
    uo = rng.uniform(-pr.left + 0.25 + 0.5 * ow, pr.right - 0.25 - 0.5 * ow)
    base = st.point + uo * st.e1
    floor_o = base[2] - _probe(free, grid, base, np.array([0.0, 0.0, -1.0]))
    if floor_o + oh > st.point[2] + pr.up - 0.1:
        return []
    floor = min(floor_o, st.point[2] - pr.down) - 0.5
    top = st.point[2] + pr.up + 1.0
    thick = rng.uniform(0.2, 0.35)
    d_h = _unit([st.d[0], st.d[1], 0.0])
    yaw = math.degrees(math.atan2(d_h[1], d_h[0]))
    e1 = _unit([st.e1[0], st.e1[1], 0.0])

    def box(u0: float, u1: float, z0: float, z1: float) -> Box:
        c = st.point + 0.5 * (u0 + u1) * e1
        return Box((c[0], c[1], 0.5 * (z0 + z1)), (thick, u1 - u0, z1 - z0), yaw)

    right = pr.right + 1.0
    left = -pr.left - 1.0
    return [
        box(uo + 0.5 * ow, right, floor, top),
        box(left, uo - 0.5 * ow, floor, top),
        box(uo - 0.5 * ow, uo + 0.5 * ow, floor_o + oh, top),
    ]


def _place_clutter(
    free: npt.NDArray[np.bool_],
    grid: _Grid,
    layout: Layout,
    picker: _StationPicker,
    rng: np.random.Generator,
    difficulty: float,
    kinds: Sequence[str],
    pipes: bool,
) -> tuple[list[list[Obstacle]], dict[str, int]]:
    """The clutter primitives of ``kinds`` (of "doorway", "block", "prop", "cable") and, with
    ``pipes``, the pipes, grouped by item (a doorway is three boxes), and their counts."""
    carved = [p for p in layout.passages if p.carved]
    total = sum(p.direction()[1] for p in layout.passages)
    per10 = difficulty * total / 10.0
    items: list[list[Obstacle]] = []
    counts: dict[str, int] = {}
    placers: list[tuple[str, Callable[..., list[Obstacle]], Callable[[_Station], bool]]] = [
        p
        for p in (
            ("doorway", _doorway, lambda s: s.straight and not s.steep),
            ("block", _fallen_block, lambda s: not s.steep),
            ("prop", _prop, lambda s: not s.steep),
            ("cable", _cable, lambda s: True),
        )
        if p[0] in kinds
    ]
    wanted: list[int] = []
    for i, (name, _, _) in enumerate(placers):
        n = _count(rng, CLUTTER_PER_10M[name] * per10)
        if name == "doorway" and difficulty >= 0.5:
            n += 1
        wanted.extend([i] * n)
        counts[name] = 0
    # In a random order, so that no kind is left without stations by the kinds before it; a
    # station that does not fit the item (too narrow for a doorway) gives way to the next.
    for i in rng.permutation(np.asarray(wanted, dtype=np.int64)):
        name, place, want = placers[int(i)]
        for _ in range(6):
            st = picker.take(want)
            if st is None:
                break
            item = place(free, grid, st, rng)
            if item:
                items.append(item)
                counts[name] += 1
                break
    if pipes:
        counts["pipe"] = 0
        for p in carved:
            if rng.random() < PIPE_CHANCE * difficulty:
                item = _pipe(free, grid, p, rng)
                if item:
                    items.append(item)
                    counts["pipe"] += 1
    return items, counts


class _Raster(NamedTuple):
    """The cells of one clutter item: a block of the grid and its mask there."""

    block: tuple[slice, slice, slice]
    mask: npt.NDArray[np.bool_]


def _count(rng: np.random.Generator, mean: float) -> int:
    """A count whose mean is ``mean``: its integer part, plus one with the fraction's odds
    (a Poisson count would leave a hard world empty one time in ten)."""
    return math.floor(mean + rng.uniform())


def _rasterise(item: Sequence[Obstacle], grid: _Grid) -> _Raster:
    """Cells whose centre is within half a cell of one of ``item``'s boxes and cylinders."""
    from rmfcli.sim.clearance import signed_distance
    from rmfcli.sim.mesh import obstacle_mesh

    v = np.concatenate([obstacle_mesh(o)[0] for o in item])
    sl = grid.slices(v.min(axis=0) - grid.cell, v.max(axis=0) + grid.cell)
    X, Y, Z = grid.axes(sl)
    pts = np.stack(np.broadcast_arrays(X, Y, Z), axis=-1).reshape(-1, 3).astype(np.float64)
    near = signed_distance(pts, list(item)) < 0.5 * grid.cell
    return _Raster(sl, near.reshape(X.shape[0], Y.shape[1], Z.shape[2]))


def _air(free: npt.NDArray[np.bool_], rasters: Sequence[_Raster]) -> npt.NDArray[np.bool_]:
    air = free.copy()
    for r in rasters:
        air[r.block] &= ~r.mask
    return air


# --- waypoints ------------------------------------------------------------------------------


def _pick_waypoints(
    route: FloatArray,
    clearance_of: Callable[[FloatArray], FloatArray],
    air: npt.NDArray[np.bool_],
    grid: _Grid,
) -> tuple[FloatArray, FloatArray]:
    """The spawn and waypoints (1 + M, 3) along ``route`` and their arc lengths (1 + M,).

    Candidates every quarter metre of arc, on the centreline and 0.4 m to either side or
    0.35 m up and down; a candidate counts when it is ``WAYPOINT_CLEARANCE_M`` (plus a margin)
    from every solid. Legs are the route split evenly into pieces of at most
    ``WAYPOINT_TARGET_SPACING_M``; each waypoint is the best candidate within 2 m of its
    target and 5–10 m of arc after the previous one: the clearest, nearest its target, whose
    straight leg from the previous waypoint crosses the least rock.
    """
    pts, s, tangent = resample(route, 0.25)
    offsets = []
    for t in tangent:
        e1, e2 = _frame(t)
        up = e2 if abs(t[2]) > STEEP_SINE else np.array([0.0, 0.0, 1.0])
        offsets.append([np.zeros(3), 0.4 * e1, -0.4 * e1, 0.35 * up, -0.35 * up])
    cand = (pts[:, None, :] + np.asarray(offsets)).reshape(-1, 3)
    cand_s = np.repeat(s, 5)
    penalty = np.tile([0.0, 0.05, 0.05, 0.05, 0.05], len(s))
    clear = clearance_of(cand)
    ok = clear >= WAYPOINT_CLEARANCE_M + _SELECTION_MARGIN_M
    total = s[-1]

    def best(lo: float, hi: float, target: float, prev: FloatArray | None) -> int | None:
        idx = np.nonzero(ok & (cand_s >= lo - 1e-9) & (cand_s <= hi + 1e-9))[0]
        if not len(idx):
            return None
        score = np.minimum(clear[idx], 1.2) - 0.15 * np.abs(cand_s[idx] - target) - penalty[idx]
        if prev is not None:
            f = np.linspace(0.0, 1.0, 24)
            chords = prev[None, None, :] + f[None, :, None] * (cand[idx] - prev)[:, None, :]
            rock = 1.0 - grid.lookup(air, chords.reshape(-1, 3)).reshape(len(idx), -1).mean(axis=1)
            score -= 1.5 * rock
        return int(idx[np.argmax(score)])

    lo_s, hi_s = WAYPOINT_SPACING_M
    first = best(0.0, min(3.0, total), 0.0, None)
    if first is None:
        first = best(0.0, min(6.0, total), 0.0, None)
    if first is None:
        raise _RetryError("no clear spawn at the route's start")
    chosen = [first]
    start = cand_s[first]
    n = max(1, math.ceil((total - start) / WAYPOINT_TARGET_SPACING_M))
    spacing = (total - start) / n
    for k in range(1, n + 1):
        prev_s, prev = cand_s[chosen[-1]], cand[chosen[-1]]
        target = start + k * spacing
        last = k == n
        lo = max(prev_s + (0.5 if last else lo_s), target - 2.0)
        hi = min(prev_s + hi_s, target + 2.0, total)
        pick = best(lo, hi, target, prev)
        if pick is None:
            pick = best(prev_s + (0.5 if last else lo_s), min(prev_s + hi_s, total), target, prev)
        if pick is None:
            raise _RetryError(
                f"no clear waypoint {prev_s + lo_s:.1f}–{prev_s + hi_s:.1f} m along the route"
            )
        chosen.append(pick)
    return cand[chosen], cand_s[chosen]


def _passable_labels(air: npt.NDArray[np.bool_], grid: _Grid) -> npt.NDArray[np.int32]:
    """Face-connected components (1, 2, …; 0 elsewhere) of the cells ``PASSABLE_M`` or more
    from the nearest cell that is not air (centre to centre)."""
    reach = PASSABLE_M / grid.cell
    r = math.ceil(reach) - 1
    # Every offset shorter than the reach must be air: an erosion (exactly the Euclidean
    # distance transform's ≥ test, at a fraction of its cost).
    o = np.arange(-r, r + 1)
    ball = (o[:, None, None] ** 2 + o[None, :, None] ** 2 + o[None, None, :] ** 2) < reach**2
    passable = ndimage.binary_erosion(air, structure=ball, border_value=0)
    labels, _ = ndimage.label(passable)
    return np.asarray(labels, dtype=np.int32)


def _unreached(labels: npt.NDArray[np.int32], grid: _Grid, points: FloatArray) -> list[int]:
    """Indices of ``points`` that do not reach ``points[0]`` through passable cells (each point
    joins the passable cells within 0.5 m of it); all of them if the first reaches none."""
    reach = round(0.5 / grid.cell)
    found = []
    for p in points:
        i = grid.index(p[None])[0]
        sl = tuple(slice(max(c - reach, 0), c + reach + 1) for c in i)
        found.append(set(np.unique(labels[sl]).tolist()) - {0})
    return [k for k, f in enumerate(found) if not f & found[0]]


def _blockers(
    labels: npt.NDArray[np.int32], rasters: Sequence[_Raster], start_labels: set[int]
) -> list[int]:
    """Indices of the clutter items that border both the start's passable component and
    another one: the items that may be what separates them."""
    pad = round(PASSABLE_M / CELL_M) + 2
    out = []
    for i, r in enumerate(rasters):
        sl = tuple(
            slice(max(s.start - pad, 0), min(s.stop + pad, n))
            for s, n in zip(r.block, labels.shape, strict=True)
        )
        mask = np.zeros(tuple(s.stop - s.start for s in sl), dtype=bool)
        inner = tuple(
            slice(s.start - o.start, s.stop - o.start) for s, o in zip(r.block, sl, strict=True)
        )
        mask[inner] = r.mask
        near = ndimage.binary_dilation(mask, iterations=pad)
        seen = set(np.unique(labels[sl][near]).tolist()) - {0}
        if seen & start_labels and seen - start_labels:
            out.append(i)
    return out


# --- the pipeline ---------------------------------------------------------------------------


def _build(
    kind: str, seed: int, difficulty: float, attempt: int, rng: np.random.Generator, t0: float
) -> GeneratedWorld:
    from rmfcli.sim.clearance import signed_distance
    from rmfcli.sim.world_file import check_world

    layout = LAYOUTS[kind](rng, difficulty)
    narrowings = _add_narrowings(layout, rng, difficulty)
    route = np.asarray(layout.route, dtype=np.float64)
    grid = _Grid(*_layout_bounds(layout))
    noise = np.zeros(grid.shape, dtype=np.float32)
    for spacing, weight in NOISE_OCTAVES:
        noise += np.float32(weight) * voxel_mesh.value_noise(grid.shape, grid.cell, spacing, rng)
    field_ = _carve(layout, grid, noise)
    start_cell = tuple(int(c) for c in grid.index(route[:1])[0])
    free = field_ < 1.0
    if not free[start_cell]:
        raise _RetryError("the route's start is not in the carved space")
    free = voxel_mesh.keep_component(free, start_cell)  # type: ignore[arg-type]

    picker = _StationPicker(_stations(layout, rng, np.vstack([route[[0, -1]], *narrowings])))
    # Doorways first: they need the few long straight stretches, which the rest would take.
    items, counts = _place_clutter(free, grid, layout, picker, rng, difficulty, ["doorway"], False)
    hanging: list[Lump] = []
    total_m = sum(p.direction()[1] for p in layout.passages)
    for _ in range(_count(rng, CLUTTER_PER_10M["hanging_rock"] * difficulty * total_m / 10.0)):
        st = picker.take(lambda s: not s.steep and s.straight)
        if st is None:
            break
        rock = _hanging_rock(free, grid, st, rng)
        if rock is not None:
            hanging.append(rock)
    if hanging:
        _add_lumps(field_, hanging, grid, noise)
        free &= field_ < 1.0
    # One-cell slivers of air or rock would fold over when smoothed.
    cross = ndimage.generate_binary_structure(3, 1)
    free = ndimage.binary_closing(ndimage.binary_opening(free, cross), cross)
    if not free[start_cell]:
        raise _RetryError("the route's start is not in the carved space")
    free = voxel_mesh.make_manifold(free, start_cell)  # type: ignore[arg-type]
    vertices, triangles = voxel_mesh.surface_mesh(
        free, grid.origin, grid.cell, SMOOTHING_ITERATIONS, field_
    )
    rock_mesh = MeshSolid(vertices, triangles, name=f"{kind} rock")

    more, more_counts = _place_clutter(
        free, grid, layout, picker, rng, difficulty, ["block", "prop", "cable"], True
    )
    items += more
    counts |= more_counts
    counts["hanging_rock"] = len(hanging)
    counts["narrowing"] = len(narrowings)
    rasters = [_rasterise(item, grid) for item in items]
    clutter = [o for item in items for o in item]
    solids: list[Obstacle] = [rock_mesh, *clutter]
    points, points_s = _pick_waypoints(
        route, lambda q: signed_distance(q, solids), _air(free, rasters), grid
    )
    # The safety net: clutter that leaves no way through is taken out again (an item beside
    # both sides of the break, or, failing that, the last one placed).
    while True:
        labels = _passable_labels(_air(free, rasters), grid)
        bad = _unreached(labels, grid, points)
        if not bad:
            break
        if not items:
            raise _RetryError("the rock leaves no way through")
        reach = round(0.5 / grid.cell)
        i0 = grid.index(points[:1])[0]
        start_labels = set(
            np.unique(labels[tuple(slice(max(c - reach, 0), c + reach + 1) for c in i0)]).tolist()
        ) - {0}
        drop = _blockers(labels, rasters, start_labels) or [len(items) - 1]
        for i in sorted(drop, reverse=True):
            del items[i], rasters[i]
        counts["removed"] = counts.get("removed", 0) + len(drop)
    clutter = [o for item in items for o in item]
    # In the order a world file lists them (boxes, cylinders, meshes), so that a generated
    # world saved and loaded again is equal to itself.
    boxes = [o for o in clutter if isinstance(o, Box)]
    cylinders = [o for o in clutter if isinstance(o, Cylinder)]
    world = World(
        name=f"{kind}-{seed}-d{difficulty:g}",
        obstacles=(*boxes, *cylinders, rock_mesh),
        floor_size=None,
        spawn=_vec3(points[0]),
        waypoints=tuple(_vec3(p) for p in points[1:]),
    )
    try:
        check_world(world)
    except WorldError as err:
        raise _RetryError(str(err)) from err
    return GeneratedWorld(
        world, rock_mesh, route, points_s, layout, counts, attempt, time.perf_counter() - t0
    )
