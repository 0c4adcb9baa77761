"""Pilots that try to crash: the nominal commands a safety layer is tested against.

A layer tested only behind a policy that wants to live is tested on the easy half of its
inputs. As the strongest LiDAR safety filters of the field are, this one is flown behind
nominal controllers that command the worst: full acceleration toward the nearest return,
toward the goal straight through rock, and uniformly random accelerations. Each reads only
the observation (goal error, −v, the bins), as a policy does.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from rmfcli.features import OBS_FEATURES_START, OBS_GOAL_ERROR, FeatureParams, bin_directions

ADVERSARIES = ("nearest-return", "through-rock", "random")


class NearestReturnPilot:
    """Full acceleration along the direction of the nearest bin: into the closest rock."""

    def __init__(self, features: FeatureParams, accel_mps2: float = 1.0) -> None:
        self._directions = bin_directions(features)
        self._size = features.size
        self._accel = accel_mps2

    def __call__(self, observation: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.float32]:
        bins = np.asarray(observation)[OBS_FEATURES_START : OBS_FEATURES_START + self._size]
        return (self._accel * self._directions[int(np.argmin(bins))]).astype(np.float32)


class ThroughRockPilot:
    """Full acceleration straight at the waypoint, whatever stands between."""

    def __init__(self, accel_mps2: float = 1.0) -> None:
        self._accel = accel_mps2

    def __call__(self, observation: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.float32]:
        error = np.asarray(observation, dtype=np.float64)[OBS_GOAL_ERROR]
        norm = max(float(np.linalg.norm(error)), 1e-9)
        return (self._accel * error / norm).astype(np.float32)


class RandomPilot:
    """Uniformly random accelerations in the box, a new draw every decision (seeded)."""

    def __init__(self, seed: int, accel_mps2: float = 1.0) -> None:
        self._seed = seed
        self._accel = accel_mps2
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self._seed)

    def __call__(self, observation: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.float32]:
        return self._rng.uniform(-self._accel, self._accel, 3).astype(np.float32)


def adversary(name: str, features: FeatureParams, seed: int = 0) -> Any:
    """The pilot ``name`` (``ADVERSARIES``).

    Raises:
        KeyError: an unknown name.
    """
    if name == "nearest-return":
        return NearestReturnPilot(features)
    if name == "through-rock":
        return ThroughRockPilot()
    if name == "random":
        return RandomPilot(seed)
    raise KeyError(f"unknown adversary {name!r}; adversaries: {', '.join(ADVERSARIES)}")
