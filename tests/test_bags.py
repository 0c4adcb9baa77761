"""Round trips through every bag format on generated fixtures: clouds, tf, poses, path."""

from __future__ import annotations

import math
from pathlib import Path

import bag_fixtures as fx
import numpy as np
import pytest

from rmfcli.bags import open_bag, stitch_paths
from rmfcli.errors import BagError
from rmfcli.geometry import make_transform, quaternion_to_matrix, transform_points

FORMATS = {
    "ros1": "ros1-bag",
    "ros1-bz2": "ros1-bag",
    "ros1-lz4": "ros1-bag",
    "ros2-sqlite3": "ros2-sqlite3",
    "ros2-db3": "ros2-sqlite3",
    "ros2-mcap-folder": "ros2-mcap",
    "ros2-mcap": "ros2-mcap",
    "ros1-mcap": "ros1-mcap",
}


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return fx.write_all(tmp_path_factory.mktemp("bags"))


@pytest.mark.parametrize("name", list(FORMATS))
def test_every_format_reads_back_the_same_flight(bags: dict[str, Path], name: str) -> None:
    with open_bag(bags[name]) as bag:
        assert bag.format == FORMATS[name]
        assert {
            t: bag.topics[t].count for t in ("/points", "/tf", "/tf_static", "/odom", "/plan")
        } == {
            "/points": 3,
            "/tf": 31,
            "/tf_static": 1,
            "/odom": 31,
            "/plan": 1,
        }
        assert bag.topics["/points"].msgtype == "sensor_msgs/msg/PointCloud2"
        clouds = list(bag.clouds())
        assert [c.stamp_ns for c in clouds] == [fx.T0 + 250_000_000 + i * 10**9 for i in range(3)]
        for i, c in enumerate(clouds):
            want = fx.cloud_points(i)[2:]  # the NaN and the (0, 0, 0) rows are dropped
            np.testing.assert_array_equal(c.points, want)
            np.testing.assert_array_equal(
                c.fields["intensity"], np.arange(2, len(want) + 2, dtype=np.float32)
            )
            np.testing.assert_array_equal(
                c.fields["ring"], (np.arange(2, len(want) + 2) % 16).astype(np.uint16)
            )
            assert c.frame_id == "lidar"
            assert c.layout.point_step == 20
        # tf: base is the body frame (static mount), world the root; poses interpolated.
        stamps = [c.stamp_ns for c in clouds]
        sp = bag.sensor_poses("lidar", stamps)
        assert (sp.body_frame, sp.world_frame) == ("base", "world")
        assert sp.source.startswith("tf")
        np.testing.assert_allclose(
            sp.T_body_sensor, make_transform(fx.MOUNT_Q, fx.MOUNT_XYZ), atol=1e-12
        )
        for k, ns in enumerate(stamps):
            t = (ns - fx.T0) / 1e9
            p, q = fx.base_pose(t)
            np.testing.assert_allclose(sp.positions[k], p, atol=1e-9)
            # The yaw grows linearly, so slerp between samples is exact.
            np.testing.assert_allclose(
                quaternion_to_matrix(sp.quaternions[k]), quaternion_to_matrix(q), atol=1e-9
            )
        # The same poses from the odometry topic.
        so = bag.sensor_poses("lidar", stamps, pose_topic="/odom")
        assert so.body_frame == "base" and so.world_frame == "world" and so.source == "/odom"
        np.testing.assert_allclose(so.positions, sp.positions, atol=1e-6)
        paths = bag.planner_paths()
        assert len(paths) == 1 and paths[0].frame_id == "world"
        np.testing.assert_allclose(paths[0].positions, [[x, 0, 1] for x in range(4)])
        np.testing.assert_allclose(stitch_paths(paths), paths[0].positions)


