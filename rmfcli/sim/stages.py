"""The randomised training stages (SPEC §6, thesis §6.7, Tables 7.1–7.2) and the tracking
sessions (§7.4, Tables 7.4–7.5).

A stage draws a new obstacle layout each epoch and a new spawn and goal each episode. Spawn and
goal are never in contact with an obstacle (clear by ``SPAWN_CLEARANCE_M``) nor below the floor,
and the goal lies within δ_max of the spawn.

Stages 1–4 are the thesis'. Stage 5 (the project's, docs/training.md) is confined space: each
epoch a generated tunnel, mine or shaft (``rmfcli.sim.generate``) of random difficulty, each
episode one to three consecutive legs of its planner-like route, either way along it, the way
a mission flies them (a waypoint is passed within δ_r = 0.45 m, as in the worlds). World seeds of training stay below
``TRAINING_WORLD_SEEDS``; the benchmark suites use seeds above it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from rmfcli.errors import ConfigError
from rmfcli.rewards import TRACKING_Q, TRACKING_R, RewardParams
from rmfcli.sim.clearance import signed_distance
from rmfcli.sim.world import FLOOR_SINK_M, Box, Obstacle, World, named_shape

FLOOR_SIZE_M = 20.0
WALL_HEIGHT_M = 10.0
WALL_THICKNESS_M = 0.3
# The RMF's collision box has a half-diagonal of 0.22 m; 0.5 m keeps spawn and goal clearly free.
SPAWN_CLEARANCE_M = 0.5
SPAWN_Z_RANGE_M = (0.5, 4.0)
GOAL_Z_RANGE_M = (0.3, 4.0)
# Stage 1 puts half of its goals near the floor, so that the distance features matter (§8.2).
LOW_GOAL_FRACTION = 0.5
LOW_GOAL_Z_RANGE_M = (0.3, 1.0)
MIN_GOAL_DISTANCE_M = 0.5
# Obstacles of a layout keep this far apart (between footprints), so that passages stay open.
OBSTACLE_GAP_M = 1.2


@dataclass(frozen=True)
class StageSpec:
    """One curriculum stage: its layout, epochs and reward parameters.

    Attributes:
        stage: 1…5.
        epochs: epochs of 2,000 steps the thesis trained it for.
        delta_max_m: largest spawn-to-goal distance, metres.
        walls: whether the 20 × 20 m floor is walled in.
        shapes: the named shapes of one layout (re-shuffled every epoch).
        reward: the stage's reward parameters (Table 7.2).
        confined: the layout is a generated confined world and episodes are its legs
            (``delta_max_m`` is then the longest leg).
    """

    stage: int
    epochs: int
    delta_max_m: float
    walls: bool
    shapes: tuple[str, ...]
    reward: RewardParams
    confined: bool = False


def _oa_reward(r: float, sigmas: tuple[float, float, float], delta_r: float) -> RewardParams:
    return RewardParams(
        r_goal=r, r_collision=r, sigma_stack=sigmas, delta_r_m=delta_r, delta_v_mps=0.3
    )


STAGES: dict[int, StageSpec] = {
    1: StageSpec(1, 750, 4.0, False, (), _oa_reward(10.0, (0.15, 0.20, 0.15), 0.25)),
    2: StageSpec(2, 500, 5.0, True, ("pillar",) * 9, _oa_reward(20.0, (0.16, 0.21, 0.16), 0.30)),
    3: StageSpec(3, 500, 6.0, True, ("pillar",) * 14, _oa_reward(30.0, (0.17, 0.22, 0.17), 0.30)),
    4: StageSpec(
        4,
        500,
        6.0,
        True,
        ("u-block", "t-block", "t-block", "pyramid", "pyramid", "pillar", "pillar", "pillar"),
        _oa_reward(30.0, (0.18, 0.22, 0.18), 0.35),
    ),
    5: StageSpec(5, 500, 12.0, False, (), _oa_reward(30.0, (0.18, 0.22, 0.18), 0.35), True),
}
# Training draws generated worlds with seeds below this; the benchmark suites use seeds above.
TRAINING_WORLD_SEEDS = 1_000_000
# Part of the confined stage's epochs flown in a stage-4 layout instead, so that the open
# fields of the thesis' worlds are not forgotten while confined space is learnt.
OPEN_LAYOUT_FRACTION = 0.25
# A confined-stage episode flies 1 to this many consecutive legs of the route.
MAX_LEGS = 3
# Jitter of a leg's start around its waypoint, metres (kept ``SPAWN_CLEARANCE_M`` from rock).
LEG_START_JITTER_M = 0.5

_TRACKING_BASE = RewardParams(
    q=TRACKING_Q, r=TRACKING_R, r_goal=10.0, r_collision=10.0, delta_r_m=0.25, delta_v_mps=0.3
)
TRACKING_SESSIONS: dict[int, tuple[int, RewardParams]] = {
    1: (750, replace(_TRACKING_BASE, tracking_weight=0.0)),
    2: (
        500,
        replace(
            _TRACKING_BASE, r_outside=0.11, sigma_te=5.0, delta_track_m=1.0, tracking_weight=1.0
        ),
    ),
}
TRACKING_DELTA_MAX_M = 4.0


def get_stage(stage: int) -> StageSpec:
    if stage not in STAGES:
        raise ConfigError(f"unknown stage {stage!r}; stages are 1, 2, 3, 4, 5")
    return STAGES[stage]


def get_session(session: int) -> tuple[int, RewardParams]:
    if session not in TRACKING_SESSIONS:
        raise ConfigError(f"unknown tracking session {session!r}; sessions are 1, 2")
    return TRACKING_SESSIONS[session]


def _walls() -> tuple[Box, ...]:
    half, t, h = 0.5 * FLOOR_SIZE_M, WALL_THICKNESS_M, WALL_HEIGHT_M
    zc, sz = 0.5 * (h - FLOOR_SINK_M), h + FLOOR_SINK_M
    inner = half - 0.5 * t
    return (
        Box((inner, 0.0, zc), (t, FLOOR_SIZE_M, sz)),
        Box((-inner, 0.0, zc), (t, FLOOR_SIZE_M, sz)),
        Box((0.0, inner, zc), (FLOOR_SIZE_M, t, sz)),
        Box((0.0, -inner, zc), (FLOOR_SIZE_M, t, sz)),
    )


def _footprint_radius_m(kind: str) -> float:
    """Radius of a circle around a named shape's footprint, metres."""
    return {"pillar": 0.71, "t-block": 1.6, "u-block": 2.3, "pyramid": 2.13}[kind]


