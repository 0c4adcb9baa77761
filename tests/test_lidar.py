"""The simulated LiDAR (SPEC §2): exact ranges and agreement of the two backends."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rmfcli.errors import ConfigError
from rmfcli.sim.env import RmfEnv
from rmfcli.sim.lidar import Lidar, LidarNoise
from rmfcli.sim.lidar_profiles import get_profile
from rmfcli.sim.sensors import SimulatedLidar
from rmfcli.sim.stages import STAGES, random_layout, random_spawn_goal
from rmfcli.sim.world import Box, Cylinder, World

BACKENDS = ["open3d", "pybullet"]


@pytest.mark.parametrize("backend", BACKENDS)
def test_ranges_to_a_box_and_a_cylinder_are_right_to_1_cm(backend: str) -> None:
    origin = np.array([0.0, 0.0, 2.0])
    box = Box((3.5, 0.0, 2.0), (1.0, 2.0, 2.0))  # face at x = 3.0
    cyl = Cylinder((0.0, 4.0, 2.0), 0.6, 2.0)  # surface 3.4 m away along +y
    lidar = Lidar("os1-64", backend)
    lidar.set_world(World("known", obstacles=(box, cyl), floor_size=None))
    ranges = lidar.scan(origin, np.eye(3))
    d = lidar.directions_body
    # Box face: rays with |y| and |z| within the face at x = 3.
    t_box = 3.0 / np.maximum(d[:, 0], 1e-9)
    hit_box = (d[:, 0] > 0) & (np.abs(d[:, 1] * t_box) < 0.95) & (np.abs(d[:, 2] * t_box) < 0.95)
    assert hit_box.sum() > 100
    np.testing.assert_allclose(ranges[hit_box], t_box[hit_box], atol=0.01)
    # Cylinder: exact ray–circle intersection in xy, inside its height.
    cx, cy, r = 0.0, 4.0, 0.6
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = -2 * (d[:, 0] * cx + d[:, 1] * cy)
    c = cx**2 + cy**2 - r**2
    disc = b**2 - 4 * a * c
    with np.errstate(invalid="ignore"):
        t_cyl = (-b - np.sqrt(disc)) / (2 * a)
    # Rays that pass well inside the circle (grazing rays meet the 64-gon's edges instead).
    miss_distance = np.abs(d[:, 0] * cy - d[:, 1] * cx) / np.sqrt(a)
    hit_cyl = (miss_distance < r - 0.02) & (d[:, 1] > 0) & (np.abs(d[:, 2] * t_cyl) < 0.95)
    assert hit_cyl.sum() > 50
    np.testing.assert_allclose(ranges[hit_cyl], t_cyl[hit_cyl], atol=0.01)
    # Nothing else is there: every other ray misses.
    near_box = (d[:, 0] > 0) & (np.abs(d[:, 1] * t_box) < 1.1) & (np.abs(d[:, 2] * t_box) < 1.1)
    near_cyl = (miss_distance < r + 0.02) & (d[:, 1] > 0) & (np.abs(d[:, 2]) * 3.3 < 1.1)
    assert np.all(np.isinf(ranges[~near_box & ~near_cyl]))
    lidar.close()


def test_unknown_profile_and_backend_are_refused() -> None:
    with pytest.raises(ConfigError, match="known profiles: os1-64, puck-lite"):
        get_profile("hdl-64")
    with pytest.raises(ConfigError, match="known backends"):
        Lidar("os1-64", "embree")
    with pytest.raises(ConfigError, match="profile"):
        RmfEnv(stage=1, lidar_profile="vlp-32")


@pytest.mark.parametrize("stage", [1, 2, 3, 4])
def test_backends_agree_on_every_training_stage(stage: int) -> None:
    rng = np.random.default_rng(stage)
    o3d, pyb = Lidar("os1-64", "open3d"), Lidar("os1-64", "pybullet")
    agree = total = 0
    diffs = []
    for _ in range(3):
        world = random_layout(STAGES[stage], rng)
        o3d.set_world(world)
        pyb.set_world(world)
        for _ in range(3):
            spawn, _ = random_spawn_goal(world, 4.0, rng)
            yaw = rng.uniform(-0.3, 0.3)
            rot = np.array(
                [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
            )
            a, b = o3d.scan(spawn, rot), pyb.scan(spawn, rot)
            agree += int(np.sum(np.isfinite(a) == np.isfinite(b)))
            total += len(a)
            both = np.isfinite(a) & np.isfinite(b)
            diffs.append(np.abs(a[both] - b[both]))
    assert agree / total >= 0.999
    assert np.percentile(np.concatenate(diffs), 99) <= 0.005
    o3d.close()
    pyb.close()


def test_reshuffled_obstacles_never_leave_the_backends_disagreeing() -> None:
    # Two environments with the same seed differ only in the backend; re-shuffling every 3 steps
    # must move the obstacles for both.
    envs = [RmfEnv(stage=3, lidar_backend=b, epoch_steps=3, episode_s=0.5) for b in BACKENDS]
    for env in envs:
        env.reset(seed=11)
    layouts = set()
    for _ in range(4):
        for _ in range(5):
            for env in envs:
                _, _, term, trunc, _ = env.step(np.zeros(3, dtype=np.float32))
                if term or trunc:
                    env.reset()
            sensors = [env.sensor for env in envs]
            assert all(isinstance(s, SimulatedLidar) for s in sensors)
            a, b = (s.ranges for s in sensors if isinstance(s, SimulatedLidar))
            assert np.mean(np.isfinite(a) == np.isfinite(b)) >= 0.999
            both = np.isfinite(a) & np.isfinite(b)
            assert np.percentile(np.abs(a[both] - b[both]), 99) <= 0.005
        assert envs[0].world == envs[1].world
        layouts.add(envs[0].world)
    assert len(layouts) >= 2
    for env in envs:
        env.close()


def test_noise_dropout_and_spurious_points_change_the_scan() -> None:
    world = World("wall", obstacles=(Box((3.5, 0.0, 2.0), (1.0, 20.0, 20.0)),), floor_size=None)
    clean = Lidar("os1-64")
    clean.set_world(world)
    noisy = Lidar(
        "os1-64", noise=LidarNoise(range_std_m=0.02, dropout_prob=0.1, spurious_prob=0.01)
    )
    noisy.set_world(world)
    origin, rot = np.array([0.0, 0.0, 2.0]), np.eye(3)
    a = clean.scan(origin, rot)
    b = noisy.scan(origin, rot, np.random.default_rng(0))
    hits = np.isfinite(a)
    lost = hits & np.isinf(b)
    assert 0.07 < lost.sum() / hits.sum() < 0.13
    near = np.isfinite(b) & (b < a - 0.2)
    assert 0.003 < near.mean() < 0.02
    kept = np.isfinite(b) & ~near
    assert 0.015 < np.std(b[kept] - a[kept]) < 0.025
    with pytest.raises(ConfigError):
        LidarNoise(dropout_prob=1.5)


def test_points_are_in_the_body_frame() -> None:
    world = World("wall", obstacles=(Box((3.5, 0.0, 2.0), (1.0, 20.0, 20.0)),), floor_size=None)
    lidar = Lidar("puck-lite")
    lidar.set_world(world)
    yaw = math.radians(90)
    rot = np.array(
        [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
    )
    pts = lidar.points_body(lidar.scan(np.array([0.0, 0.0, 2.0]), rot))
    # Body x points to world +y, so the wall at world x = 3 is at body y = −3.
    assert len(pts) > 1000
    np.testing.assert_allclose(pts[:, 1], -3.0, atol=0.01)


def test_worlds_show_checks_the_lidar_profile() -> None:
    from click.testing import CliRunner

    from rmfcli.cli import cli

    bad = CliRunner().invoke(cli, ["worlds", "show", "straight", "--lidar-profile", "hdl-64"])
    assert bad.exit_code == 2
    err = bad.stderr.strip().splitlines()
    assert len(err) == 1 and "known profiles: os1-64, puck-lite" in err[0]
    good = CliRunner().invoke(
        cli, ["worlds", "show", "straight", "--lidar-profile", "puck-lite", "--json"]
    )
    assert good.exit_code == 0, good.output
    import json

    view = json.loads(good.stdout)["lidar_at_spawn"]
    assert view["rays"] == 28_800 and 0 < view["returns"] <= view["rays"]
    assert 0.3 <= view["nearest_m"] < 5.0  # the spawn sits in a 2.5–2.7 m wide passage


@pytest.mark.parametrize("backend", BACKENDS)
def test_every_core_casts_the_same_ranges_as_one_thread(backend: str) -> None:
    # `make bench` compares the backends with one ray thread and with every core.
    world = random_layout(STAGES[4], np.random.default_rng(4))
    spawn, _ = random_spawn_goal(world, 4.0, np.random.default_rng(5))
    one, every = Lidar("os1-64", backend, threads=1), Lidar("os1-64", backend, threads=0)
    for lidar in (one, every):
        lidar.set_world(world)
    a, b = one.scan(spawn, np.eye(3)), every.scan(spawn, np.eye(3))
    assert np.isfinite(a).mean() > 0.5
    np.testing.assert_array_equal(a, b)
    one.close()
    every.close()
    with pytest.raises(ConfigError, match="threads must be ≥ 0"):
        Lidar("os1-64", backend, threads=-1)
