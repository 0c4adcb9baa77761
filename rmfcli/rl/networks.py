"""The observation normaliser that lives inside every policy, and the TorchScript actor.

Normalisation is a fixed affine map (no running statistics), so the exported actor takes raw
observations and needs nothing else: goal errors and velocities are divided by typical
magnitudes, LiDAR distances by the feature's max range.
"""

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

GOAL_ERROR_SCALE_M = 4.0
VELOCITY_SCALE_MPS = 2.0
TRACKING_ERROR_SCALE_M = 1.0


def observation_scale(task: str, feature_size: int, max_range_m: float) -> np.ndarray:
    """(obs,) divisors: [goal error (3), −v (3), then s_pc (N·K) or s_te (1)]."""
    head = [GOAL_ERROR_SCALE_M] * 3 + [VELOCITY_SCALE_MPS] * 3
    tail = [max_range_m] * feature_size if task == "oa" else [TRACKING_ERROR_SCALE_M]
    return np.asarray(head + tail, dtype=np.float32)


class FixedNormalizer(BaseFeaturesExtractor):
    """obs / scale, clipped to ±10: a features extractor for stable-baselines3 policies."""

    inv_scale: torch.Tensor  # a registered buffer

    def __init__(self, observation_space: gym.spaces.Box, scale: list[float] | None = None) -> None:
        super().__init__(observation_space, features_dim=int(observation_space.shape[0]))
        s = (
            np.ones(observation_space.shape[0], dtype=np.float32)
            if scale is None
            else np.asarray(scale, np.float32)
        )
        if s.shape != observation_space.shape:
            raise ValueError(f"scale has shape {s.shape}, observations {observation_space.shape}")
        self.register_buffer("inv_scale", torch.as_tensor(1.0 / s))

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return torch.clamp(observations * self.inv_scale, -10.0, 10.0)


class ExportedActor(nn.Module):
    """Raw observation (B, obs) float32 → action (B, 3) in [−1, 1]: normaliser + actor MLP."""

    def __init__(self, normalizer: nn.Module, mu: nn.Module) -> None:
        super().__init__()
        self.normalizer = normalizer
        self.mu = mu

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return self.mu(self.normalizer(observations))


def export_actor(sb3_actor: Any) -> torch.jit.ScriptModule:
    """TorchScript copy of a stable-baselines3 TD3/DDPG actor (CPU, eval mode)."""
    import copy

    norm = copy.deepcopy(sb3_actor.features_extractor).cpu().eval()
    mu = copy.deepcopy(sb3_actor.mu).cpu().eval()
    module = ExportedActor(_PlainNormalizer(norm.inv_scale.clone()), mu)
    return torch.jit.script(module)


class _PlainNormalizer(nn.Module):
    """The ``FixedNormalizer`` without its stable-baselines3 base, for scripting."""

    inv_scale: torch.Tensor  # a registered buffer

    def __init__(self, inv_scale: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("inv_scale", inv_scale)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return torch.clamp(observations * self.inv_scale, -10.0, 10.0)
