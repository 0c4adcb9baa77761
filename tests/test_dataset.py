"""The synthetic mine flight: deterministic, the right topics, mist that SOR removes, walls
cast by the simulator's LiDAR that KISS-ICP registers, any length of flight, streamed."""

from __future__ import annotations

import hashlib
import itertools
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from rmfcli.bags import open_bag, stitch_paths
from rmfcli.bags.pipelines import inspect_bag
from rmfcli.cli import cli
from rmfcli.dataset.mine import (
    MIST_CLEAR_M,
    MineConfig,
    ScanSimulator,
    _bulges,
    _messages,
    _sorted,
    flight,
    generate_mine_bag,
    mine_world,
    mist_clouds,
    route_waypoints,
)
from rmfcli.errors import ConfigError
from rmfcli.filtering import SorParams, statistical_outlier_removal
from rmfcli.geometry import make_transform
from rmfcli.sim.clearance import world_distance
from rmfcli.sim.lidar import Lidar


@pytest.fixture(scope="module")
def mine_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return generate_mine_bag(
        tmp_path_factory.mktemp("mine") / "m.bag", MineConfig(seed=3, duration_s=2.0)
    )


def test_the_bag_has_what_such_a_robot_records(mine_bag: Path) -> None:
    with open_bag(mine_bag) as bag:
        info = inspect_bag(bag)
        assert info["synthetic"] and "SYNTHETIC" in info["note"]
        types = {t["name"]: t["type"] for t in info["topics"]}
        assert types == {
            "/velodyne_points": "sensor_msgs/msg/PointCloud2",
            "/tf": "tf2_msgs/msg/TFMessage",
            "/tf_static": "tf2_msgs/msg/TFMessage",
            "/odometry": "nav_msgs/msg/Odometry",
            "/gbplanner_path": "nav_msgs/msg/Path",
            "/rmfcli/dataset_info": "std_msgs/msg/String",
        }
        assert [f["name"] for f in info["clouds"][0]["fields"]] == [
            "x",
            "y",
            "z",
            "intensity",
            "ring",
            "time",
        ]
        assert (
            info["poses"]["body_frame"] == "base_link" and info["poses"]["world_frame"] == "world"
        )
        clouds = list(bag.clouds())
        assert len(clouds) == 20  # 2 s at 10 Hz, from 0.2 s
        stamps = np.array([c.stamp_ns for c in clouds])
        assert set(np.diff(stamps)) == {100_000_000}
        c = clouds[-1]
        assert c.frame_id == "velodyne" and 25_000 < len(c.points) <= 28_800
        assert set(np.unique(c.fields["ring"])) == set(range(16))
        assert c.fields["time"].min() >= 0 and c.fields["time"].max() < 0.1
        sp = bag.sensor_poses("velodyne", stamps)
        assert sp.valid.all() and sp.source.startswith("tf")
        np.testing.assert_allclose(sp.T_body_sensor[:3, 3], (0.05, 0.0, 0.08))
        so = bag.sensor_poses("velodyne", stamps, "/odometry")
        np.testing.assert_allclose(so.positions, sp.positions, atol=1e-6)
        speed = np.linalg.norm(np.diff(sp.positions[-6:], axis=0), axis=1) / 0.1
        assert np.all((speed > 0.75) & (speed < 1.05))  # ramping up to 1 m/s over the first 2 s
        path = stitch_paths(bag.planner_paths())
        assert len(path) > 10 and np.linalg.norm(path[0, :2] - sp.positions[0, :2]) < 0.5


def test_deterministic_per_seed(tmp_path: Path, mine_bag: Path) -> None:
    again = generate_mine_bag(tmp_path / "a.bag", MineConfig(seed=3, duration_s=2.0))
    other = generate_mine_bag(tmp_path / "b.bag", MineConfig(seed=4, duration_s=2.0))

    def digest(p: Path) -> str:
        return hashlib.sha256(p.read_bytes()).hexdigest()

    assert digest(again) == digest(mine_bag)
    assert digest(other) != digest(mine_bag)


def test_points_lie_on_the_mine_and_sor_removes_the_mist() -> None:
    cfg = MineConfig(seed=0)
    traj = flight(cfg)
    world = mine_world(cfg)
    mist = mist_clouds(cfg, traj)
    sim = ScanSimulator(cfg, mist)
    removed_mist = removed_wall = n_mist = n_wall = 0
    for k in range(0, 3000, 500):  # scans along the route
        T = make_transform(traj.quaternion[k], traj.position[k])
        scan = sim.scan(T, k)
        wall = (scan.points @ T[:3, :3].T + T[:3, 3])[~scan.is_mist]
        # On the rock's surface, but for the 1 cm range noise (5 σ).
        assert np.abs(world_distance(wall, world)).max() < 5 * cfg.range_noise_m
        keep = statistical_outlier_removal(scan.points, SorParams()).keep
        removed_mist += int((~keep & scan.is_mist).sum())
        removed_wall += int((~keep & ~scan.is_mist).sum())
        n_mist += int(scan.is_mist.sum())
        n_wall += int((~scan.is_mist).sum())
    assert n_mist > 100
    assert removed_mist / n_mist > 0.9  # the mist goes …
    assert removed_wall / n_wall < 0.5  # … and most of the walls stay


