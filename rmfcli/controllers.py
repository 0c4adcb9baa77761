"""Non-learned controllers on the policy's own observation.

``PotentialFieldController`` is the thesis' §6.5.1 idea made into a controller: attraction to
the waypoint and repulsion from the N·K LiDAR distances of ``s_pc``. Two settings of it have
names (``BASELINES``, ``--controller``):

- ``potential-field``: the classic field (Khatib's attraction + repulsion, nothing else), the
  yardstick every trained policy must beat. Like every such field it stalls in local minima,
  where an obstacle straight ahead cancels the pull of the goal.
- ``vortex-field``: the same field plus a tangential ("vortex") term that slides around an
  obstacle between the RMF and the goal. It is the expert that training clones and queries
  (``rmfcli.rl.factory``), so the gains' defaults are its gains.

It reads only the (30,) obstacle-avoidance observation: [p_ref − p (3), −v (3), s_pc (N·K)].
The bins' directions are in {b}; the RMF holds its yaw at 0, so {b} and {w} differ by the small
tilt only and the repulsion is applied in {w} as is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rmfcli.features import FeatureParams, bin_directions


@dataclass(frozen=True)
class PotentialFieldGains:
    """Gains of the potential field.

    Attributes:
        position: desired speed per metre of goal error, 1/s.
        max_speed_mps: cap on the attraction's desired speed.
        velocity: acceleration per m/s of velocity error, 1/s.
        influence_m: obstacles nearer than this (from the RMF's surface) repel.
        repulsion: strength of the repulsion, m²/s.
        body_radius_m: subtracted from each range (the RMF's half-diagonal).
        tangential: gain of the sideways slide around an obstacle that blocks the goal.
        side_bias: how far (cosine) the goal must lie clockwise before the slide turns clockwise.
    """

    position: float = 0.8
    max_speed_mps: float = 1.0
    velocity: float = 2.0
    influence_m: float = 1.0
    repulsion: float = 0.4
    body_radius_m: float = 0.25
    tangential: float = 0.5
    side_bias: float = 0.3


CLASSIC_FIELD = "potential-field"
VORTEX_FIELD = "vortex-field"


def baseline_gains(name: str) -> PotentialFieldGains:
    """The gains of the named baseline (``BASELINES``)."""
    if name == CLASSIC_FIELD:
        return PotentialFieldGains(tangential=0.0)
    if name == VORTEX_FIELD:
        return PotentialFieldGains()
    raise ValueError(f"unknown baseline {name!r}; known: {', '.join(BASELINES)}")


BASELINES: tuple[str, ...] = (CLASSIC_FIELD, VORTEX_FIELD)


def attraction_velocity(
    error_world: npt.NDArray[np.float64], gains: PotentialFieldGains
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Desired velocity towards the goal, (B, 3) m/s, and the goal distance (B, 1) m.

    Proportional to the error up close, capped at ``max_speed_mps`` far away.
    """
    norm = np.linalg.norm(error_world, axis=1, keepdims=True)
    scale = np.minimum(gains.position, gains.max_speed_mps / np.maximum(norm, 1e-9))
    return error_world * scale, norm


class GoalSeekingController:
    """The attraction alone, on the first six numbers of any observation: the tracking
    controller's expert (its observation has no LiDAR)."""

    def __init__(self, gains: PotentialFieldGains | None = None) -> None:
        self.gains = gains or PotentialFieldGains()

    def reset(self) -> None:
        """Stateless."""

    def __call__(self, observation: npt.NDArray[np.floating]) -> npt.NDArray[np.float32]:
        obs = np.asarray(observation, dtype=np.float64)
        batch = obs.reshape(-1, obs.shape[-1])
        v_des, _ = attraction_velocity(batch[:, 0:3], self.gains)
        accel = np.clip(self.gains.velocity * (v_des + batch[:, 3:6]), -1.0, 1.0).astype(np.float32)
        return accel.reshape((*obs.shape[:-1], 3))


class PotentialFieldController:
    """Attraction to the waypoint plus repulsion from near LiDAR bins, as a velocity field
    tracked by a proportional acceleration law; the output is clipped to [−1, 1]³ m/s².
    """

    def __init__(
        self, features: FeatureParams | None = None, gains: PotentialFieldGains | None = None
    ) -> None:
        self.features = features or FeatureParams()
        self.gains = gains or PotentialFieldGains()
        self._directions = bin_directions(self.features)

    def reset(self) -> None:
        """Stateless; present so every controller can be reset between episodes."""

    def __call__(self, observation: npt.NDArray[np.floating]) -> npt.NDArray[np.float32]:
        """Args:
            observation: (6 + N·K,) obstacle-avoidance observation, or (B, 6 + N·K).

        Returns:
            (3,) or (B, 3) float32 commanded acceleration in [−1, 1], m/s², {w}.
        """
        obs = np.asarray(observation, dtype=np.float64)
        batch = obs.reshape(-1, obs.shape[-1])
        g = self.gains
        error, velocity = batch[:, 0:3], -batch[:, 3:6]
        dist = np.maximum(batch[:, 6 : 6 + self.features.size] - g.body_radius_m, 0.05)
        v_des, norm = attraction_velocity(error, g)
        # Khatib's potential: (1/d − 1/d₀)/d² away from each near bin.
        push = np.where(dist < g.influence_m, (1.0 / dist - 1.0 / g.influence_m) / dist**2, 0.0)
        # Near the goal the repulsion fades, so goals close to an obstacle stay reachable (spawns
        # and goals keep 0.5 m of clearance, and the goal test needs 0.25–0.45 m).
        fade = np.clip((norm - g.body_radius_m) / g.influence_m, 0.0, 1.0)
        v_rep = -g.repulsion * fade * (push @ self._directions)
        # Where the repulsion opposes the attraction (an obstacle between the RMF and the goal)
        # the field has a saddle; a tangential term slides around the obstacle instead of
        # stalling there. It turns towards the goal's side, but counter-clockwise (seen from
        # above) unless the goal lies clearly clockwise: a side chosen by the sign alone would
        # switch right at the symmetric saddle, where a policy cloned from the field then
        # averages both sides to zero and stalls. The bias moves the switch off the symmetric
        # line, to where the attraction already has a sideways part.
        tangent = np.stack([-v_rep[:, 1], v_rep[:, 0], np.zeros(len(v_rep))], axis=1)
        t_dot_e = np.einsum("ij,ij->i", tangent, error)
        t_norm = np.linalg.norm(tangent, axis=1)
        side = np.where(t_dot_e < -g.side_bias * t_norm * norm[:, 0], -1.0, 1.0)[:, None]
        rep_norm = np.linalg.norm(v_rep, axis=1, keepdims=True)
        opposing = np.clip(
            -np.einsum("ij,ij->i", v_rep, error)[:, None] / np.maximum(rep_norm * norm, 1e-9),
            0.0,
            1.0,
        )
        v_des += v_rep + g.tangential * opposing * side * tangent
        accel = np.clip(g.velocity * (v_des - velocity), -1.0, 1.0).astype(np.float32)
        return accel.reshape((*obs.shape[:-1], 3))
