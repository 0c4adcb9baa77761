"""Small policy files for tests: the metadata of an obstacle-avoidance policy on the thesis'
layout, and a TorchScript module saved with it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from rmfcli.features import FeatureParams
from rmfcli.rl.policy_file import policy_metadata, save_policy


def oa_metadata(**changes: Any) -> dict[str, Any]:
    """Valid metadata of an oa policy (30 observations, os1-64, 10 Hz), with ``changes``."""
    meta = policy_metadata(
        task="oa",
        features=FeatureParams(),
        lidar_profile="os1-64",
        decision_hz=10,
        action_scale_mps2=1.0,
        observation_size=30,
        preset="test",
        stage=1,
        steps=0,
        seed=0,
    )
    meta.update(changes)
    return meta


def save_oa_policy(path: Path, module: nn.Module) -> Path:
    """``module`` scripted and saved at ``path`` with ``oa_metadata()``."""
    return save_policy(torch.jit.script(module.eval()), oa_metadata(), path)