def test_the_walls_are_the_simulators_lidar() -> None:
    """Without mist, stray returns and noise, a scan is exactly what sim/lidar.py's puck-lite
    sees of the mine: the same rays, range limits and casting."""
    cfg = MineConfig(seed=1, mist_clusters=0, stray_return_prob=0.0, range_noise_m=0.0)
    traj = flight(cfg)
    sim = ScanSimulator(cfg, mist_clouds(cfg, traj))
    lidar = Lidar("puck-lite")
    lidar.set_world(mine_world(cfg))
    for k in (40, 1500):
        T = make_transform(traj.quaternion[k], traj.position[k])
        scan = sim.scan(T, k)
        ranges = lidar.scan(T[:3, 3], T[:3, :3])
        np.testing.assert_array_equal(scan.points, lidar.points_body(ranges))
        hit = np.isfinite(ranges)
        beams = lidar.profile.beams
        np.testing.assert_array_equal(scan.ring, np.nonzero(hit)[0] % beams)
        assert not scan.is_mist.any()


def test_the_rock_is_rough_at_the_metre_scale_and_the_route_clear() -> None:
    field = _bulges((400, 300), 2.0, np.random.default_rng(0))
    assert field.shape == (400, 300) and abs(field.std() - 1.0) < 0.05
    # Gaussian smoothing of σ cells: neighbours correlate as exp(−1 / (4σ²)).
    corr = np.corrcoef(field[1:].ravel(), field[:-1].ravel())[0, 1]
    assert corr == pytest.approx(np.exp(-1 / 16), abs=0.02)
    cfg = MineConfig(seed=0, duration_s=None)
    traj = flight(cfg)
    clearance = world_distance(traj.position[::20], mine_world(cfg))
    assert clearance.min() > 1.2  # a flight 1.5–2.1 m up, 2.5 m from the walls nominally
    with pytest.raises(ConfigError, match="too much for 5 m entries"):
        MineConfig(relief_m=0.7)


def test_a_flight_longer_than_the_route_flies_it_again() -> None:
    short, long = flight(MineConfig(seed=2)), flight(MineConfig(seed=2, duration_s=400.0))
    assert long.t_s[-1] == pytest.approx(400.49)
    assert long.arclength[-1] > 2.5 * long.lap_m  # more than two laps …
    speed = np.linalg.norm(long.velocity[300:], axis=1)
    assert np.all((speed > 0.97) & (speed < 1.03))  # … at cruise speed throughout …
    yaw = np.unwrap(2 * np.arctan2(long.quaternion[:, 2], long.quaternion[:, 3]))
    assert np.abs(np.diff(yaw)).max() < 0.01  # … turning < 1 rad/s: no corner turns back
    # The bundled flight is the start of any longer one, mist included.
    n = len(short.t_s) - 2  # the last samples' finite differences differ
    np.testing.assert_array_equal(long.position[:n], short.position[:n])
    np.testing.assert_array_equal(long.quaternion[:n], short.quaternion[:n])
    a, b = mist_clouds(MineConfig(seed=2), short), mist_clouds(MineConfig(seed=2), long)
    np.testing.assert_array_equal(a.centers, b.centers)
    # Without a duration, one lap: back to the start, braking to a hover; the same mist.
    lap = flight(MineConfig(seed=2, duration_s=None))
    np.testing.assert_array_equal(mist_clouds(MineConfig(seed=2), lap).centers, a.centers)
    edge = np.linalg.norm(lap.position[:, None] - a.centers, axis=2).min(axis=0) - a.radii
    assert edge.min() > MIST_CLEAR_M - 0.05  # the scout flies beside the mist, not through
    start = route_waypoints(MineConfig(seed=2))[0]
    assert np.linalg.norm(lap.position[-1, :2] - start[:2]) < 0.05
    assert np.linalg.norm(lap.velocity[-1]) < 1e-6
    yaw = np.unwrap(2 * np.arctan2(lap.quaternion[:, 2], lap.quaternion[:, 3]))
    assert np.abs(np.diff(yaw)).max() < 0.01  # < 1 rad/s: no turn on the spot, at the end neither


def test_messages_stream() -> None:
    """The bag is written as the messages come: the first seconds of an hour's flight are
    ready at once (nothing holds the whole flight's scans)."""
    t0 = time.perf_counter()
    msgs = list(itertools.islice(_sorted(_messages(MineConfig(duration_s=3600.0))), 200))
    assert time.perf_counter() - t0 < 30.0
    stamps = [m[2] for m in msgs]
    assert stamps == sorted(stamps)
    assert sum(m[0] == "/velodyne_points" for m in msgs) >= 5


@pytest.mark.slow
def test_kiss_icp_registers_the_default_walls(tmp_path: Path) -> None:
    """Issue 12: the default mine's relief is enough for KISS-ICP (≤ 0.2 m ATE asked); the
    old near-planar walls (6 cm relief) were not."""
    pytest.importorskip("kiss_icp")
    from rmfcli.odometry import LidarOdometry, ate_rmse

    bag = generate_mine_bag(tmp_path / "m.bag", MineConfig(seed=5, duration_s=15.0))
    with open_bag(bag) as b:
        clouds = list(b.clouds(keep_fields=False))
        truth = b.sensor_poses(clouds[0].frame_id, [c.stamp_ns for c in clouds])
    odo = LidarOdometry()
    for c in clouds:
        odo.add(c.points)
    T_true = make_transform(truth.quaternions, truth.positions) @ truth.T_body_sensor
    assert ate_rmse(np.asarray(odo.poses)[:, :3, 3], T_true[:, :3, 3]) < 0.15


def test_dataset_mine_command(tmp_path: Path) -> None:
    out = tmp_path / "d.bag"
    res = CliRunner().invoke(cli, ["dataset", "mine", "-o", str(out), "--duration", "0.5"])
    assert res.exit_code == 0 and "SYNTHETIC" in res.stdout and out.exists()
    res = CliRunner().invoke(
        cli, ["dataset", "mine", "-o", str(tmp_path / "d.txt"), "--duration", "1"]
    )
    assert res.exit_code == 2 and "name it *.bag" in res.stderr
    assert not (tmp_path / "d.txt").exists()