def test_tf_tree_lookup_static_and_moving(bags: dict[str, Path]) -> None:
    with open_bag(bags["ros1"]) as bag:
        tree = bag.tf_tree()
        assert tree.static_root("lidar") == "base"
        assert tree.root("lidar") == "world"
        ns = fx.T0 + 1_230_000_000
        T, valid = tree.lookup("world", "lidar", [ns])
        assert valid.all()
        p, q = fx.base_pose(1.23)
        want = make_transform(p if False else q, p) @ make_transform(fx.MOUNT_Q, fx.MOUNT_XYZ)
        np.testing.assert_allclose(T[0], want, atol=1e-9)
        # A point 1 m ahead of the lidar (its +x is the base's +y after the 90° mount).
        pw = transform_points(T[0], np.array([[1.0, 0.0, 0.0]]))[0]
        yaw = fx.YAW_RATE * 1.23 + math.pi / 2
        np.testing.assert_allclose(
            pw,
            p
            + np.asarray(quaternion_to_matrix(q)) @ fx.MOUNT_XYZ
            + [math.cos(yaw), math.sin(yaw), 0],
            atol=1e-9,
        )
        # The inverse direction, and a lookup far outside the samples is invalid.
        Ti, _ = tree.lookup("lidar", "world", [ns])
        np.testing.assert_allclose(Ti[0] @ T[0], np.eye(4), atol=1e-9)
        _, v = tree.lookup("world", "lidar", [fx.T0 + 10 * 10**9])
        assert not v[0]
        with pytest.raises(BagError, match="no chain"):
            tree.lookup("world", "camera", [ns])


def test_override_topics_and_candidates(bags: dict[str, Path]) -> None:
    with open_bag(bags["ros1-mcap"]) as bag:
        assert bag.cloud_topic("/points") == "/points"
        with pytest.raises(BagError, match=r"no topic '/nope'.*PointCloud2 topics.*/points"):
            bag.cloud_topic("/nope")
        with pytest.raises(
            BagError,
            match=r"/tf is tf2_msgs/msg/TFMessage, not sensor_msgs/msg/PointCloud2.*/points",
        ):
            bag.cloud_topic("/tf")
        with pytest.raises(
            BagError, match=r"/points is sensor_msgs/msg/PointCloud2, not Odometry.*/odom"
        ):
            bag.sensor_poses("lidar", [fx.T0], pose_topic="/points")
        assert bag.path_topic() == "/plan"
        with pytest.raises(BagError, match="path topics"):
            bag.path_topic("/odom")


def test_sensor_frame_is_body_without_tf(tmp_path: Path) -> None:
    """Odometry only: the body frame is the sensor frame and the poses interpolate."""
    msgs = [m for m in fx.flight_messages(False) if m[0] not in ("/tf", "/tf_static")]
    from rmfcli.bags._rosbags import write_ros1_bag

    write_ros1_bag(tmp_path / "o.bag", iter(msgs))
    with open_bag(tmp_path / "o.bag") as bag:
        sp = bag.sensor_poses("lidar", [fx.T0 + 250_000_000])
        assert sp.body_frame == "lidar" and sp.source == "/odom"
        np.testing.assert_allclose(sp.T_body_sensor, np.eye(4))
        np.testing.assert_allclose(sp.positions[0], fx.base_pose(0.25)[0], atol=1e-9)


def test_odometry_on_a_static_chain_with_no_stamps(tmp_path: Path) -> None:
    """Static tf only (foot → base → lidar) and odometry of ``base``: the mounting comes from
    the static chain even when no stamp is asked for (``inspect`` asks with none)."""
    from dataclasses import replace

    from click.testing import CliRunner

    from rmfcli.bags._rosbags import write_ros1_bag
    from rmfcli.cli import cli

    msgs = [m for m in fx.flight_messages(False) if m[0] != "/tf"]
    topic, msgtype, ns, mount = next(m for m in msgs if m[0] == "/tf_static")
    ts = mount.transforms[0]
    foot = replace(ts, header=replace(ts.header, frame_id="foot"), child_frame_id="base")
    msgs.append((topic, msgtype, ns + 1, replace(mount, transforms=[foot])))
    msgs.sort(key=lambda m: m[2])
    write_ros1_bag(tmp_path / "s.bag", iter(msgs), latched=("/tf_static",))
    with open_bag(tmp_path / "s.bag") as bag:
        none = bag.sensor_poses("lidar", [])
        assert none.body_frame == "base" and len(none.positions) == 0
        sp = bag.sensor_poses("lidar", [fx.T0 + 250_000_000])
        assert sp.body_frame == "base" and sp.source == "/odom"
        np.testing.assert_allclose(sp.T_body_sensor[:3, 3], fx.MOUNT_XYZ, atol=1e-9)
    res = CliRunner().invoke(cli, ["inspect", str(tmp_path / "s.bag")])
    assert res.exit_code == 0, res.output
