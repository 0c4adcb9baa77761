"""The layer applied: a controller behind the safety filter and detour, and an environment whose
actions pass the filter (what training flies).

Flight and training share the filter, its settings and the policy's limits
(``rmfcli.layer.settings``). They differ in one thing, on purpose: the detour rewrites the
waypoint error the controller sees, so it runs in flight only (``FilteredController``); a
learner trained with it would learn from goals the environment never set, and its reward,
paid for progress to the environment's waypoint, would punish the detour's own way round.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from rmfcli.features import FeatureParams
from rmfcli.flight import Controller
from rmfcli.layer.detour import Detour
from rmfcli.layer.filter import SafetyFilter
from rmfcli.layer.settings import LayerSettings, PilotLimits


def safety_filter(
    features: FeatureParams, settings: LayerSettings, limits: PilotLimits
) -> SafetyFilter:
    """The filter of ``settings`` at the policy's decision rate and action box."""
    return SafetyFilter(
        features,
        settings.filter,
        decision_period_s=limits.decision_period_s,
        accel_limit_mps2=limits.accel_limit_mps2,
    )


class FilteredController:
    """A controller whose every action passes through a ``SafetyFilter`` first, and whose
    reference is steered round what holds it still (``rmfcli.layer.detour``) when the layer's
    settings have a detour. The filter always judges the observation as measured."""

    def __init__(
        self,
        controller: Controller,
        features: FeatureParams,
        settings: LayerSettings,
        limits: PilotLimits | None = None,
    ) -> None:
        limits = limits or PilotLimits()
        self.controller = controller
        self.settings = settings
        self.safety = safety_filter(features, settings, limits)
        self.detour = (
            Detour(
                features,
                settings.detour,
                stop_m=settings.filter.stop_distance_m,
                decision_period_s=limits.decision_period_s,
            )
            if settings.detour is not None
            else None
        )

    def reset(self) -> None:
        self.safety.reset()
        if self.detour is not None:
            self.detour.reset()
        reset = getattr(self.controller, "reset", None)
        if reset is not None:
            reset()

    def __call__(self, observation: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        seen = observation if self.detour is None else self.detour(observation)
        return self.safety(observation, self.controller(seen))


class SafetyFilterWrapper(gym.Wrapper[Any, Any, Any, Any]):
    """An environment whose actions pass the safety filter on the latest observation: what a
    policy that flies behind the filter trains in (module docstring: no detour). The
    learner's replay buffer keeps its own (unfiltered) action; the filter is part of the
    dynamics it learns."""

    def __init__(self, env: gym.Env[Any, Any], safety: SafetyFilter) -> None:
        super().__init__(env)
        self.safety = safety
        self._observation: Any = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.safety.reset()
        self._observation = obs
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(
            self.safety(self._observation, action)
        )
        self._observation = obs
        return obs, float(reward), terminated, truncated, info

    def expert_action(self) -> Any:
        """The privileged expert's action (``RmfEnv.expert_action``), for the demonstrations."""
        return self.env.unwrapped.expert_action()  # type: ignore[attr-defined]
