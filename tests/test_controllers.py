"""The potential-field baseline flies what it should."""

from __future__ import annotations

import numpy as np

from rmfcli.controllers import PotentialFieldController
from rmfcli.features import FeatureParams, bin_directions
from rmfcli.flight import fly_episode
from rmfcli.sim.env import RmfEnv


def test_bin_directions_point_through_bin_centres() -> None:
    from rmfcli.features import bin_indices

    params = FeatureParams()
    d = bin_directions(params)
    assert d.shape == (24, 3)
    np.testing.assert_array_equal(bin_indices(d, params), np.arange(24))


def test_attraction_and_repulsion_directions() -> None:
    pf = PotentialFieldController()
    free = np.concatenate([[3.0, 0, 0, 0, 0, 0], np.full(24, 20.0)]).astype(np.float32)
    assert pf(free)[0] > 0.5 and abs(pf(free)[1]) < 1e-6
    # An obstacle 0.6 m away in sector 2 (azimuth 90–135°, +y side) pushes towards −y.
    blocked = free.copy()
    blocked[6 + 2 * 3 + 1] = 0.6
    assert pf(blocked)[1] < -0.3
    batch = pf(np.stack([free, blocked]))
    assert batch.shape == (2, 3)


def test_potential_field_solves_stage_2_episodes() -> None:
    env = RmfEnv(stage=2)
    pf = PotentialFieldController()
    results = [fly_episode(env, pf, seed=200 + i) for i in range(6)]
    env.close()
    assert sum(r.success for r in results) >= 5
    assert not any(r.collision for r in results)


def test_classic_field_stalls_where_the_vortex_field_slides_around() -> None:
    from rmfcli.controllers import BASELINES, baseline_gains
    from rmfcli.sim.world import Box, World

    # A 4 m wide wall square across the straight line to the goal: the textbook local minimum.
    wall = Box(center=(3.0, 0.0, 2.0), size=(0.4, 4.0, 4.0))
    world = World(
        name="wall",
        obstacles=(wall,),
        floor_size=(20.0, 20.0),
        spawn=(0.0, 0.0, 1.5),
        waypoints=((6.0, 0.0, 1.5),),
    )
    outcomes = {}
    for name in BASELINES:
        env = RmfEnv(world=world, spawn_jitter_m=0.0, episode_s=40.0)
        result = fly_episode(env, PotentialFieldController(gains=baseline_gains(name)), seed=0)
        env.close()
        assert not result.collision
        outcomes[name] = result.success
    assert outcomes == {"potential-field": False, "vortex-field": True}


def test_cli_lists_every_baseline() -> None:
    from click.testing import CliRunner

    from rmfcli.cli import cli
    from rmfcli.controllers import BASELINES

    for command in ("evaluate", "replay"):
        res = CliRunner().invoke(cli, [command, "--controller", "no-such-field"])
        assert res.exit_code == 2
        for name in BASELINES:
            assert name in res.output
