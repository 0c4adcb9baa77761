"""Fly one episode of an environment with a controller, optionally recording it.

Shared by ``demo``, ``evaluate`` and the tests: the controller is anything that maps an
observation to an action (a ``PotentialFieldController``, a loaded policy).

An episode ends in one of ``OUTCOMES`` (``FlightResult.outcome``): the goal reached, a
collision, out of the world's bounds (the environment's ``info["out_of_bounds"]``), a
controller error — it raised, or returned anything but 3 finite numbers, which are never
flown — or the time limit.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from rmfcli.polyline import length_m
from rmfcli.viz.rerun_log import NullRecorder, Recorder

Controller = Callable[[npt.NDArray[np.float32]], npt.NDArray[np.floating[Any]]]

OUTCOMES = ("success", "collision", "out_of_bounds", "error", "timeout")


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
        mean_path_deviation_m / max_path_deviation_m: distance of the trajectory's points to
            the reference polyline, metres (NaN when no reference was given).
        collision_steps: steps at which the RMF touched something (or, in a replay, came
            within its radius of a recorded point; a replay does not stop there).
        out_of_bounds: the episode ended outside the world's extent (or a training arena).
        error: why the controller failed — it raised, or its action was not 3 finite
            numbers — ending the episode before that action was flown; None when it did not.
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
    mean_path_deviation_m: float = math.nan
    max_path_deviation_m: float = math.nan
    collision_steps: list[int] = field(default_factory=list)
    out_of_bounds: bool = False
    error: str | None = None

    @property
    def outcome(self) -> str:
        """One of ``OUTCOMES``: an error first (the episode did not finish), then success,
        collision, out of bounds, and a timeout for an episode that ended otherwise."""
        if self.error is not None:
            return "error"
        if self.success:
            return "success"
        if self.collision:
            return "collision"
        return "out_of_bounds" if self.out_of_bounds else "timeout"


class ControllerError(Exception):
    """A controller gave no usable action; ``fly_episode`` ends the episode as an error."""


def _message(err: BaseException) -> str:
    """One line for a controller's exception: TorchScript puts its reason on the last line of
    a long message (with the scripted code's traceback above it)."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    text = f"{type(err).__name__}: {lines[-1]}" if lines else type(err).__name__
    return text if len(text) <= 300 else text[:297] + "…"


def checked_action(controller: Controller, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """The controller's action for ``obs`` as (3,) float32, or a ``ControllerError`` saying
    why there is none: it raised, or gave anything but 3 finite numbers (a NaN action flown on
    would silently wreck the episode, and PyBullet with it)."""
    try:
        raw = controller(obs)
        action = np.asarray(raw, dtype=np.float32)
    except Exception as err:  # the controller is outside code (a policy file): any failure
        raise ControllerError(f"the controller failed: {_message(err)}") from err
    if action.size != 3:
        raise ControllerError(
            f"the controller returned shape {action.shape}, not an action of 3 numbers"
        )
    action = action.reshape(3)
    if not np.isfinite(action).all():
        raise ControllerError(
            f"the controller returned a non-finite action {np.array2string(action)}"
        )
    return action


def polyline_distance(
    points: npt.ArrayLike, polyline: npt.ArrayLike, chunk: int = 4096
) -> npt.NDArray[np.float64]:
    """Distance of each point to a polyline (its segments, ends included).

    Args:
        points: (T, 3) metres.
        polyline: (P, 3) vertices, metres, same frame; P ≥ 1.

    Returns:
        (T,) metres.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    line = np.asarray(polyline, dtype=np.float64).reshape(-1, 3)
    if len(line) == 0:
        raise ValueError("the reference polyline has no vertices")
    if len(line) == 1:
        return np.asarray(np.linalg.norm(pts - line[0], axis=1))
    a, ab = line[:-1], np.diff(line, axis=0)
    ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    out = np.empty(len(pts))
    # Chunks bound the (T, S, 3) temporary: a long flight along a long path stays small.
    step = max(1, chunk // max(len(a), 1))
    for i in range(0, len(pts), step):
        p = pts[i : i + step, None, :] - a[None]
        u = np.clip(np.einsum("tsj,sj->ts", p, ab) / ab2, 0.0, 1.0)
        d = p - u[..., None] * ab[None]
        out[i : i + step] = np.sqrt(np.einsum("tsj,tsj->ts", d, d).min(axis=1))
    return out


def fly_episode(
    env: Any,
    controller: Controller,
    *,
    seed: int | None = None,
    recorder: Recorder | None = None,
    reference_path: npt.ArrayLike | None = None,
    on_step: Callable[[int], None] | None = None,
) -> FlightResult:
    """Reset ``env`` and fly until it terminates or truncates.

    ``env`` is an ``RmfEnv`` (unwrapped), whatever its sensor (a replay's is the recorded
    scans). ``on_step(steps)`` runs after each step, for what the caller logs beside the
    flight (a replay's recorded cloud). ``decision_ms`` is the controller's time plus the
    feature extraction (``env.features_ms``). ``reference_path`` (P, 3), {w}, gives the
    path deviation figures.

    A controller that raises, or returns anything but 3 finite numbers, ends the episode there
    (``FlightResult.error``, outcome ``error``); that action is not flown. Ctrl-C and SIGTERM
    (``KeyboardInterrupt``) still stop the whole run.
    """
    recorder = recorder or NullRecorder()
    obs, info = env.reset(seed=seed)
    if hasattr(controller, "reset"):
        controller.reset()
    positions = [info["position"]]
    min_clearance = info["min_distance"]
    decision_s = 0.0
    steps = 0
    total_reward = 0.0
    collision_steps: list[int] = []
    error: str | None = None
    done = False
    while not done:
        t0 = time.perf_counter()
        try:
            action = checked_action(controller, obs)
        except ControllerError as failure:
            error = f"step {steps + 1}: {failure}"
            break
        decision_s += time.perf_counter() - t0
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        total_reward += reward
        done = terminated or truncated
        decision_s += 1e-3 * env.features_ms
        if info["collision"]:
            collision_steps.append(steps)
        positions.append(info["position"])
        min_clearance = min(min_clearance, info["min_distance"])
        recorder.log_step(
            info["time_s"],
            info["position"],
            info["quaternion_xyzw"],
            lidar_points_body=env.lidar_points_body,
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
        if on_step is not None:
            on_step(steps)
    trajectory = np.asarray(positions)
    deviation = (
        polyline_distance(trajectory, reference_path) if reference_path is not None else None
    )
    return FlightResult(
        success=error is None and bool(info["reached"]),
        collision=bool(collision_steps),
        waypoints_reached=int(info["waypoints_reached"]),
        waypoints_total=len(env.waypoints),
        time_s=float(info["time_s"]),
        path_length_m=length_m(trajectory),
        min_clearance_m=float(min_clearance),
        decision_ms=1e3 * decision_s / max(steps, 1),
        reward=total_reward,
        trajectory=trajectory,
        mean_path_deviation_m=float(deviation.mean()) if deviation is not None else math.nan,
        max_path_deviation_m=float(deviation.max()) if deviation is not None else math.nan,
        collision_steps=collision_steps,
        out_of_bounds=bool(info.get("out_of_bounds", False)),
        error=error,
    )
