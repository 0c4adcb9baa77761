"""Rewards of SPEC §5 (thesis Eq. 6.8–6.12), pure numpy.

Each function takes the observation pieces it needs and returns a float; the branch of
Eq. 6.10/6.12 that applies is chosen by ``oa_reward`` / ``tracking_reward``. Parameters are the
thesis' by default (Eq. 7.1, 7.2, Tables 7.2, 7.5); a training preset may rescale them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from rmfcli.errors import ConfigError

FloatArray = npt.NDArray[np.floating[Any]]

OA_Q = (0.7, 0.7, 1.1, 0.03, 0.03, 0.05)
OA_R = (0.001, 0.001, 0.0009)
TRACKING_Q = (0.6, 0.6, 1.0, 0.03, 0.03, 0.05)
TRACKING_R = (0.001, 0.001, 0.001)


@dataclass(frozen=True)
class RewardParams:
    """Reward parameters of one training stage.

    Attributes:
        q: diagonal of Q (Eq. 6.8), weights of [p_ref − p (3), −v (3)].
        r: diagonal of R (Eq. 6.8), weights of the action.
        r_goal: reward for reaching the goal (Eq. 6.10).
        r_collision: penalty for a collision (Eq. 6.10), positive.
        sigma_stack: σ_k of Eq. 6.9 per stack, metres (top band first).
        delta_r_m: goal acceptance radius δ_r, metres.
        delta_v_mps: goal acceptance speed δ_v, m/s.
        r_outside: tracking penalty outside the path tube (Eq. 6.11).
        sigma_te: σ_te of Eq. 6.11 (m²: the thesis divides s_te² by 2σ_te).
        delta_track_m: radius of the path tube δ_track, metres.
        tracking_weight: 0 disables r_te (tracking session 1), 1 enables it.
        dense_scale: factor on every per-step term (r_quad, r_obst, r_te and −aᵀRa); 1 in the
            thesis. r_goal and r_collision are given as they apply.
    """

    q: tuple[float, ...] = OA_Q
    r: tuple[float, float, float] = OA_R
    r_goal: float = 10.0
    r_collision: float = 10.0
    sigma_stack: tuple[float, ...] = (0.15, 0.20, 0.15)
    delta_r_m: float = 0.25
    delta_v_mps: float = 0.3
    r_outside: float = 0.0
    sigma_te: float = 5.0
    delta_track_m: float = 1.0
    tracking_weight: float = 0.0
    dense_scale: float = 1.0

    def __post_init__(self) -> None:
        if len(self.q) != 6 or len(self.r) != 3:
            raise ConfigError("reward q needs 6 weights and r needs 3")
        if min(self.sigma_stack) <= 0:
            raise ConfigError(f"every σ_k must be > 0, got {self.sigma_stack}")
        if self.delta_r_m <= 0 or self.delta_v_mps <= 0:
            raise ConfigError("δ_r and δ_v must be > 0")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def goal_reached(
    goal_error_world: FloatArray, velocity_world: FloatArray, delta_r_m: float, delta_v_mps: float
) -> bool:
    """Whether ‖p_ref − p‖ < δ_r and ‖v‖ < δ_v (the success test of Eq. 6.10)."""
    return bool(
        np.linalg.norm(goal_error_world) < delta_r_m
        and np.linalg.norm(velocity_world) < delta_v_mps
    )


def action_cost(action: FloatArray, r_diag: tuple[float, ...]) -> float:
    """aᵀRa with diagonal R."""
    a = np.asarray(action, dtype=np.float64)
    return float(a @ (np.asarray(r_diag) * a))


def quadratic_reward(
    s_odom: FloatArray, action: FloatArray, q_diag: tuple[float, ...], r_diag: tuple[float, ...]
) -> float:
    """r_quad = −s_odomᵀ Q s_odom − aᵀ R a (Eq. 6.8)."""
    s = np.asarray(s_odom, dtype=np.float64)
    return -float(s @ (np.asarray(q_diag) * s)) - action_cost(action, r_diag)


def with_stacks(params: RewardParams, stacks: int) -> RewardParams:
    """``params`` with one σ_k per stack of a ``stacks``-stack feature layout.

    The thesis gives σ for its three stacks; for another count the profile (top band first) is
    resampled linearly over the elevation range, so K = 3 keeps it exactly.
    """
    sigma = params.sigma_stack
    if len(sigma) == stacks:
        return params
    profile = np.interp(
        np.linspace(0.0, 1.0, stacks), np.linspace(0.0, 1.0, len(sigma)), np.asarray(sigma)
    )
    return replace(params, sigma_stack=tuple(float(x) for x in profile))


def obstacle_reward(distances_m: FloatArray, sigma_stack: tuple[float, ...]) -> float:
    """r_obst = −Σ_i 1/(σ_k √(2π)) exp(−d_i² / (2σ_k²)) (Eq. 6.9).

    Args:
        distances_m: (N·K,) ``s_pc``, sector-major, so d_i belongs to stack i mod K.
        sigma_stack: (K,) σ per stack, metres (``with_stacks`` fits a profile to K).
    """
    d = np.asarray(distances_m, dtype=np.float64)
    k = len(sigma_stack)
    if len(d) % k:
        raise ValueError(f"{len(d)} distances do not split into stacks of {k} (one σ per stack)")
    sigma = np.tile(np.asarray(sigma_stack, dtype=np.float64), len(d) // k)
    return -float(np.sum(np.exp(-(d**2) / (2.0 * sigma**2)) / (sigma * math.sqrt(2.0 * math.pi))))


def tracking_term(s_te: FloatArray, params: RewardParams) -> float:
    """r_te (Eq. 6.11): −r_outside outside the tube, 1 − exp(s_te² / (2σ_te)) inside."""
    dist = float(np.linalg.norm(s_te))
    if dist > params.delta_track_m:
        return -params.r_outside
    return 1.0 - math.exp(dist**2 / (2.0 * params.sigma_te))


def _terminal_reward(
    action: FloatArray, reached: bool, collision: bool, params: RewardParams
) -> float | None:
    """The first two branches of Eq. 6.10 / 6.12 (goal first, as the thesis orders them), or
    None when neither applies."""
    if reached:
        return -params.dense_scale * action_cost(action, params.r) + params.r_goal
    if collision:
        return -params.dense_scale * action_cost(action, params.r) - params.r_collision
    return None


def oa_reward(
    s_odom: FloatArray,
    s_pc: FloatArray,
    action: FloatArray,
    *,
    reached: bool,
    collision: bool,
    params: RewardParams,
) -> float:
    """The obstacle-avoidance reward r_t (Eq. 6.10)."""
    terminal = _terminal_reward(action, reached, collision, params)
    if terminal is not None:
        return terminal
    return params.dense_scale * (
        quadratic_reward(s_odom, action, params.q, params.r)
        + obstacle_reward(s_pc, params.sigma_stack)
    )


def tracking_reward(
    s_odom: FloatArray,
    s_te: FloatArray,
    action: FloatArray,
    *,
    reached: bool,
    collision: bool,
    params: RewardParams,
) -> float:
    """The tracking reward (Eq. 6.12): Eq. 6.10 with r_te in place of r_obst."""
    terminal = _terminal_reward(action, reached, collision, params)
    if terminal is not None:
        return terminal
    r_te = tracking_term(s_te, params) if params.tracking_weight else 0.0
    return params.dense_scale * (
        quadratic_reward(s_odom, action, params.q, params.r) + params.tracking_weight * r_te
    )
