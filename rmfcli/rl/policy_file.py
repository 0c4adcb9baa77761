"""Portable policy files: a TorchScript actor plus the metadata that defines its observation.

``policy.pt`` runs without stable-baselines3: raw observations in, actions in [−1, 1] out (×
``action_scale_mps2`` gives m/s²), normalisation inside. Its metadata (a JSON extra file) holds
the task, the observation layout, the feature parameters, the LiDAR profile, the decision rate,
the preset, stage, steps, seed and package versions. Whatever loads a policy checks that the
observation it will feed is the one the policy was trained on, and refuses it otherwise,
naming the difference.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from rmfcli.errors import PolicyError
from rmfcli.features import FeatureParams

FORMAT = "rmfcli-policy/1"
METADATA_FILE = "rmfcli.json"

OBSERVATION_LAYOUT = {
    "oa": ["goal_error_world (3, m)", "neg_velocity_world (3, m/s)", "s_pc (N*K, m)"],
    "tracking": ["goal_error_world (3, m)", "neg_velocity_world (3, m/s)", "s_te (1, m)"],
}


def package_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in (
        "rmfcli",
        "torch",
        "stable-baselines3",
        "gymnasium",
        "numpy",
        "pybullet",
        "open3d",
    ):
        with contextlib.suppress(PackageNotFoundError):
            out[name] = version(name)
    return out


def policy_metadata(
    *,
    task: str,
    features: FeatureParams,
    lidar_profile: str,
    decision_hz: int,
    action_scale_mps2: float,
    observation_size: int,
    preset: str,
    stage: int,
    steps: int,
    seed: int,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "task": task,
        "observation_size": observation_size,
        "observation_layout": OBSERVATION_LAYOUT[task],
        "features": features.to_dict(),
        "lidar_profile": lidar_profile,
        "decision_hz": decision_hz,
        "action_scale_mps2": action_scale_mps2,
        "preset": preset,
        "stage": stage,
        "steps": steps,
        "seed": seed,
        "versions": package_versions(),
        **(extra or {}),
    }


def save_policy(module: Any, metadata: dict[str, Any], path: str | Path) -> Path:
    """Write a TorchScript module and its metadata atomically."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    torch.jit.save(module, str(tmp), _extra_files={METADATA_FILE: json.dumps(metadata, indent=2)})
    os.replace(tmp, path)
    return path


@dataclass
class Policy:
    """A loaded policy: call it with (obs,) or (B, obs) float32 observations."""

    module: Any
    metadata: dict[str, Any]
    path: Path

    @property
    def task(self) -> str:
        return str(self.metadata["task"])

    @property
    def features(self) -> FeatureParams:
        return FeatureParams.from_dict(self.metadata["features"])

    def __call__(self, observation: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.float32]:
        import torch

        obs = np.asarray(observation, dtype=np.float32)
        batch = obs.reshape(-1, obs.shape[-1])
        with torch.no_grad():
            out = self.module(torch.from_numpy(batch)).numpy()
        return out.reshape((*obs.shape[:-1], 3))

    def reset(self) -> None:
        """The actor is stateless."""

    def check_compatible(
        self, task: str, features: FeatureParams | None = None, source: str = "this run"
    ) -> None:
        """Refuse the policy if ``task`` / ``features`` differ from what it was trained on.

        Raises:
            PolicyError: naming both sides of every difference.
        """
        diffs = []
        if self.task != task:
            diffs.append(f"task {self.task} (policy) vs {task} ({source})")
        if task == "oa" and features is not None:
            mine = self.metadata["features"]
            for key, value in features.to_dict().items():
                if mine.get(key) != value:
                    diffs.append(f"{key} {mine.get(key)} (policy) vs {value} ({source})")
        if diffs:
            raise PolicyError(
                f"policy {self.path} was trained on other observations: {'; '.join(diffs)} — "
                "use a policy trained with these settings, or change the settings to the policy's"
            )


def load_policy(path: str | Path) -> Policy:
    """Load a ``policy.pt``.

    Raises:
        PolicyError: for a missing file or one that is no rmfcli policy.
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise PolicyError(f"{path}: no such policy file (train one with `rmfcli train`)")
    # A 2-layer MLP on one observation: intra-op threads only add synchronisation (measured
    # 23 µs a call on one thread against 7.7 ms on two while the other core was busy).
    torch.set_num_threads(1)
    extra = {METADATA_FILE: ""}
    try:
        module = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
    except Exception as err:  # torch raises RuntimeError / ValueError / pickle errors alike
        raise PolicyError(f"{path}: not a TorchScript policy file ({type(err).__name__})") from None
    try:
        metadata = json.loads(extra[METADATA_FILE])
    except json.JSONDecodeError:
        metadata = {}
    if metadata.get("format") != FORMAT:
        raise PolicyError(
            f"{path}: a TorchScript file without rmfcli metadata; export it with `rmfcli train`"
        )
    module.eval()
    policy = Policy(module=module, metadata=metadata, path=path)
    # TorchScript's profiling executor optimises a module over its first calls (tens of ms
    # each); run them here so that no flight counts them as decision time.
    size = int(metadata.get("observation_size", 0))
    if size > 0:
        for _ in range(3):
            policy(np.zeros((1, size), dtype=np.float32))
            policy(np.zeros(size, dtype=np.float32))
    return policy
