"""Fly one episode of an environment with a controller, optionally recording it.

Shared by ``demo``, ``evaluate`` and the tests: the controller is anything that maps an
observation to an action (a ``PotentialFieldController``, a loaded policy).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from rmfcli.viz.rerun_log import NullRecorder, Recorder

Controller = Callable[[npt.NDArray[np.float32]], npt.NDArray[np.floating[Any]]]


@dataclass
class FlightResult:
    """What one episode did.

    Attributes:
        success: the last waypoint (or the goal) was reached.
        collision: the RMF touched an obstacle or the floor.
        waypoints_reached / waypoints_total: waypoints visited in order.
        time_s: simulated flight time, seconds.
        path_length_m: length of the flown trajectory, metres.
        min_clearance_m: smallest LiDAR range seen, metres (from the RMF's centre).
        decision_ms: mean wall time of one controller call, milliseconds.
        trajectory: (T, 3) positions, metres, {w}.
        reward: sum of the rewards.
    """

    success: bool
    collision: bool
    waypoints_reached: int
    waypoints_total: int
    time_s: float
    path_length_m: float
    min_clearance_m: float
    decision_ms: float
    reward: float
    trajectory: npt.NDArray[np.float64] = field(repr=False)


def fly_episode(
    env: Any,
    controller: Controller,
    *,
    seed: int | None = None,
    recorder: Recorder | None = None,
) -> FlightResult:
    """Reset ``env`` (an ``RmfEnv``, unwrapped) and fly until it terminates or truncates."""
    recorder = recorder or NullRecorder()
    obs, info = env.reset(seed=seed)
    if hasattr(controller, "reset"):
        controller.reset()
    positions = [info["position"]]
    min_clearance = info["min_distance"]
    decision_s = 0.0
    steps = 0
    total_reward = 0.0
    done = False
    while not done:
        t0 = time.perf_counter()
        action = np.asarray(controller(obs), dtype=np.float32)
        decision_s += time.perf_counter() - t0
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        total_reward += reward
        done = terminated or truncated
        positions.append(info["position"])
        min_clearance = min(min_clearance, info["min_distance"])
        recorder.log_step(
            info["time_s"],
            info["position"],
            info["quaternion_xyzw"],
            lidar_points_body=env.lidar_points_body(),
            features_m=env.features,
            scalars={
                "action/x": float(action[0]),
                "action/y": float(action[1]),
                "action/z": float(action[2]),
                "reward": float(reward),
                "min_distance": float(info["min_distance"]),
                "speed": float(np.linalg.norm(info["velocity"])),
            },
        )
    trajectory = np.asarray(positions)
    return FlightResult(
        success=bool(info["reached"]),
        collision=bool(info["collision"]),
        waypoints_reached=int(info["waypoints_reached"]),
        waypoints_total=len(env.waypoints),
        time_s=float(info["time_s"]),
        path_length_m=float(np.linalg.norm(np.diff(trajectory, axis=0), axis=1).sum()),
        min_clearance_m=float(min_clearance),
        decision_ms=1e3 * decision_s / max(steps, 1),
        reward=total_reward,
        trajectory=trajectory,
    )
