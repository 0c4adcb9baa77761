"""A detour for a stalled flight: steer the controller's reference to the open bin nearest the goal.

Behind the safety filter a policy can come to rest: it asks for the waypoint, the waypoint lies
behind a column, a corner of rock or a doorway's jamb, and the filter refuses the approach. A
controller that sees only the observation then sees the same observation forever and asks for
the same thing forever — a fixed point no memoryless controller leaves. Every navigation stack
has a recovery for this (move_base's recovery behaviours, PX4's avoidance "guide" angle, the Bug
algorithms' wall following); this is one on what the RMF itself senses: the LiDAR bins and the
odometry error to its waypoint, nothing of the world.

Rules, in metres, seconds and {w} (the RMF holds yaw 0, so the bins' {b} directions are {w}'s):

* **Stalled**: the distance to the waypoint has not shrunk by ``progress_m`` for ``stall_s``.
* **Detour**: among the bins at least ``free_m`` deep with a neighbour in azimuth at least
  ``flank_m`` deep (a slot between two rocks at the stop distance is no way through), the
  one whose centre direction is nearest the goal's, but at least ``min_turn_deg`` off it (the
  goal's own direction did not work), and not one that already failed for this waypoint (a
  detour that ran out of time is not tried again while another is open); the
  side (clockwise or not) of a waypoint's first detour is preferred for its later ones, as a wall
  follower keeps its hand on one wall. The reference becomes the point ``reach`` along that
  direction (the bin's depth less ``stop_m``, at most ``max_detour_m``), held in {w}.
* **Up or down** is a candidate too, towards the goal's side, where the goal lies at least
  ``min_climb_deg`` above or below (a shaft whose next waypoint is up and across, behind rock):
  the band does not see straight up, so it is taken ``max_detour_m`` deep, and the safety
  filter, which sees a roof or a floor through the outer stacks, stops it short of one.
* **Back to the waypoint** when that point is within ``arrive_m``, or after its time (its length
  at ``speed_mps`` plus ``grace_s``); the stall clock starts again.

Only the position error part of the observation changes; velocity and LiDAR bins reach the
controller, and the safety filter, as measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import numpy.typing as npt

from rmfcli.errors import ConfigError
from rmfcli.features import OBS_FEATURES_START, OBS_GOAL_ERROR, FeatureParams, bin_directions

# A jump of the waypoint distance by more than this in one decision is a new waypoint, metres.
_NEW_WAYPOINT_M = 1.0
# Two headings this close (cosine; 30°) are the same detour.
_SAME_HEADING = math.cos(math.radians(30.0))
# The preferred side's head start in the choice of a detour, as a cosine.
_SIDE_BONUS = 0.3


@dataclass(frozen=True)
class DetourParams:
    """Settings of the detour (module docstring); every one a positive number."""

    stall_s: float = 4.0
    progress_m: float = 0.5
    free_m: float = 1.5
    min_turn_deg: float = 40.0
    min_climb_deg: float = 17.5
    flank_m: float = 0.8
    max_detour_m: float = 2.0
    arrive_m: float = 0.4
    speed_mps: float = 0.3
    grace_s: float = 2.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not (
                isinstance(value, int | float) and math.isfinite(value) and value > 0
            ):
                raise ConfigError(f"detour: {f.name} must be a positive number, got {value!r}")


class Detour:
    """Rewrites an observation's waypoint error while a detour is flown (module docstring).

    Stateful: call ``reset()`` at the start of every episode."""

    def __init__(
        self,
        features: FeatureParams,
        params: DetourParams | None = None,
        *,
        stop_m: float = 0.5,
        decision_period_s: float = 0.1,
    ) -> None:
        """``stop_m``: the safety filter's stop distance, metres (a detour point stops that
        short of its bin's return); ``decision_period_s``: the policy's, seconds."""
        self.features = features
        self.params = params or DetourParams()
        if self.params.free_m <= stop_m:
            raise ConfigError(
                f"detour: free_m ({self.params.free_m}) must exceed the filter's stop distance "
                f"({stop_m})"
            )
        self.stop_m = stop_m
        self.decision_period_s = decision_period_s
        self._directions = bin_directions(features)  # (N·K, 3) unit, {b}
        self.reset()

    def reset(self) -> None:
        self._last_distance_m = math.inf
        self._best_m = math.inf
        self._stalled_s = 0.0
        self._side = 0  # +1 counter-clockwise of the goal, −1 clockwise, 0 not chosen yet
        self._target: npt.NDArray[np.float64] | None = None  # detour point − p_ref, {w}
        self._heading: npt.NDArray[np.float64] | None = None  # its unit direction, {w}
        self._failed: list[npt.NDArray[np.float64]] = []  # this waypoint's timed-out headings
        self._left_s = 0.0
        self.detours = 0  # how many this episode (for reports and tests)

    @property
    def active(self) -> bool:
        return self._target is not None

    def __call__(self, observation: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.float32]:
        """The observation the controller should see: as given, or with the error to the
        detour point in place of the error to the waypoint."""
        p = self.params
        obs = np.asarray(observation, dtype=np.float32).reshape(-1)
        error = obs[OBS_GOAL_ERROR].astype(np.float64)  # p_ref − p
        distance = float(np.linalg.norm(error))
        if distance > self._last_distance_m + _NEW_WAYPOINT_M:
            self._new_waypoint()
        self._last_distance_m = distance
        if distance < self._best_m - p.progress_m:
            self._best_m, self._stalled_s = distance, 0.0
        else:
            self._stalled_s += self.decision_period_s
        if self._target is not None:
            to_target = self._target + error  # (D − p_ref) + (p_ref − p) = D − p
            self._left_s -= self.decision_period_s
            arrived = float(np.linalg.norm(to_target)) < p.arrive_m
            if arrived or self._left_s <= 0.0:
                if not arrived and self._heading is not None:
                    self._failed.append(self._heading)
                self._end(distance)
            else:
                return _with_error(obs, to_target)
        if self._stalled_s >= p.stall_s and distance > p.arrive_m:
            offset = self._choose(obs, error)
            if offset is not None:
                self._target = offset - error  # D − p_ref
                self._heading = offset / float(np.linalg.norm(offset))
                self._left_s = float(np.linalg.norm(offset)) / p.speed_mps + p.grace_s
                self.detours += 1
                self._stalled_s = 0.0
                return _with_error(obs, offset)
        return obs

    def _new_waypoint(self) -> None:
        self._best_m = math.inf
        self._stalled_s = 0.0
        self._side = 0
        self._target = None
        self._failed = []

    def _end(self, distance: float) -> None:
        self._target = None
        self._best_m, self._stalled_s = distance, 0.0

    def _choose(
        self, obs: npt.NDArray[np.float32], error: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float64] | None:
        """(3,) the detour point relative to the RMF, metres, {w}; None without an open bin."""
        p = self.params
        ranges = obs[OBS_FEATURES_START : OBS_FEATURES_START + self.features.size].astype(
            np.float64
        )
        goal = error / max(float(np.linalg.norm(error)), 1e-9)
        vertical = np.array([[0.0, 0.0, 1.0 if goal[2] >= 0.0 else -1.0]])
        climb = abs(float(goal[2])) >= math.sin(math.radians(p.min_climb_deg))
        u = np.vstack([self._directions, vertical])
        ranges = np.append(ranges, p.max_detour_m + self.stop_m if climb else 0.0)
        cosine = u @ goal
        bins = ranges[:-1].reshape(self.features.sectors, self.features.stacks)
        flanks = np.maximum(np.roll(bins, 1, axis=0), np.roll(bins, -1, axis=0)).reshape(-1)
        flanks = np.append(flanks, np.inf)  # the vertical has no neighbours in azimuth
        open_ = np.isfinite(ranges) & (ranges >= p.free_m) & (flanks >= p.flank_m)
        open_ &= cosine <= math.cos(math.radians(p.min_turn_deg))
        tried = np.zeros(len(u), dtype=bool)
        for heading in self._failed:
            tried |= u @ heading > _SAME_HEADING
        if (open_ & ~tried).any():
            open_ &= ~tried
        if not open_.any():
            return None
        # Which side of the goal each direction lies on, about the vertical.
        side = np.sign(goal[0] * u[:, 1] - goal[1] * u[:, 0])
        score = cosine + np.where((self._side != 0) & (side == self._side), _SIDE_BONUS, 0.0)
        best = int(np.argmax(np.where(open_, score, -np.inf)))
        if self._side == 0 and side[best] != 0:
            self._side = int(side[best])
        reach = min(float(ranges[best]) - self.stop_m, p.max_detour_m)
        return u[best] * reach


def _with_error(
    obs: npt.NDArray[np.float32], error: npt.NDArray[np.float64]
) -> npt.NDArray[np.float32]:
    out = obs.copy()
    out[OBS_GOAL_ERROR] = error
    return out
