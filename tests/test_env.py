"""The gymnasium environments: spaces, reproducibility, info, check_env."""

from __future__ import annotations

from typing import cast

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env

import rmfcli  # noqa: F401  (registers the environments)
from rmfcli.errors import ConfigError, RmfError
from rmfcli.sim.env import RmfEnv

INFO_KEYS = {"position", "velocity", "goal", "collision", "reached", "min_distance"}


@pytest.mark.parametrize(
    ("env_id", "kwargs", "size"),
    [
        ("rmfcli/ObstacleAvoidance-v0", {"stage": 1}, 30),
        ("rmfcli/ObstacleAvoidance-v0", {"stage": 4}, 30),
        ("rmfcli/Tracking-v0", {"session": 2}, 7),
    ],
)
def test_spaces_and_check_env(env_id: str, kwargs: dict, size: int) -> None:
    env = gym.make(env_id, **kwargs)
    assert env.observation_space.shape == (size,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (3,)
    assert isinstance(env.action_space, gym.spaces.Box)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    check_env(env.unwrapped, warn=False)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (size,)
    assert info.keys() >= INFO_KEYS
    env.close()


def test_reset_with_a_seed_reproduces_the_episode() -> None:
    def rollout(seed: int) -> np.ndarray:
        env = gym.make("rmfcli/ObstacleAvoidance-v0", stage=3)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        rng = np.random.default_rng(0)
        for _ in range(20):
            obs, *_ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
            out.append(obs)
        env.close()
        return np.stack(out)

    a, b, c = rollout(5), rollout(5), rollout(6)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[0], c[0])


def test_observation_is_goal_error_velocity_and_features() -> None:
    env = gym.make("rmfcli/ObstacleAvoidance-v0", stage=2)
    obs, info = env.reset(seed=1)
    np.testing.assert_allclose(obs[:3], info["goal"] - info["position"], atol=1e-5)
    np.testing.assert_allclose(obs[3:6], -info["velocity"], atol=1e-5)
    assert np.all((obs[6:] > 0) & (obs[6:] <= 20.0))
    assert obs[6:].min() == pytest.approx(min(info["min_distance"], 20.0), abs=1e-4)
    env.close()


def test_goal_within_delta_max_and_spawn_free() -> None:
    from rmfcli.sim.clearance import signed_distance
    from rmfcli.sim.stages import STAGES

    env = gym.make("rmfcli/ObstacleAvoidance-v0", stage=4)
    for seed in range(10):
        _, info = env.reset(seed=seed)
        world = cast(RmfEnv, env.unwrapped).world
        assert world is not None
        assert np.linalg.norm(info["goal"] - info["position"]) <= STAGES[4].delta_max_m + 1e-9
        d = signed_distance(
            np.stack([info["position"], info["goal"]]), world.obstacles, world.floor_size
        )
        assert np.all(d >= 0.5) and info["position"][2] > 0 and info["goal"][2] > 0
    env.close()


def test_world_flight_starts_at_the_spawn_and_targets_the_first_waypoint() -> None:
    from rmfcli.sim.world_file import load_world

    world = load_world("straight")
    env = gym.make("rmfcli/ObstacleAvoidance-v0", world="straight")
    _, info = env.reset(seed=0)
    np.testing.assert_allclose(info["position"], world.spawn, atol=1e-6)
    np.testing.assert_allclose(info["goal"], world.waypoints[0])
    env.close()


def test_bad_arguments_raise_one_line_errors() -> None:
    with pytest.raises(ConfigError, match="stages are 1, 2, 3, 4"):
        gym.make("rmfcli/ObstacleAvoidance-v0", stage=7)
    with pytest.raises(ConfigError, match="sessions are 1, 2"):
        gym.make("rmfcli/Tracking-v0", session=3)
    with pytest.raises(RmfError, match="straight"):
        gym.make("rmfcli/ObstacleAvoidance-v0", world="no-such-world")


def test_a_two_stack_layout_steps_with_one_sigma_per_stack() -> None:
    from rmfcli.features import FeatureParams
    from rmfcli.sim.env import RmfEnv

    env = RmfEnv(stage=2, features=FeatureParams(stacks=2))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (6 + 16,)
    assert len(env.reward_params.sigma_stack) == 2
    _, reward, *_ = env.step(np.zeros(3, dtype=np.float32))
    assert np.isfinite(reward)
    env.close()
