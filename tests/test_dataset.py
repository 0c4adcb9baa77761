"""The synthetic mine flight: deterministic, the right topics, mist that SOR removes."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from rmfcli.bags import open_bag, stitch_paths
from rmfcli.bags.pipelines import inspect_bag
from rmfcli.cli import cli
from rmfcli.dataset.mine import MineConfig, ScanSimulator, flight, generate_mine_bag, mist_clouds
from rmfcli.filtering import SorParams, statistical_outlier_removal
from rmfcli.geometry import make_transform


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
    mist = mist_clouds(cfg, traj)
    sim = ScanSimulator(cfg, mist)
    removed_mist = removed_wall = n_mist = n_wall = 0
    for k in range(0, 3000, 500):  # scans along the route
        T = make_transform(traj.quaternion[k], traj.position[k])
        scan = sim.scan(T, k)
        world = scan.points @ T[:3, :3].T + T[:3, 3]
        wall = world[~scan.is_mist]
        X, Y = cfg.extent_m
        assert (wall[:, 2] > -0.5).all() and (wall[:, 2] < cfg.height_m + 0.5).all()
        assert (
            (wall[:, 0] > -0.5).all()
            and (wall[:, 0] < X + 0.5).all()
            and (wall[:, 1] < Y + 0.5).all()
        )
        keep = statistical_outlier_removal(scan.points, SorParams()).keep
        removed_mist += int((~keep & scan.is_mist).sum())
        removed_wall += int((~keep & ~scan.is_mist).sum())
        n_mist += int(scan.is_mist.sum())
        n_wall += int((~scan.is_mist).sum())
    assert n_mist > 100
    assert removed_mist / n_mist > 0.9  # the mist goes …
    assert removed_wall / n_wall < 0.5  # … and most of the walls stay


def test_dataset_mine_command(tmp_path: Path) -> None:
    out = tmp_path / "d.bag"
    res = CliRunner().invoke(cli, ["dataset", "mine", "-o", str(out), "--duration", "0.5"])
    assert res.exit_code == 0 and "SYNTHETIC" in res.stdout and out.exists()
    res = CliRunner().invoke(
        cli, ["dataset", "mine", "-o", str(tmp_path / "d.txt"), "--duration", "1"]
    )
    assert res.exit_code == 2 and "name it *.bag" in res.stderr
    assert not (tmp_path / "d.txt").exists()
