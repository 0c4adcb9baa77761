"""The detour: a flight held still short of its waypoint is steered round the obstacle."""

from __future__ import annotations

import numpy as np
import pytest

from rmfcli.errors import ConfigError
from rmfcli.features import FeatureParams, bin_directions
from rmfcli.layer.detour import Detour, DetourParams

FEATURES = FeatureParams()
DIRECTIONS = bin_directions(FEATURES)


def observation(error: np.ndarray, blocked_sectors: tuple[int, ...]) -> np.ndarray:
    """The RMF at rest, the waypoint at ``error`` (p_ref − p), rock 0.5 m away in the given
    sectors (all stacks), open elsewhere."""
    s_pc = np.full(FEATURES.size, 20.0)
    for s in blocked_sectors:
        s_pc[s * FEATURES.stacks : (s + 1) * FEATURES.stacks] = 0.5
    return np.concatenate([error, np.zeros(3), s_pc]).astype(np.float32)


def test_moving_on_is_no_stall() -> None:
    d = Detour(FEATURES)
    for i in range(200):  # 20 s, closing 0.1 m a decision
        error = np.array([30.0 - 0.1 * i, 0.0, 0.0])
        obs = observation(error, (0, 7))
        np.testing.assert_array_equal(d(obs), obs)
    assert d.detours == 0


def test_held_still_it_turns_to_the_open_bin_nearest_the_goal_then_returns() -> None:
    params = DetourParams()
    d = Detour(FEATURES, params)
    error = np.array([5.0, 0.3, 0.0])  # the goal ahead, a little to the left (+y)
    stuck = observation(error, (0, 7))  # rock across azimuth −45°…45°
    seen = [d(stuck) for _ in range(int(params.stall_s / 0.1) + 1)]
    assert d.detours == 1 and d.active
    np.testing.assert_array_equal(seen[0], stuck)  # nothing changes before the stall time
    offset = seen[-1][:3].astype(np.float64)
    goal = error / np.linalg.norm(error)
    turn = np.degrees(np.arccos(offset @ goal / np.linalg.norm(offset)))
    assert params.min_turn_deg <= turn <= 90.0  # the nearest open sector, not behind
    assert offset[1] > 0.0  # on the goal's own side
    assert np.linalg.norm(offset) == pytest.approx(params.max_detour_m, abs=1e-5)
    np.testing.assert_array_equal(seen[-1][3:], stuck[3:])  # velocity and bins as measured
    # Having flown there (the waypoint error is the error of the detour point's position
    # less the offset), the detour ends and the waypoint is the reference again.
    there = observation(error - offset, (6, 7))
    np.testing.assert_array_equal(d(there), there)
    assert not d.active


def test_a_later_detour_keeps_the_first_ones_side() -> None:
    params = DetourParams()
    d = Detour(FEATURES, params)
    stall = int(params.stall_s / 0.1) + 1
    left = observation(np.array([5.0, 0.3, 0.0]), (0, 7))
    for _ in range(stall):
        first = d(left)
    assert first[1] > 0.0
    d._end(float(np.linalg.norm(left[:3])))
    # Now the goal lies a little to the right: without memory the right side would win.
    right = observation(np.array([5.0, -0.1, 0.0]), (0, 7))
    for _ in range(stall):
        later = d(right)
    assert d.detours == 2 and later[1] > 0.0
    fresh = Detour(FEATURES, params)
    for _ in range(stall):
        other = fresh(right)
    assert other[1] < 0.0


def test_a_new_waypoint_forgets_the_stall() -> None:
    params = DetourParams()
    d = Detour(FEATURES, params)
    stuck = observation(np.array([5.0, 0.0, 0.0]), (0, 7))
    for _ in range(int(params.stall_s / 0.1) - 2):
        d(stuck)
    nxt = observation(np.array([9.0, 0.0, 0.0]), (0, 7))  # the waypoint was reached
    for _ in range(5):
        np.testing.assert_array_equal(d(nxt), nxt)
    assert d.detours == 0


def test_no_open_bin_no_detour() -> None:
    d = Detour(FEATURES)
    closed = observation(np.array([5.0, 0.0, 0.0]), tuple(range(8)))
    for _ in range(100):
        np.testing.assert_array_equal(d(closed), closed)
    assert d.detours == 0


@pytest.mark.parametrize(
    "bad",
    [{"stall_s": 0.0}, {"free_m": float("nan")}, {"grace_s": True}],
)
def test_bad_settings_are_refused(bad: dict[str, float]) -> None:
    with pytest.raises(ConfigError, match="detour"):
        DetourParams(**bad)


def test_a_detour_shallower_than_the_filters_stop_is_refused() -> None:
    with pytest.raises(ConfigError, match="stop distance"):
        Detour(FEATURES, DetourParams(free_m=0.4), stop_m=0.5)


def _stall(d: Detour, obs: np.ndarray) -> np.ndarray:
    params = d.params
    for _ in range(int(params.stall_s / d.decision_period_s) + 1):
        seen = d(obs)
    return seen


def test_a_slot_between_two_rocks_is_no_way_round() -> None:
    """Sector 6 is deep but both its neighbours are rock at the stop distance: the detour takes
    the open side beyond instead."""
    error = np.array([-3.6, -4.1, 0.0])  # the goal in sector 5 (225°–270°)
    obs = observation(error, (3, 4, 5, 7))
    seen = _stall(Detour(FEATURES), obs)
    heading = np.degrees(np.arctan2(seen[1], seen[0])) % 360.0
    assert not 270.0 <= heading <= 315.0  # not into the slot
    assert 0.0 <= heading <= 135.0  # out the way it came


def test_a_detour_that_ran_out_of_time_is_not_tried_again() -> None:
    d = Detour(FEATURES)
    stuck = observation(np.array([5.0, 0.3, 0.0]), (0, 7))
    first = _stall(d, stuck)[:3].astype(np.float64)
    while d.active:  # held where it is: the detour point is never reached
        d(stuck)
    second = _stall(d, stuck)[:3].astype(np.float64)
    assert d.detours == 2
    cosine = first @ second / (np.linalg.norm(first) * np.linalg.norm(second))
    assert cosine < np.cos(np.radians(30.0))


def test_a_goal_up_and_across_behind_rock_climbs() -> None:
    """Rock in every sector but one behind: the goal lies up and ahead, so the detour is up."""
    obs = observation(np.array([4.0, 1.0, 4.6]), tuple(range(7)))
    seen = _stall(Detour(FEATURES), obs)
    np.testing.assert_allclose(seen[:3] / np.linalg.norm(seen[:3]), [0.0, 0.0, 1.0], atol=1e-6)