def random_layout(spec: StageSpec, rng: np.random.Generator, max_tries: int = 2000) -> World:
    """A new obstacle layout of ``spec``: shapes at random positions and yaws, kept apart; for
    the confined stage a generated world of a random kind, seed and difficulty."""
    if spec.confined:
        from rmfcli.sim.generate import KINDS, generate_world

        if rng.random() < OPEN_LAYOUT_FRACTION:
            return replace(random_layout(STAGES[4], rng, max_tries), name="stage-5-open")
        kind = str(rng.choice(KINDS))
        return generate_world(
            kind, int(rng.integers(TRAINING_WORLD_SEEDS)), float(rng.uniform(0.0, 1.0))
        )
    obstacles: list[Obstacle] = list(_walls()) if spec.walls else []
    placed: list[tuple[float, float, float]] = []
    margin = WALL_THICKNESS_M + 0.5
    for kind in spec.shapes:
        radius = _footprint_radius_m(kind)
        lim = 0.5 * FLOOR_SIZE_M - margin - radius
        for _ in range(max_tries):
            x, y = rng.uniform(-lim, lim, 2)
            if all(
                math.hypot(x - px, y - py) >= radius + pr + OBSTACLE_GAP_M for px, py, pr in placed
            ):
                break
        else:  # pragma: no cover - the layouts are far from full
            raise RuntimeError(f"could not place {kind} in stage {spec.stage}")
        yaw = float(rng.uniform(0.0, 360.0)) if kind != "pillar" else 0.0
        obstacles.extend(named_shape(kind, float(x), float(y), yaw))
        placed.append((float(x), float(y), radius))
    return World(
        name=f"stage-{spec.stage}",
        obstacles=tuple(obstacles),
        floor_size=(FLOOR_SIZE_M, FLOOR_SIZE_M),
    )


