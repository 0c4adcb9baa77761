"""The confined-space stage: its environment, the privileged expert's labels, domain
randomisation, the labelled replay buffer and the confined benchmark suite."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from rmfcli.errors import ConfigError
from rmfcli.sim.env import RmfEnv
from rmfcli.sim.randomisation import Randomisation
from rmfcli.sim.sensors import SimulatedLidar
from rmfcli.sim.stages import TRAINING_WORLD_SEEDS
from rmfcli.sim.world import World
from rmfcli.sim.world_file import check_world

OPEN = World("open", floor_size=(20.0, 20.0), spawn=(0.0, 0.0, 3.0), waypoints=((9.0, 9.0, 3.0),))


def test_stage_5_is_a_gymnasium_env() -> None:
    env = RmfEnv(stage=5)
    check_env(env, skip_render_check=True)
    env.close()


def test_stage_5_labels_each_step_with_the_experts_action() -> None:
    env = RmfEnv(stage=5, privileged_expert=True)
    obs, info = env.reset(seed=4)
    assert obs.shape == (30,) and "expert_action" not in info
    assert env.world is not None and env.world.name.startswith(("tunnel", "mine", "shaft", "stage"))
    for _ in range(5):
        label = env.expert_action()
        _, _, terminated, truncated, info = env.step(label)
        assert np.array_equal(info["expert_action"], label)
        assert np.all(np.abs(label) <= 1.0)
        if terminated or truncated:
            break
    env.close()


def test_the_expert_flies_legs_of_generated_worlds() -> None:
    env = RmfEnv(stage=5, privileged_expert=True)
    outcomes = []
    for seed in range(3):
        env.reset(seed=100 + seed)
        info: dict = {}
        done = False
        while not done:
            _, _, terminated, truncated, info = env.step(env.expert_action())
            done = terminated or truncated
        outcomes.append((info["reached"], info["collision"]))
    env.close()
    assert all(reached and not collision for reached, collision in outcomes), outcomes


def test_an_env_without_the_expert_refuses_to_label() -> None:
    env = RmfEnv(world=OPEN)
    env.reset(seed=0)
    with pytest.raises(ConfigError, match="no privileged expert"):
        env.expert_action()
    env.close()


def test_a_disturbance_force_accelerates_the_hovering_rmf() -> None:
    """With a zero command the controller holds attitude, so a 0.3 N push on 0.5265 kg gives
    0.57 m/s² along it."""
    env = RmfEnv(world=OPEN, randomisation=Randomisation(force_max_n=0.3))
    env.reset(seed=0)
    env._draw.force_world_n = np.array([0.3, 0.0, 0.0])
    info: dict = {}
    for _ in range(10):  # 1 s
        _, _, _, _, info = env.step(np.zeros(3, dtype=np.float32))
    assert info["velocity"][0] == pytest.approx(0.3 / 0.5265, rel=0.1)
    env.close()


def test_latency_holds_the_previous_command() -> None:
    """A whole period of latency: the first command of an episode acts one decision late."""
    moved = []
    for latency in (0.0, 1.0):
        env = RmfEnv(world=OPEN, randomisation=Randomisation(latency_max=latency))
        env.reset(seed=0)
        env._draw.latency_substeps = round(latency * env._substeps)
        _, _, _, _, info = env.step(np.array([1.0, 0.0, 0.0], dtype=np.float32))
        moved.append(info["velocity"][0])
        env.close()
    assert moved[0] > 0.02 and abs(moved[1]) < 0.1 * moved[0]


def test_a_tilted_mount_moves_the_floor_in_the_scan() -> None:
    ranges = []
    for tilt in (0.0, 10.0):
        env = RmfEnv(world=OPEN, randomisation=Randomisation(mount_tilt_max_deg=tilt))
        env.reset(seed=1)
        assert isinstance(env.sensor, SimulatedLidar)
        ranges.append(env.sensor.ranges.copy())
        env.close()
    assert not np.array_equal(ranges[0], ranges[1])


@pytest.mark.parametrize(
    "fields", [{"latency_max": 1.5}, {"force_max_n": -1.0}, {"mount_tilt_max_deg": float("nan")}]
)
def test_absurd_randomisation_is_refused(fields: dict) -> None:
    with pytest.raises(ConfigError):
        Randomisation(**fields)


def test_the_labelled_buffer_keeps_each_transitions_label() -> None:
    from gymnasium import spaces

    from rmfcli.rl.td3_expert import LabelledReplayBuffer

    buf = LabelledReplayBuffer(
        100, spaces.Box(-1, 1, (4,)), spaces.Box(-1, 1, (3,)), device="cpu", n_envs=2
    )
    for i in range(50):
        obs = np.full((2, 4), i, dtype=np.float32)
        infos = [{"expert_action": np.full(3, 0.01 * i)}, {}]
        buf.add(obs, obs, np.zeros((2, 3)), np.zeros(2), np.zeros(2), infos)
    sample = buf.sample(64)
    obs = sample.observations.numpy()[:, 0]
    labels = buf.last_labels
    labelled = np.isfinite(labels).all(axis=1)
    assert labelled.any() and (~labelled).any()  # env 0 has labels, env 1 none
    np.testing.assert_allclose(labels[labelled, 0], 0.01 * obs[labelled], atol=1e-6)


def test_the_confined_suite_is_held_out_and_covers_every_kind_and_level() -> None:
    from rmfcli.sim.generate import KINDS
    from rmfcli.suites import CONFINED_LEVELS, confined_entries

    entries = confined_entries()
    assert len(entries) >= 60
    assert {e[0] for e in entries} == set(KINDS)
    assert {e[3].split("/")[1] for e in entries} == set(CONFINED_LEVELS)
    assert min(e[1] for e in entries) >= TRAINING_WORLD_SEEDS
    assert len({(e[0], e[1], e[2]) for e in entries}) == len(entries)


def test_a_suite_world_is_valid_and_reported_in_its_group(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from rmfcli.controllers import BASELINES
    from rmfcli.evaluate import controller_spec, evaluate
    from rmfcli.sim.generate import generate_world

    world = generate_world("tunnel", TRAINING_WORLD_SEEDS + 1, 0.2)
    check_world(world)
    spec = controller_spec(None, BASELINES[0])
    report = evaluate([world, OPEN], spec, episodes=1, groups=["tunnel/easy", "x"])
    assert set(report["groups"]) == {"tunnel/easy", "x"}
    assert report["groups"]["tunnel/easy"]["episodes"] == 1
    assert report["worlds"][world.name]["episodes"] == 1
