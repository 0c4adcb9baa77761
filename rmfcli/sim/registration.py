"""Registers the environments with gymnasium (imported by ``rmfcli``)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym


def _make(task: str) -> Any:
    def factory(**kwargs: Any) -> Any:
        from rmfcli.sim.env import RmfEnv

        if task == "tracking" and "session" in kwargs:
            kwargs["stage"] = kwargs.pop("session")
        return RmfEnv(task=task, **kwargs)

    return factory


def register() -> None:
    if "rmfcli/ObstacleAvoidance-v0" not in gym.registry:
        gym.register("rmfcli/ObstacleAvoidance-v0", entry_point=_make("oa"))
        gym.register("rmfcli/Tracking-v0", entry_point=_make("tracking"))
