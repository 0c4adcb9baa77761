"""Turn a ``TrainConfig`` into environments, an expert and a stable-baselines3 model."""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from rmfcli.layer.settings import LayerSettings
from rmfcli.rl.config import TrainConfig
from rmfcli.sim.env import EnvConfig


def env_config(cfg: TrainConfig, stage: int) -> EnvConfig:
    """The environment of ``stage`` with the preset's reward rescaling applied."""
    from rmfcli.sim.stages import get_session, get_stage

    base = get_stage(stage).reward if cfg.controller == "oa" else get_session(stage)[1]
    s = cfg.reward_scale
    reward = replace(
        base,
        r_goal=base.r_goal * s.goal,
        r_collision=base.r_collision * s.collision,
        dense_scale=s.dense,
    )
    from rmfcli.features import FeatureParams
    from rmfcli.sim.lidar import LidarNoise
    from rmfcli.sim.randomisation import Randomisation

    confined = cfg.controller == "oa" and get_stage(stage).confined
    noise = {**cfg.lidar_noise, **(cfg.confined.lidar_noise if confined else {})}
    randomisation = cfg.confined.randomisation if confined else {}
    return EnvConfig(
        task=cfg.controller,
        stage=stage,
        lidar_profile=cfg.lidar_profile,
        features=FeatureParams(**cfg.features),
        lidar_noise=LidarNoise(**noise),
        reward=reward,
        randomisation=Randomisation(**randomisation),
        # The vortex field cannot fly what it cannot see; confined worlds are taught by the
        # expert that knows them (rmfcli.sim.planner), through labels (td3_expert).
        privileged_expert=confined and cfg.confined.privileged_expert,
    )


def _make_env(env_cfg: EnvConfig, layer: LayerSettings | None = None) -> Any:
    from rmfcli.sim.env import RmfEnv

    env = RmfEnv(config=env_cfg)
    if layer is None:
        return env
    from rmfcli.layer.pilot import SafetyFilterWrapper, safety_filter
    from rmfcli.layer.settings import PilotLimits

    limits = PilotLimits(1.0 / env_cfg.decision_hz, env_cfg.accel_limit_mps2)
    return SafetyFilterWrapper(env, safety_filter(env_cfg.features, layer, limits))


def make_vec_env(
    env_cfg: EnvConfig, num_envs: int, seed: int, layer: LayerSettings | None = None
) -> Any:
    """``num_envs`` environments, in subprocesses when more than one, with episode statistics;
    with ``layer``, each behind the safety filter the policy will fly with (not the detour:
    ``rmfcli.layer.pilot``), so that it learns what the filter lets through.

    Each subprocess builds its own Open3D scene: it cannot be pickled (MEASURED.md).
    """
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor

    fns: list[Callable[[], Any]] = [
        functools.partial(_make_env, env_cfg, layer) for _ in range(num_envs)
    ]
    venv = DummyVecEnv(fns) if num_envs == 1 else SubprocVecEnv(fns, start_method="forkserver")
    venv.seed(seed)
    return VecMonitor(venv, info_keywords=("is_success", "collision"))


def make_expert(cfg: TrainConfig, env_cfg: EnvConfig) -> Any:
    """The non-learned expert on this controller's observation: the vortex field for obstacle
    avoidance (the classic field would teach the policy to stall at its local minima); None
    where the environments' privileged expert labels the states instead."""
    from rmfcli.controllers import (
        VORTEX_FIELD,
        GoalSeekingController,
        PotentialFieldController,
        baseline_gains,
    )

    if env_cfg.privileged_expert:
        return None
    if cfg.controller == "oa":
        return PotentialFieldController(env_cfg.features, baseline_gains(VORTEX_FIELD))
    return GoalSeekingController()


def policy_kwargs(cfg: TrainConfig, env_cfg: EnvConfig) -> dict[str, Any]:
    from torch import nn

    from rmfcli.rl.networks import FixedNormalizer, observation_scale

    scale = observation_scale(cfg.controller, env_cfg.features.size, env_cfg.features.max_range_m)
    return {
        "net_arch": list(cfg.algo.net_arch),
        "activation_fn": nn.ReLU,
        "features_extractor_class": FixedNormalizer,
        "features_extractor_kwargs": {"scale": scale.tolist()},
    }


def make_model(cfg: TrainConfig, env_cfg: EnvConfig, venv: Any, expert: Any) -> Any:
    """A new DDPG (thesis) or expert-regularised TD3 (default) model on ``venv``."""
    from stable_baselines3 import DDPG
    from stable_baselines3.common.noise import NormalActionNoise, VectorizedActionNoise

    from rmfcli.rl.td3_expert import ExpertRegularizedTD3, LabelledReplayBuffer

    a = cfg.algo
    noise: Any = NormalActionNoise(np.zeros(3), np.full(3, a.action_noise_std))
    if venv.num_envs > 1:
        noise = VectorizedActionNoise(noise, venv.num_envs)
    common: dict[str, Any] = {
        "learning_rate": a.learning_rate,
        "buffer_size": a.buffer_size,
        "learning_starts": a.learning_starts,
        "batch_size": a.batch_size,
        "tau": a.tau,
        "gamma": a.gamma,
        "train_freq": 1,
        "gradient_steps": -1,
        "action_noise": noise,
        "policy_kwargs": policy_kwargs(cfg, env_cfg),
        "seed": cfg.seed,
        "device": "cpu",
        "verbose": 0,
    }
    if a.name == "ddpg":
        return DDPG("MlpPolicy", venv, **common)
    return ExpertRegularizedTD3(
        "MlpPolicy",
        venv,
        n_steps=a.n_steps,
        replay_buffer_class=LabelledReplayBuffer if a.n_steps == 1 else None,
        policy_delay=a.policy_delay,
        target_policy_noise=a.target_policy_noise,
        expert=expert,
        expert_weight=a.expert_weight,
        q_weight=a.q_weight,
        **common,
    )


def load_model(cfg: TrainConfig, path: str, venv: Any, expert: Any) -> Any:
    """A model saved by a checkpoint, on ``venv``."""
    from stable_baselines3 import DDPG

    from rmfcli.rl.td3_expert import ExpertRegularizedTD3

    if cfg.algo.name == "ddpg":
        return DDPG.load(path, env=venv, device="cpu")
    model = ExpertRegularizedTD3.load(path, env=venv, device="cpu")
    model.expert = expert
    return model
