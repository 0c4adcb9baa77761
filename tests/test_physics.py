"""Vehicle, controller and PyBullet physics (SPEC §1) against the issue's numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rmfcli.sim.env import RmfEnv
from rmfcli.sim.vehicle import AccelerationController, VehicleParams, allocation_matrix
from rmfcli.sim.world import Box, World

OPEN = World("open", floor_size=(20.0, 20.0), spawn=(0.0, 0.0, 3.0), waypoints=((9.0, 9.0, 3.0),))


def yaw_deg(q_xyzw: np.ndarray) -> float:
    x, y, z, w = q_xyzw
    return math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def fly(env: RmfEnv, action: tuple[float, float, float], seconds: float) -> list[dict]:
    infos = []
    for _ in range(round(seconds * env.config.decision_hz)):
        _, _, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
        infos.append(info)
        if terminated or truncated:
            break
    return infos


def test_allocation_matrix_is_eq_2_8_and_hover_is_within_limits() -> None:
    p = VehicleParams()
    b = allocation_matrix(p)
    hover = np.full(4, p.hover_thrust_n / 4 / p.thrust_constant)
    np.testing.assert_allclose(b @ hover, [p.hover_thrust_n, 0, 0, 0], atol=1e-9)
    assert 2.0 <= p.max_thrust_n / p.hover_thrust_n <= 3.0
    # u = Bᵀ(BBᵀ)⁻¹τ inverts B.
    tau = np.array([6.0, 0.01, -0.02, 0.003])
    u = b.T @ np.linalg.solve(b @ b.T, tau)
    np.testing.assert_allclose(b @ u, tau, atol=1e-9)


def test_rotor_saturation_limits_the_thrust() -> None:
    p = VehicleParams()
    ctrl = AccelerationController(p, accel_limit_mps2=100.0)
    thrust, _ = ctrl.wrench((0.0, 0.0, 100.0), np.eye(3), (0.0, 0.0, 0.0))
    assert thrust == pytest.approx(p.max_thrust_n)
    assert np.all(ctrl.rotor_speeds_radps <= p.rotor_speed_max_radps + 1e-9)


def test_zero_action_hovers_within_5_cm_for_10_s() -> None:
    env = RmfEnv(world=OPEN)
    _, info0 = env.reset(seed=0)
    infos = fly(env, (0.0, 0.0, 0.0), 10.0)
    assert len(infos) == 100 and not any(i["collision"] for i in infos)
    assert np.linalg.norm(infos[-1]["position"] - info0["position"]) < 0.05
    assert max(abs(yaw_deg(i["quaternion_xyzw"])) for i in infos) < 2.0
    env.close()


@pytest.mark.parametrize("action", [(1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.6, 0.6, -0.5)])
def test_constant_action_gives_that_acceleration(action: tuple[float, float, float]) -> None:
    env = RmfEnv(world=OPEN)
    env.reset(seed=0)
    infos = fly(env, action, 1.3)
    v_settled, v_end = infos[2]["velocity"], infos[12]["velocity"]  # t = 0.3 s and 1.3 s
    accel = (v_end - v_settled) / 1.0
    np.testing.assert_allclose(accel, action, atol=0.15)
    assert max(abs(yaw_deg(i["quaternion_xyzw"])) for i in infos) < 2.0
    env.close()


def test_floor_contact_ends_the_episode_with_collision() -> None:
    env = RmfEnv(
        world=World(
            "low", floor_size=(20.0, 20.0), spawn=(0.0, 0.0, 0.6), waypoints=((5.0, 0.0, 1.0),)
        )
    )
    env.reset(seed=0)
    infos = fly(env, (0.0, 0.0, -1.0), 5.0)
    assert infos[-1]["collision"] and len(infos) < 50
    env.close()


def test_obstacle_contact_ends_the_episode_with_collision() -> None:
    wall = Box((2.0, 0.0, 2.0), (0.4, 4.0, 4.0))
    env = RmfEnv(
        world=World("wall", obstacles=(wall,), spawn=(0.0, 0.0, 2.0), waypoints=((5.0, 0.0, 2.0),))
    )
    env.reset(seed=0)
    infos = fly(env, (1.0, 0.0, 0.0), 5.0)
    last = infos[-1]
    assert last["collision"]
    assert 1.6 < last["position"][0] < 1.7  # the wall's face (1.8 m) less half the RMF (0.15 m)
    env.close()


@pytest.mark.parametrize(("lidar_hz", "decision_hz"), [(7, 7), (10, 3), (10, 20)])
def test_rates_that_do_not_divide_are_refused(lidar_hz: int, decision_hz: int) -> None:
    from rmfcli.errors import ConfigError

    with pytest.raises(ConfigError, match="multiple"):
        RmfEnv(world=OPEN, lidar_hz=lidar_hz, decision_hz=decision_hz)


def test_a_slower_decision_rate_holds_the_action_for_whole_lidar_periods() -> None:
    env = RmfEnv(world=OPEN, decision_hz=5)
    env.reset(seed=0)
    infos = fly(env, (1.0, 0.0, 0.0), 1.0)
    assert len(infos) == 5 and infos[0]["time_s"] == pytest.approx(0.2)
    assert infos[-1]["velocity"][0] == pytest.approx(1.0, abs=0.15)
    env.close()


def test_reshuffles_reuse_collision_shapes() -> None:
    # PyBullet never frees a used shape: a client that made new ones per re-shuffle grew
    # by ~17 shapes an epoch. Shapes are made once per geometry and bodies replaced.
    from rmfcli.sim.physics import PhysicsWorld
    from rmfcli.sim.stages import STAGES, random_layout

    world = PhysicsWorld(VehicleParams())
    rng = np.random.default_rng(0)
    world.set_world(random_layout(STAGES[4], rng))
    shapes, bodies = world._static.shape_count, len(world._static.body_ids)
    for _ in range(30):
        world.set_world(random_layout(STAGES[4], rng))
    assert world._static.shape_count == shapes
    assert len(world._static.body_ids) == bodies
    probe = world._pb.createCollisionShape(
        world._pb.GEOM_SPHERE, radius=0.1, physicsClientId=world.client
    )
    assert probe <= shapes + 2  # the RMF's own shape, then the probe
    world.close()
