"""The privileged expert: voxel grid, cost-to-go and path following, in worlds built in code."""

from __future__ import annotations

import numpy as np
import pytest

from rmfcli.sim.clearance import world_distance
from rmfcli.sim.mesh import world_extent
from rmfcli.sim.planner import (
    BOUNDS_PAD_M,
    CLEARANCE_CAP_M,
    DEFAULT_MARGIN_M,
    PassageGrid,
    PrivilegedExpert,
)
from rmfcli.sim.world import GOAL_SPEED_MPS, Box, Cylinder, World, named_shape

# A closed corridor along x: floor, roof, side and end walls, inner space
# x ∈ [−6, 6], y ∈ [−1.5, 1.5], z ∈ [0, 3] metres.
HALF_LENGTH_M, HALF_WIDTH_M, HEIGHT_M, SHELL_M = 6.0, 1.5, 3.0, 0.3
DOOR_WIDTH_M, DOOR_HEIGHT_M, WALL_THICKNESS_M = 1.2, 1.6, 0.2
# (x of the wall, y of the doorway's centre, z of its sill): the doorways are offset in y and z.
DOORS = ((-2.0, 0.8, 0.3), (2.0, -0.8, 1.2))


def corridor_shell() -> tuple[Box, ...]:
    length = 2 * HALF_LENGTH_M + 2 * SHELL_M
    return (
        Box((0, HALF_WIDTH_M + SHELL_M / 2, HEIGHT_M / 2), (length, SHELL_M, HEIGHT_M)),
        Box((0, -HALF_WIDTH_M - SHELL_M / 2, HEIGHT_M / 2), (length, SHELL_M, HEIGHT_M)),
        Box((HALF_LENGTH_M + SHELL_M / 2, 0, HEIGHT_M / 2), (SHELL_M, 2 * HALF_WIDTH_M, HEIGHT_M)),
        Box((-HALF_LENGTH_M - SHELL_M / 2, 0, HEIGHT_M / 2), (SHELL_M, 2 * HALF_WIDTH_M, HEIGHT_M)),
        Box(
            (0, 0, HEIGHT_M + SHELL_M / 2),
            (length, 2 * HALF_WIDTH_M + 2 * SHELL_M, SHELL_M),
        ),
    )


def wall_with_door(x: float, y_door: float, z_sill: float) -> tuple[Box, ...]:
    """A wall across the corridor at ``x`` with a doorway centred at ``y_door`` from ``z_sill``."""
    y0, y1 = y_door - DOOR_WIDTH_M / 2, y_door + DOOR_WIDTH_M / 2
    z1 = z_sill + DOOR_HEIGHT_M
    t = WALL_THICKNESS_M
    return (
        Box((x, (y0 - HALF_WIDTH_M) / 2, HEIGHT_M / 2), (t, y0 + HALF_WIDTH_M, HEIGHT_M)),
        Box((x, (y1 + HALF_WIDTH_M) / 2, HEIGHT_M / 2), (t, HALF_WIDTH_M - y1, HEIGHT_M)),
        Box((x, y_door, z_sill / 2), (t, DOOR_WIDTH_M, z_sill)),
        Box((x, y_door, (z1 + HEIGHT_M) / 2), (t, DOOR_WIDTH_M, HEIGHT_M - z1)),
    )


def doorway_world() -> World:
    walls = tuple(b for door in DOORS for b in wall_with_door(*door))
    return World(
        name="doorways",
        obstacles=corridor_shell() + walls,
        floor_size=(14.0, 5.0),
        spawn=(-5.0, 0.0, 1.2),
        waypoints=((5.0, 0.0, 1.5),),
    )


def open_corridor() -> World:
    return World(
        name="corridor",
        obstacles=corridor_shell(),
        floor_size=(14.0, 5.0),
        spawn=(-5.0, 0.0, 1.5),
        waypoints=((0.0, 0.0, 1.5), (5.0, 0.0, 1.5)),
    )


@pytest.fixture(scope="module")
def doorway_grid() -> PassageGrid:
    return PassageGrid.build(doorway_world())


@pytest.fixture(scope="module")
def corridor_grid() -> PassageGrid:
    return PassageGrid.build(open_corridor())


