"""Collision-free waypoints: hand-built worlds (a wall with a gap, a pillar on the leg, a block
to fly over), impossible routes, and the seven bundled worlds."""

from __future__ import annotations

import itertools

import numpy as np
import numpy.typing as npt
import pytest

from rmfcli.errors import WorldError
from rmfcli.sim.clearance import signed_distance
from rmfcli.sim.waypoints import collision_free_waypoints, leg_clearance_bounds
from rmfcli.sim.world import Box, Cylinder, World
from rmfcli.sim.world_file import bundled_worlds, load_world

CLEARANCE_M = 1.0


def route(world: World) -> npt.NDArray[np.float64]:
    return np.vstack([np.asarray(world.spawn)[None], world.waypoint_array()])


def sampled_leg_clearance(world: World, step_m: float = 0.005) -> npt.NDArray[np.float64]:
    """Smallest signed distance along each leg, sampled every ``step_m`` — independent of the
    planner's own check; a sampled minimum can only overestimate the true one."""
    r = route(world)
    out = []
    for a, b in itertools.pairwise(r):
        t = np.linspace(0.0, 1.0, int(np.linalg.norm(b - a) / step_m) + 2)[:, None]
        out.append(signed_distance(a + t * (b - a), world.obstacles, world.floor_size).min())
    return np.asarray(out)


def keeps_originals_in_order(original: World, planned: World) -> bool:
    it = iter(planned.waypoints)
    return all(any(p == q for q in it) for p in original.waypoints)


def wall_with_gap(gap_m: float) -> World:
    """A 10 m tall wall across x = 0 with a gap of ``gap_m`` centred on y = 3; the leg at
    y = 0 runs straight through the solid part."""
    lo, hi = 3.0 - 0.5 * gap_m, 3.0 + 0.5 * gap_m
    below = Box((0.0, 0.5 * (lo - 10.0), 5.0), (0.3, lo + 10.0, 10.0))
    above = Box((0.0, 0.5 * (hi + 10.0), 5.0), (0.3, 10.0 - hi, 10.0))
    return World(
        name="wall-gap",
        obstacles=(below, above),
        spawn=(-4.0, 0.0, 3.0),
        waypoints=((4.0, 0.0, 3.0),),
    )


def test_leg_bound_hand_computed() -> None:
    # A leg past a round column of radius 0.5 at 2 m: clearance 1.5 m, the bound within 1 cm.
    column = (Cylinder((0.0, 2.0, 5.0), 0.5, 10.0),)
    bound = leg_clearance_bounds([[-3.0, 0.0, 5.0]], [[3.0, 0.0, 5.0]], column)
    assert 1.49 <= bound[0] <= 1.5
    # Through the column: negative.
    assert leg_clearance_bounds([[0.0, -3.0, 5.0]], [[0.0, 3.0, 5.0]], column)[0] < 0
    assert np.isinf(leg_clearance_bounds([[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], ())[0])


def test_clear_world_is_unchanged() -> None:
    world = World(name="open", spawn=(0.0, 0.0, 2.0), waypoints=((3.0, 0.0, 2.0), (3.0, 3.0, 2.5)))
    assert collision_free_waypoints(world) == world


def test_wall_with_a_gap_goes_through_the_gap() -> None:
    world = wall_with_gap(3.0)
    planned = collision_free_waypoints(world, CLEARANCE_M)
    assert planned.waypoints[-1] == world.waypoints[-1]
    assert 1 <= len(planned.waypoints) - 1 <= 3
    assert sampled_leg_clearance(planned).min() >= CLEARANCE_M
    # The route crosses x = 0 inside the gap, whose middle half is the only place that keeps 1 m.
    r = route(planned)
    i = int(np.flatnonzero(np.diff(np.sign(r[:, 0])) != 0)[0])
    a, b = r[i], r[i + 1]
    y_cross = a[1] + (b[1] - a[1]) * (-a[0]) / (b[0] - a[0])
    assert 2.5 <= y_cross <= 3.5


def test_pillar_on_the_leg_costs_few_waypoints_and_is_deterministic() -> None:
    pillar = Box((0.0, 0.0, 5.0), (1.0, 1.0, 10.0))
    world = World(
        name="pillar", obstacles=(pillar,), spawn=(-4.0, 0.0, 3.0), waypoints=((4.0, 0.0, 3.0),)
    )
    planned = collision_free_waypoints(world, CLEARANCE_M)
    assert 1 <= len(planned.waypoints) - 1 <= 2
    assert sampled_leg_clearance(planned).min() >= CLEARANCE_M
    assert collision_free_waypoints(world, CLEARANCE_M) == planned


def test_a_low_block_is_flown_over() -> None:
    # 12 m wide, 2.2 m tall: going round costs ~14 m, going over (z ≥ 3.2) well under a metre.
    block = Box((0.0, 0.0, 1.1), (1.0, 12.0, 2.2))
    world = World(
        name="block", obstacles=(block,), spawn=(-4.0, 0.0, 3.0), waypoints=((4.0, 0.0, 3.0),)
    )
    planned = collision_free_waypoints(world, CLEARANCE_M)
    assert sampled_leg_clearance(planned).min() >= CLEARANCE_M
    assert route(planned)[:, 2].max() >= 3.2
    assert np.abs(route(planned)[:, 1]).max() < 1.0


def test_no_route_is_a_world_error() -> None:
    # A 1.5 m gap cannot keep 1 m on both sides; the wall is too tall to climb over. (A small
    # grid keeps the whole-world search, the last resort, quick.)
    with pytest.raises(WorldError, match=r"no collision-free route from the spawn .* keeps 1 m"):
        collision_free_waypoints(wall_with_gap(1.5), CLEARANCE_M, max_cells=100_000)


def test_a_waypoint_too_near_a_solid_is_a_world_error() -> None:
    world = World(
        name="tight",
        obstacles=(Box((0.0, 0.0, 5.0), (1.0, 1.0, 10.0)),),
        spawn=(-4.0, 0.0, 3.0),
        waypoints=((0.0, 1.1, 3.0),),
    )
    with pytest.raises(WorldError, match=r"tight: waypoints\[0\] .* is 0\.60 m from the nearest"):
        collision_free_waypoints(world, CLEARANCE_M)
    with pytest.raises(ValueError, match="must be > 0"):
        collision_free_waypoints(world, 0.0)


@pytest.mark.parametrize("name", bundled_worlds())
def test_bundled_worlds(name: str) -> None:
    world = load_world(name)
    planned = collision_free_waypoints(world, CLEARANCE_M)
    assert planned.name == world.name and planned.obstacles == world.obstacles
    assert planned.spawn == world.spawn
    assert keeps_originals_in_order(world, planned)
    assert sampled_leg_clearance(planned).min() >= CLEARANCE_M
    # Short: at most two inserted waypoints per original leg.
    assert len(planned.waypoints) <= 3 * len(world.waypoints)
