"""Rewards of SPEC §5 (Eq. 6.8–6.12), each branch by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rmfcli.rewards import (
    RewardParams,
    oa_reward,
    obstacle_reward,
    quadratic_reward,
    tracking_reward,
    tracking_term,
    with_stacks,
)

A = np.array([1.0, -1.0, 0.5])
ACTION_COST = 0.001 + 0.001 + 0.0009 * 0.25
FAR = np.full(24, 20.0)


def test_quadratic_reward_eq_6_8() -> None:
    s = np.array([1.0, 2.0, -1.0, 0.5, 0.0, -2.0])
    expected = -(0.7 * 1 + 0.7 * 4 + 1.1 * 1 + 0.03 * 0.25 + 0 + 0.05 * 4) - ACTION_COST
    assert quadratic_reward(s, A, RewardParams().q, RewardParams().r) == pytest.approx(expected)


def test_obstacle_reward_eq_6_9_uses_the_sigma_of_each_stack() -> None:
    d = FAR.copy()
    d[0], d[1], d[5] = 0.3, 0.4, 0.2  # stack 0, stack 1, stack 2
    sig = (0.15, 0.20, 0.15)

    def g(x: float, s: float) -> float:
        return math.exp(-(x**2) / (2 * s**2)) / (s * math.sqrt(2 * math.pi))

    expected = -(
        g(0.3, 0.15)
        + g(0.4, 0.20)
        + g(0.2, 0.15)
        + sum(g(20.0, sig[i % 3]) for i in range(24) if i not in (0, 1, 5))
    )
    assert obstacle_reward(d, sig) == pytest.approx(expected)
    assert obstacle_reward(FAR, sig) == pytest.approx(0.0, abs=1e-12)


def test_sigma_profile_fits_any_stack_count() -> None:
    params = RewardParams(sigma_stack=(0.15, 0.20, 0.15))
    assert with_stacks(params, 3) is params
    assert with_stacks(params, 5).sigma_stack == pytest.approx((0.15, 0.175, 0.20, 0.175, 0.15))
    assert with_stacks(params, 1).sigma_stack == pytest.approx((0.15,))
    # 8 sectors × 2 stacks: every distance gets its stack's σ, none is left over.
    two = with_stacks(params, 2)
    d = np.full(16, 20.0)
    d[3] = 0.3  # sector 1, stack 1
    s = two.sigma_stack[1]
    expected = -math.exp(-(0.3**2) / (2 * s**2)) / (s * math.sqrt(2 * math.pi))
    assert obstacle_reward(d, two.sigma_stack) == pytest.approx(expected, rel=1e-6)
    with pytest.raises(ValueError, match="stacks of 3"):
        obstacle_reward(d, params.sigma_stack)


def test_oa_reward_branches_eq_6_10() -> None:
    p = RewardParams(r_goal=10.0, r_collision=10.0)
    s_odom = np.array([1.0, 0, 0, 0, 0, 0])
    d = FAR.copy()
    d[1] = 0.5
    assert oa_reward(s_odom, d, A, reached=True, collision=False, params=p) == pytest.approx(
        10 - ACTION_COST
    )
    assert oa_reward(s_odom, d, A, reached=False, collision=True, params=p) == pytest.approx(
        -10 - ACTION_COST
    )
    other = oa_reward(s_odom, d, A, reached=False, collision=False, params=p)
    assert other == pytest.approx(
        quadratic_reward(s_odom, A, p.q, p.r) + obstacle_reward(d, p.sigma_stack)
    )
    # The thesis lists the goal first: reaching it while touching counts as reaching it.
    assert oa_reward(s_odom, d, A, reached=True, collision=True, params=p) > 0


def test_tracking_term_eq_6_11() -> None:
    p = RewardParams(r_outside=0.11, sigma_te=5.0, delta_track_m=1.0, tracking_weight=1.0)
    assert tracking_term(np.array([1.5]), p) == pytest.approx(-0.11)
    assert tracking_term(np.array([0.6]), p) == pytest.approx(1 - math.exp(0.36 / 10.0))
    assert tracking_term(np.array([0.0]), p) == pytest.approx(0.0)


def test_tracking_reward_eq_6_12_and_session_1_without_r_te() -> None:
    s_odom = np.array([0.0, 1.0, 0, 0, 0, 0])
    s2 = RewardParams(r_outside=0.11, sigma_te=5.0, delta_track_m=1.0, tracking_weight=1.0)
    s1 = RewardParams(tracking_weight=0.0)
    base = quadratic_reward(s_odom, A, s2.q, s2.r)
    assert tracking_reward(
        s_odom, np.array([2.0]), A, reached=False, collision=False, params=s2
    ) == pytest.approx(base - 0.11)
    assert tracking_reward(
        s_odom, np.array([2.0]), A, reached=False, collision=False, params=s1
    ) == pytest.approx(base)
    assert tracking_reward(
        s_odom, np.array([2.0]), A, reached=True, collision=False, params=s2
    ) == pytest.approx(10 - 0.001 - 0.001 - 0.0009 * 0.25)
    assert (
        tracking_reward(s_odom, np.array([2.0]), A, reached=False, collision=True, params=s2) < -10
    )


def test_dense_scale_rescales_the_per_step_terms_only() -> None:
    p = RewardParams(r_goal=10.0, r_collision=100.0, dense_scale=0.1)
    s_odom = np.array([1.0, 0, 0, 0, 0, 0])
    base = RewardParams()
    assert oa_reward(s_odom, FAR, A, reached=False, collision=False, params=p) == pytest.approx(
        0.1 * oa_reward(s_odom, FAR, A, reached=False, collision=False, params=base)
    )
    assert oa_reward(s_odom, FAR, A, reached=False, collision=True, params=p) == pytest.approx(
        -100 - 0.1 * ACTION_COST
    )