# ---------------------------------------------------------------------------------- the grid
def test_clearance_is_world_distance_at_every_cell() -> None:
    """The per-tile culling of solids must not change a single clearance."""
    rng = np.random.default_rng(0)
    obstacles = [
        o
        for kind in ("pillar", "t-block", "u-block", "pyramid")
        for x, y in [rng.uniform(-3, 3, 2)]
        for o in named_shape(kind, float(x), float(y), float(rng.uniform(0, 90)))
    ]
    obstacles.append(Cylinder((1.0, -2.0, 1.0), 0.3, 2.0))
    world = World(name="mixed", obstacles=tuple(obstacles), floor_size=(8.0, 8.0))
    grid = PassageGrid.build(world, resolution_m=0.25, bounds=((-5, -5, 0), (5, 5, 4)))
    cells = np.argwhere(np.ones(grid.shape, dtype=bool))
    expected = np.minimum(world_distance(grid.cell_center(cells), world), CLEARANCE_CAP_M)
    got = grid.clearance.reshape(-1)
    np.testing.assert_allclose(got, expected, atol=1e-5)
    np.testing.assert_array_equal(grid.free.reshape(-1), expected >= DEFAULT_MARGIN_M)


def test_grid_covers_the_world_from_the_floor_to_its_top(doorway_grid: PassageGrid) -> None:
    lo, hi = world_extent(doorway_world())
    top = doorway_grid.origin + np.asarray(doorway_grid.shape) * doorway_grid.resolution_m
    assert doorway_grid.origin[2] == 0.0  # nothing below the floor
    assert top[2] == pytest.approx(hi[2], abs=doorway_grid.resolution_m)  # nothing over the roof
    np.testing.assert_allclose(doorway_grid.origin[:2], lo[:2] - BOUNDS_PAD_M)
    assert doorway_grid.free.any() and not doorway_grid.free.all()


def test_bad_parameters_are_refused() -> None:
    world = open_corridor()
    with pytest.raises(ValueError, match="resolution_m"):
        PassageGrid.build(world, resolution_m=0.0)
    with pytest.raises(ValueError, match="margin_m"):
        PassageGrid.build(world, margin_m=-0.1)
    with pytest.raises(ValueError, match="bounds"):
        PassageGrid.build(world, bounds=((0, 0, 0), (1, 1, 0)))


# ---------------------------------------------------------------------------------- doorways
def test_the_path_goes_through_both_doorways(doorway_grid: PassageGrid) -> None:
    world = doorway_world()
    ctg = doorway_grid.cost_to_go(world.waypoints[0])
    path = ctg.path(world.spawn)
    assert len(path) > 0
    assert np.linalg.norm(path[-1] - world.waypoints[0]) < doorway_grid.resolution_m
    for x, y_door, z_sill in DOORS:
        # Every path cell inside the wall's thickness lies in its doorway, with the margin.
        inside = path[np.abs(path[:, 0] - x) < WALL_THICKNESS_M / 2]
        assert len(inside) > 0
        slack = DOOR_WIDTH_M / 2 - DEFAULT_MARGIN_M + 1e-6
        assert np.all(np.abs(inside[:, 1] - y_door) <= slack)
        assert np.all(inside[:, 2] >= z_sill + DEFAULT_MARGIN_M - 1e-6)
        assert np.all(inside[:, 2] <= z_sill + DOOR_HEIGHT_M - DEFAULT_MARGIN_M + 1e-6)
    # The path never leaves the free set.
    assert doorway_grid.is_free(path).all()


def test_the_expert_flies_through_the_doorways_without_collision(
    doorway_grid: PassageGrid,
) -> None:
    from rmfcli.sim.env import RmfEnv

    world = doorway_world()
    env = RmfEnv(world=world)
    expert = PrivilegedExpert(doorway_grid, world.waypoints)
    _, info = env.reset(seed=0)
    positions = [info["position"]]
    terminated = truncated = False
    while not (terminated or truncated):
        action = expert.action(info["position"], info["velocity"], info["waypoint_index"])
        assert action.shape == (3,) and action.dtype == np.float32
        assert np.all(np.abs(action) <= 1.0)
        _, _, terminated, truncated, info = env.step(action)
        positions.append(info["position"])
    env.close()
    assert not info["collision"]
    assert info["reached"], f"stopped at {info['position']} after {info['time_s']} s"
    assert np.linalg.norm(info["velocity"]) < GOAL_SPEED_MPS
    track = np.asarray(positions)
    for x, _, _ in DOORS:
        assert track[0, 0] < x < track[-1, 0]  # it did go through each wall
    # The 0.30 × 0.30 × 0.10 m body kept clear of every solid.
    assert world_distance(track, world).min() > 0.22


