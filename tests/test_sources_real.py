"""Recordings that are no PointCloud2 bag, against independent references in ../shared/data/real
(skipped where that folder is absent): raw VLP-16 packets against nebula's decoded cloud, an
Ouster pcap against our own decoding of its packets, KISS-ICP against the poses that come with
the data."""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial import cKDTree

from rmfcli.cli import cli
from rmfcli.sources import open_source
from rmfcli.sources.ouster import scan_pcap
from rmfcli.sources.poses_file import read_kitti_poses

OUSTER = "ouster_os1_128"
PCAP = "OS-1-128_v2.3.0_1024x10_lb_n3.pcap"
META = "OS-1-128_v2.3.0_1024x10.json"
POSES = "OS-1-128_v2.3.0_1024x10_lb_n3_poses_kitti.txt"


def _pose_error(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """(metres, degrees) between two 4 × 4 poses."""
    cos = (np.trace(A[:3, :3].T @ B[:3, :3]) - 1) / 2
    return float(np.linalg.norm(A[:3, 3] - B[:3, 3])), float(np.degrees(np.arccos(min(1, cos))))


def _run(*args: str) -> tuple[int, str]:
    res = CliRunner().invoke(cli, list(args))
    return res.exit_code, res.output


# -- raw Velodyne packets ------------------------------------------------------------------


def test_vlp16_packets_match_nebulas_decoded_cloud(real_data: Path) -> None:
    import open3d as o3d

    d = real_data / "nebula_vlp16"
    with open_source(d / "raw_packets_ros2") as src:
        assert src.cloud_topic() == "/velodyne_packets" and src.is_packet_topic("/velodyne_packets")
        clouds = list(src.clouds())
    assert len(clouds) == 4 and all(c.frame_id == "velodyne" for c in clouds)
    truth = np.asarray(
        o3d.io.read_point_cloud(d / "ground_truth_decoded_1673400472138016708.pcd").points
    )
    dist, _ = cKDTree(clouds[3].points.astype(np.float64)).query(truth)
    assert np.mean(dist <= 0.01) >= 0.95
    assert np.mean(dist <= 0.05) >= 0.995
    # Dual return: both returns kept, flagged; 16 rings.
    c = clouds[3]
    assert sorted(c.fields) == ["intensity", "return_type", "ring", "time"]
    assert len(np.unique(c.fields["return_type"])) >= 2 and c.fields["ring"].max() == 15


def test_inspect_names_the_packet_model(real_data: Path) -> None:
    code, out = _run("inspect", str(real_data / "nebula_vlp16" / "raw_packets_ros2"), "--json")
    assert code == 0, out
    cloud = json.loads(out)["clouds"][0]
    assert cloud["model"] == "VLP-16 / Puck LITE" and cloud["return_mode"] == "dual"
    assert cloud["first_valid_points"] == 14885


# -- Ouster pcap -----------------------------------------------------------------------------


def _independent_ouster_frames(pcap: Path, meta: dict) -> dict[int, np.ndarray]:
    """Each frame's points decoded from the packets by the sensor manual's formula, not by
    ouster-sdk: RNG15_RFL8_NIR8 packets (32-byte header, 16 columns of a 12-byte header and
    128 four-byte pixels, range = low 15 bits × 8 mm), then lidar → sensor."""
    alt = np.radians(meta["beam_altitude_angles"])
    az = -np.radians(meta["beam_azimuth_angles"])
    n = meta["lidar_origin_to_beam_origin_mm"]
    W = meta["data_format"]["columns_per_frame"]
    L2S = np.asarray(meta["lidar_to_sensor_transform"], dtype=np.float64).reshape(4, 4)
    frames: dict[int, list[np.ndarray]] = {}
    for _, p in scan_pcap(pcap).udp:
        if len(p) != 8448:
            continue
        fid = struct.unpack_from("<H", p, 2)[0]
        for c in range(16):
            off = 32 + c * 524
            _, mid, status = struct.unpack_from("<QHH", p, off)
            r = (np.frombuffer(p, "<u4", 128, off + 12) & 0x7FFF).astype(np.float64) * 8.0
            if not status & 1:
                continue
            enc = 2 * np.pi * (1 - mid / W)
            ok = r > 0
            x = (r - n) * np.cos(enc + az) * np.cos(alt) + n * np.cos(enc)
            y = (r - n) * np.sin(enc + az) * np.cos(alt) + n * np.sin(enc)
            z = (r - n) * np.sin(alt)
            pts = np.stack([x, y, z, np.ones_like(x)], axis=1)[ok] @ L2S.T
            frames.setdefault(fid, []).append(pts[:, :3] / 1000.0)
    return {k: np.concatenate(v) for k, v in frames.items()}


def test_ouster_pcap_frames_are_the_capture_in_the_sensor_frame(real_data: Path) -> None:
    d = real_data / OUSTER
    meta = json.loads((d / META).read_text())
    truth = _independent_ouster_frames(d / PCAP, meta)
    with open_source(d / PCAP) as src:  # the metadata is found beside it
        clouds = list(src.clouds())
    assert len(clouds) == 3 == len(truth)
    for cloud, fid in zip(clouds, sorted(truth), strict=True):
        ref = truth[fid]
        assert cloud.frame_id == "os_sensor" and len(cloud.points) == len(ref) > 100_000
        dist, _ = cKDTree(ref).query(cloud.points.astype(np.float64))
        assert dist.max() < 2e-3  # every point where the capture's range puts it
        np.testing.assert_allclose(
            np.sort(cloud.fields["range"]), np.sort(np.linalg.norm(ref, axis=1)), atol=0.1
        )
    stamps = [c.stamp_ns for c in clouds]
    assert np.allclose(np.diff(stamps), 1e8, rtol=0.01)  # 10 Hz, per-scan stamps


def test_inspect_reports_ouster_sensor_mode_and_frames(real_data: Path) -> None:
    code, out = _run("inspect", str(real_data / OUSTER / PCAP), "--json")
    assert code == 0, out
    sensor = json.loads(out)["sensor"]
    assert (sensor["sensor"], sensor["mode"], sensor["frames"]) == ("OS-1-128", "1024x10", 3)
    assert sensor["complete_frames"] == 3
    code, out = _run("inspect", str(real_data / OUSTER / PCAP))
    assert code == 0 and "OS-1-128" in out and "1024x10" in out and "3 frames" in out


@pytest.mark.slow
def test_kiss_icp_on_the_ouster_frames_meets_the_poses_file(
    real_data: Path, tmp_path: Path
) -> None:
    d = real_data / OUSTER
    out = tmp_path / "est.txt"
    code, text = _run(
        *("inspect", str(d / PCAP), "--poses", "lidar-odometry", "--write-poses", str(out))
    )
    assert code == 0, text
    est, ref = read_kitti_poses(out, expected=3), read_kitti_poses(d / POSES, expected=3)
    for A, B in zip(est, ref, strict=True):
        metres, degrees = _pose_error(A, B)
        assert metres <= 0.05 and degrees <= 1.0


def test_kiss_icp_on_the_pcd_pair_meets_the_given_transform(
    real_data: Path, tmp_path: Path
) -> None:
    pair = tmp_path / "pair"
    pair.mkdir()
    for p in (real_data / "fast_gicp_pair").glob("*.pcd"):
        pair.joinpath(p.name).symlink_to(p)
    out = tmp_path / "pair.tum"
    code, text = _run("inspect", str(pair), "--poses", "auto", "--write-poses", str(out))
    assert code == 0, text
    assert "lidar odometry (KISS-ICP" in text
    rows = np.loadtxt(out)
    from rmfcli.geometry import make_transform

    second = make_transform(rows[1, 4:8], rows[1, 1:4])
    relative = np.loadtxt(real_data / "fast_gicp_pair" / "relative.txt")
    # Which scan the transform maps onto which is not documented: one direction must fit.
    best = min(_pose_error(second, relative), _pose_error(second, np.linalg.inv(relative)))
    assert best[0] <= 0.05 and best[1] <= 1.0


# -- bad input -------------------------------------------------------------------------------


def _bad(args: list[str], message: str) -> None:
    code, out = _run(*args)
    assert code == 2, out
    lines = out.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in out, out


def test_ouster_bad_input_is_one_line(real_data: Path, tmp_path: Path) -> None:
    d = real_data / OUSTER
    lone = tmp_path / "lone"
    lone.mkdir()
    (lone / PCAP).symlink_to(d / PCAP)
    _bad(["inspect", str(lone / PCAP)], "needs its sensor metadata JSON")
    meta = json.loads((d / META).read_text())
    meta["lidar_mode"] = "2048x10"
    meta["data_format"].update(columns_per_frame=2048, column_window=[0, 2047])
    other = tmp_path / "2048.json"
    other.write_text(json.dumps(meta))
    _bad(["inspect", str(d / PCAP), "--meta", str(other)], "metadata of another lidar mode")
    cut = tmp_path / "cut"
    cut.mkdir()
    data = (d / PCAP).read_bytes()
    (cut / "cut.pcap").write_bytes(data[: len(data) // 2])
    shutil.copy(d / META, cut / "cut.json")
    _bad(["inspect", str(cut / "cut.pcap")], "truncated capture")
    _bad(["features", str(cut / "cut.pcap"), "-o", str(tmp_path / "f.csv")], "truncated")
