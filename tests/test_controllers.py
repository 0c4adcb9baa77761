"""The potential-field baseline flies what it should."""

from __future__ import annotations

import numpy as np

from rmfcli.controllers import PotentialFieldController, bin_directions
from rmfcli.features import FeatureParams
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