# ---------------------------------------------------------------------------------- corridor
def test_cost_to_go_decreases_along_a_straight_corridor(corridor_grid: PassageGrid) -> None:
    world = open_corridor()
    goal = world.waypoints[-1]
    ctg = corridor_grid.cost_to_go(goal)
    path = ctg.path(world.spawn)
    cost = ctg.cost_at(path)
    assert np.all(np.isfinite(cost))
    assert np.all(np.diff(cost) < 0)
    assert cost[-1] == 0.0
    # Straight down the middle: the wall penalty keeps it off the walls, floor and roof.
    np.testing.assert_allclose(path[:, 1], 0.0, atol=corridor_grid.resolution_m)
    assert np.all(np.abs(path[:, 2] - HEIGHT_M / 2) < 0.4)
    # Nearer the middle is cheaper than beside a wall, the same distance from the goal.
    middle, beside = ctg.cost_at([[-3.0, 0.0, 1.5], [-3.0, 0.9, 1.5]])
    assert middle < beside


def test_the_carrot_lies_ahead_on_the_path(corridor_grid: PassageGrid) -> None:
    world = open_corridor()
    expert = PrivilegedExpert(corridor_grid, world.waypoints)
    start = np.array([-5.0, 0.0, 1.5])
    carrot = expert.carrot(start, 1)
    ahead = carrot - start
    assert 0.9 < ahead[0] < 1.6
    assert np.hypot(ahead[1], ahead[2]) < 0.25
    # Near a waypoint in sight, the carrot is the waypoint itself.
    np.testing.assert_array_equal(expert.carrot([4.2, 0.1, 1.5], 1), world.waypoints[1])
    # At rest, it accelerates towards +x, at the limit.
    a = expert.action(start, np.zeros(3), 1)
    assert a[0] == pytest.approx(1.0) and np.all(np.abs(a[1:]) < 0.3)


def test_it_holds_still_at_the_last_waypoint_and_brakes_into_it(
    corridor_grid: PassageGrid,
) -> None:
    world = open_corridor()
    expert = PrivilegedExpert(corridor_grid, world.waypoints)
    goal = world.waypoint_array()[-1]
    np.testing.assert_allclose(expert.action(goal, np.zeros(3), 1), 0.0, atol=1e-6)
    # 0.3 m short of the goal at 1 m/s: brake (−x), not push on.
    assert expert.action(goal - [0.3, 0.0, 0.0], [1.0, 0.0, 0.0], 1)[0] < -0.5
    # An intermediate waypoint is flown through, not stopped at.
    assert expert.action([-0.3, 0.0, 1.5], [1.0, 0.0, 0.0], 0)[0] >= -0.1


def test_outside_the_free_set_it_moves_away_from_the_wall(corridor_grid: PassageGrid) -> None:
    world = open_corridor()
    expert = PrivilegedExpert(corridor_grid, world.waypoints)
    near_wall = np.array([-3.0, HALF_WIDTH_M - 0.25, 1.5])
    assert not corridor_grid.is_free(near_wall)[0]
    a = expert.action(near_wall, np.zeros(3), 1)
    assert a[1] < -0.2  # away from the +y wall
    assert a[0] > 0.2  # and still on along the corridor


def test_a_goal_in_a_wall_is_snapped_to_the_nearest_free_cell(
    corridor_grid: PassageGrid,
) -> None:
    goal = np.array([0.0, HALF_WIDTH_M - 0.1, 1.5])
    ctg = corridor_grid.cost_to_go(goal)
    snapped = corridor_grid.node_center(ctg.goal_node)
    assert corridor_grid.is_free(snapped)[0]
    assert np.linalg.norm(snapped - goal) < DEFAULT_MARGIN_M + corridor_grid.resolution_m
    assert corridor_grid.cost_to_go(goal) is ctg  # cached per goal


def test_an_unreachable_goal_is_flown_at_in_a_straight_line() -> None:
    """A goal sealed in a box: no path, so the expert falls back on the straight line."""
    sealed = (
        Box((3.0, 0.0, 0.55), (2.2, 2.2, 0.1)),
        Box((3.0, 0.0, 2.45), (2.2, 2.2, 0.1)),
        Box((1.95, 0.0, 1.5), (0.1, 2.2, 2.0)),
        Box((4.05, 0.0, 1.5), (0.1, 2.2, 2.0)),
        Box((3.0, 1.05, 1.5), (2.2, 0.1, 2.0)),
        Box((3.0, -1.05, 1.5), (2.2, 0.1, 2.0)),
    )
    world = World(name="sealed", obstacles=sealed, floor_size=(10.0, 10.0))
    grid = PassageGrid.build(world, bounds=((-2, -3, 0), (6, 3, 4)))
    goal = np.array([3.0, 0.0, 1.5])
    start = np.array([-1.0, 0.0, 1.5])
    ctg = grid.cost_to_go(goal)
    assert np.isinf(ctg.cost_at(start)[0])
    assert len(ctg.path(start)) == 0
    expert = PrivilegedExpert(grid, [goal])
    np.testing.assert_array_equal(expert.carrot(start, 0), goal)