def _free(points: np.ndarray, world: World) -> np.ndarray:
    d = signed_distance(points, world.obstacles, world.floor_size)
    return np.asarray(d >= SPAWN_CLEARANCE_M)


def random_leg(world: World, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A start near one of ``world``'s route points (its spawn, then its waypoints) and the
    next one to ``MAX_LEGS`` of them, either way along the route: (3,) start and (k, 3)
    waypoints, metres, {w}. Several legs teach what a mission needs and one leg does not: to
    pass a waypoint at speed and turn to the next."""
    route = np.vstack([np.asarray(world.spawn, dtype=np.float64), world.waypoint_array()])
    if rng.random() < 0.5:
        route = route[::-1]
    legs = min(int(rng.integers(1, MAX_LEGS + 1)), len(route) - 1)
    i = int(rng.integers(len(route) - legs))
    start, goals = route[i], route[i + 1 : i + 1 + legs]
    jitter = rng.uniform(-LEG_START_JITTER_M, LEG_START_JITTER_M, (64, 3))
    candidates = np.vstack([start + jitter, start[None]])
    free = np.flatnonzero(_free(candidates, world))
    return candidates[free[0] if len(free) else -1].copy(), goals.copy()


def random_spawn_goal(
    world: World,
    delta_max_m: float,
    rng: np.random.Generator,
    low_goal_fraction: float = 0.0,
    batch: int = 256,
) -> tuple[np.ndarray, np.ndarray]:
    """A free spawn and a free goal within ``delta_max_m`` of it, both above the floor.

    Rejection sampling in batches: a few vectorised clearance queries instead of many small ones.
    """
    half = 0.5 * FLOOR_SIZE_M - WALL_THICKNESS_M - SPAWN_CLEARANCE_M
    for _ in range(200):
        spawns = np.column_stack(
            [rng.uniform(-half, half, (batch, 2)), rng.uniform(*SPAWN_Z_RANGE_M, batch)]
        )
        ok = np.flatnonzero(_free(spawns, world))
        if not len(ok):
            continue
        spawn = spawns[ok[0]]
        # Uniform in the ball of radius δ_max (beyond a small minimum), then filtered.
        direction = rng.normal(size=(batch, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        dist = delta_max_m * rng.random(batch) ** (1.0 / 3.0)
        dist = np.maximum(dist, MIN_GOAL_DISTANCE_M)
        goals = spawn + direction * dist[:, None]
        low = rng.random(batch) < low_goal_fraction
        goals[low, 2] = rng.uniform(*LOW_GOAL_Z_RANGE_M, int(low.sum()))
        inside = (
            (np.abs(goals[:, :2]) <= half).all(axis=1)
            & (goals[:, 2] >= GOAL_Z_RANGE_M[0])
            & (goals[:, 2] <= GOAL_Z_RANGE_M[1])
            & (np.linalg.norm(goals - spawn, axis=1) <= delta_max_m)
        )
        cand = np.flatnonzero(inside)
        if len(cand):
            good = cand[_free(goals[cand], world)]
            if len(good):
                return spawn.copy(), goals[good[0]].copy()
    raise RuntimeError(f"no free spawn/goal pair found in {world.name}")  # pragma: no cover
