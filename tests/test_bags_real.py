"""The real recordings in ../shared/data/real (skipped where that folder is absent)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rmfcli.bags import open_bag
from rmfcli.bags.pipelines import inspect_bag

VLP_COUNTS = [14885, 14845, 14868, 14816]


def _clouds(path: Path) -> list:
    with open_bag(path) as bag:
        return list(bag.clouds())


def test_vlp16_ros1_and_ros2_give_identical_arrays(real_data: Path) -> None:
    d = real_data / "nebula_vlp16"
    r1 = _clouds(d / "vlp16_indoor_points_ros1.bag")
    r2 = _clouds(d / "vlp16_indoor_points_ros2")
    db3 = _clouds(d / "vlp16_indoor_points_ros2" / "vlp16_indoor_points_ros2.db3")
    assert [len(c.points) for c in r1] == VLP_COUNTS
    for a, b, c in zip(r1, r2, db3, strict=True):
        assert a.stamp_ns == b.stamp_ns == c.stamp_ns
        assert a.frame_id == b.frame_id == "velodyne"
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.points, c.points)
        assert sorted(a.fields) == ["intensity", "return_type", "ring", "time"]
        for f in a.fields:
            np.testing.assert_array_equal(a.fields[f], b.fields[f])
        assert a.fields["ring"].dtype == np.uint16 and a.fields["ring"].max() == 15


def test_vlp16_revolution_4_matches_the_source_pcd(real_data: Path) -> None:
    import open3d as o3d
    from scipy.spatial import cKDTree

    d = real_data / "nebula_vlp16"
    cloud = _clouds(d / "vlp16_indoor_points_ros1.bag")[3]
    pcd = np.asarray(
        o3d.io.read_point_cloud(d / "ground_truth_decoded_1673400472138016708.pcd").points
    )
    assert len(pcd) == 14831
    dist, _ = cKDTree(pcd).query(cloud.points.astype(np.float64))
    assert np.median(dist) <= 1e-3


def test_os1_mcap_and_bag_copy_give_identical_clouds_without_no_returns(real_data: Path) -> None:
    d = real_data / "pointcloudset_os1"
    a = _clouds(d / "os1_64_test_ros1profile.mcap")
    b = _clouds(d / "os1_64_points_imu_lz4.bag")
    assert len(a) == len(b) == 2
    for ca, cb in zip(a, b, strict=True):
        assert ca.stamp_ns == cb.stamp_ns and ca.frame_id == cb.frame_id == "os1_lidar"
        assert (ca.layout.height, ca.layout.width, ca.layout.point_step) == (64, 2048, 48)
        np.testing.assert_array_equal(ca.points, cb.points)
        for f in ("intensity", "t", "reflectivity", "ring", "noise", "range"):
            np.testing.assert_array_equal(ca.fields[f], cb.fields[f])
        # ≈ 45.7k of the 131k records are returns; no (0, 0, 0) survives.
        assert 45_000 < len(ca.points) < 46_500
        assert ca.points.any(axis=1).all() and np.isfinite(ca.points).all()
        assert (ca.fields["range"] > 0).all()


def test_os1_mcap_decodes_like_mcap_ros1_support(real_data: Path) -> None:
    """An independent ROS 1 decoder (mcap-ros1-support) sees the same bytes and sizes."""
    from mcap.reader import make_reader
    from mcap_ros1.decoder import DecoderFactory

    path = real_data / "pointcloudset_os1" / "os1_64_test_ros1profile.mcap"
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        theirs = [m[3] for m in reader.iter_decoded_messages(topics=["/os1_cloud_node/points"])]
    ours = _clouds(path)
    for msg, c in zip(theirs, ours, strict=True):
        assert msg.width * msg.height == 131072
        raw = np.frombuffer(msg.data, dtype=np.float32).reshape(-1, 12)[:, :3]
        valid = raw.any(axis=1)
        np.testing.assert_array_equal(raw[valid], c.points)


def test_inspect_reports_the_real_recordings(real_data: Path) -> None:
    with open_bag(real_data / "pointcloudset_os1" / "os1_64_test_ros1profile.mcap") as bag:
        info = inspect_bag(bag)
    assert info["format"] == "ros1-mcap" and not info["synthetic"]
    topics = {t["name"]: (t["type"], t["count"]) for t in info["topics"]}
    assert topics["/os1_cloud_node/points"] == ("sensor_msgs/msg/PointCloud2", 2)
    assert topics["/os1_cloud_node/imu"] == ("sensor_msgs/msg/Imu", 17)
    assert topics["/rosout"] == ("rosgraph_msgs/msg/Log", 12)  # two connections, one topic
    (cloud,) = info["clouds"]
    assert (cloud["height"], cloud["width"], cloud["point_step"]) == (64, 2048, 48)
    assert 45_000 < cloud["first_valid_points"] < 46_500
    assert [f["name"] for f in cloud["fields"]][:4] == ["x", "y", "z", "intensity"]
    assert info["poses"]["found"] is False and info["poses"]["body_frame"] == "os1_sensor"
    assert info["path"]["found"] is False
    with open_bag(real_data / "nebula_vlp16" / "vlp16_indoor_points_ros2") as bag:
        info = inspect_bag(bag)
    assert info["format"] == "ros2-sqlite3"
    assert info["topics"] == [
        {"name": "/velodyne_points", "type": "sensor_msgs/msg/PointCloud2", "count": 4}
    ]
    assert info["clouds"][0]["first_valid_points"] == VLP_COUNTS[0]
    assert abs(info["duration_s"] - 0.300143) < 1e-6
