"""Data that is not what it claims (issue 23 item 5): a poses file whose rotations are no
rotations, Ouster metadata whose geometry no sensor has, and scans with no valid point — each
refused in one line, or warned about and counted by inspect, filter and features as replay
counts them."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import struct
from pathlib import Path
from typing import Any

import bag_fixtures as fx
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import REAL_DATA

from rmfcli.cli import cli
from rmfcli.errors import BagError
from rmfcli.sources.ouster import check_sensor_geometry
from rmfcli.sources.poses_file import ROTATION_TOL, read_kitti_poses


def _one_line_error(args: list[str], expected: str) -> str:
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0] and "Traceback" not in res.output, res.stderr
    return lines[0]


# -- poses files --------------------------------------------------------------------------------


def _kitti(R: np.ndarray, t: tuple[float, float, float] = (1.0, 2.0, 3.0)) -> str:
    M = np.hstack([np.asarray(R, dtype=np.float64), np.asarray(t)[:, None]])
    return " ".join(f"{v:.9g}" for v in M.ravel())


def _yaw(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize(
    ("R", "expected"),
    [
        (np.zeros((3, 3)), "not orthonormal"),  # was read as a 180° roll
        (2 * np.eye(3), "not orthonormal"),
        (np.diag([1.0, 1.0, -1.0]), "determinant -1"),  # a mirror
        (_yaw(30) + 0.01, "not orthonormal"),
        (np.ones((3, 3)), "not orthonormal"),
    ],
    ids=["zeros", "scale", "reflection", "off-by-0.01", "ones"],
)
def test_a_pose_that_is_no_rotation_is_refused_with_its_line(
    tmp_path: Path, R: np.ndarray, expected: str
) -> None:
    path = tmp_path / "poses.txt"
    path.write_text(f"# KITTI\n{_kitti(np.eye(3))}\n{_kitti(R)}\n")
    with pytest.raises(BagError, match=f"poses.txt:3: .*{expected}"):
        read_kitti_poses(path)


def test_rotations_as_files_print_them_are_read(tmp_path: Path) -> None:
    # Rounded to 6 significant digits (KITTI's ground truth has 9, some tools write 6).
    lines = [" ".join(f"{v:.6g}" for v in np.hstack([_yaw(d), [[0], [0], [0]]]).ravel())
             for d in (0, 33.3, 179.9, -91)]  # fmt: skip
    path = tmp_path / "poses.txt"
    path.write_text("\n".join(lines) + "\n")
    T = read_kitti_poses(path, expected=4)
    assert np.allclose(T[1, :3, :3], _yaw(33.3), atol=1e-5)
    assert ROTATION_TOL >= 1e-5  # what 6 digits leave passes; 0.01 off (above) does not


def test_a_frames_folder_with_a_zero_rotation_is_one_line_before_any_work(tmp_path: Path) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(2):
        np.ones((4, 4), "<f4").tofile(folder / f"{i:06d}.bin")
    (folder / "poses.txt").write_text(f"{_kitti(np.eye(3))}\n{_kitti(np.zeros((3, 3)))}\n")
    out = tmp_path / "f.csv"
    _one_line_error(["features", str(folder), "--no-filter", "-o", str(out)], "poses.txt:2")
    assert not out.exists()


# -- Ouster metadata ------------------------------------------------------------------------------

OS1_L2S = [[-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 1, 36.18], [0, 0, 0, 1]]


def _geometry(**change: Any) -> dict[str, Any]:
    good: dict[str, Any] = {
        "altitudes": np.linspace(21, -21, 16),
        "azimuths": np.full(16, -1.24),
        "beam_origin_mm": 15.806,
        "lidar_to_sensor": OS1_L2S,
        "beams": 16,
        "where": "m.json",
    }
    return {**good, **change}


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        ({"lidar_to_sensor": np.zeros((4, 4))}, "last row must be 0 0 0 1"),
        ({"lidar_to_sensor": [[0, 0, 0, 0]] * 3 + [[0, 0, 0, 1]]}, "not orthonormal"),
        ({"lidar_to_sensor": np.full((4, 4), 1e308)}, "last row"),
        ({"lidar_to_sensor": np.diag([1, 1, 1e308, 1])}, "not orthonormal"),
        ({"lidar_to_sensor": [[1, 0, 0, 1e308], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
         "puts the lidar 1e+308 mm"),
        ({"lidar_to_sensor": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, float("nan")], [0, 0, 0, 1]]},
         "not finite"),
        ({"lidar_to_sensor": np.eye(3)}, "must be 4 × 4 numbers"),
        ({"altitudes": np.full(16, 500.0)}, "beam_altitude_angles must lie within ±90°, got 500°"),
        ({"altitudes": np.linspace(21, -21, 15)}, "must be 16 numbers, got 15"),
        ({"azimuths": np.full(16, -200.0)}, "beam_azimuth_angles must lie within ±180°"),
        ({"beam_origin_mm": -1.0}, "lidar_origin_to_beam_origin_mm must be in [0, 100] mm"),
        ({"beam_origin_mm": "x"}, "is not numbers"),
    ],
)  # fmt: skip
def test_sensor_geometry_no_ouster_has_is_refused(change: dict[str, Any], expected: str) -> None:
    with pytest.raises(BagError, match=r"^m\.json: ") as err:
        check_sensor_geometry(**_geometry(**change))
    assert expected in str(err.value) and "\n" not in str(err.value)


def test_real_ouster_geometry_passes() -> None:
    check_sensor_geometry(**_geometry())


OUSTER = REAL_DATA / "ouster_os1_128"
PCAP = "OS-1-128_v2.3.0_1024x10_lb_n3.pcap"
META = "OS-1-128_v2.3.0_1024x10.json"


@pytest.mark.parametrize(
    ("key", "value", "expected"),
    [
        ("lidar_to_sensor_transform", [0] * 16, "lidar_to_sensor_transform"),
        ("lidar_to_sensor_transform", [1e308] * 16, "lidar_to_sensor_transform"),
        ("beam_altitude_angles", [500] * 128, "beam_altitude_angles must lie within ±90°"),
    ],
)
def test_ouster_metadata_of_no_sensor_is_one_line(
    tmp_path: Path, key: str, value: list[float], expected: str
) -> None:
    # The SDK takes all three (every point at the origin, infinite, or nowhere): exit 0, a
    # wrong stream, before.
    if not OUSTER.is_dir():
        pytest.skip(f"real recordings not found at {REAL_DATA}")
    meta = json.loads((OUSTER / META).read_text())
    meta[key] = value
    bad = tmp_path / "m.json"
    bad.write_text(json.dumps(meta))
    for command in (["inspect"], ["features", "-o", str(tmp_path / "f.csv")]):
        line = _one_line_error(
            [*command[:1], str(OUSTER / PCAP), "--meta", str(bad), *command[1:]], expected
        )
        assert str(bad) in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]


def _udp_pcap(path: Path, datagrams: list[tuple[int, int]], ethertype: int = 0x0800) -> Path:
    """A pcap of one Ethernet frame per (destination port, payload bytes): IPv4 UDP, or
    frames of another ``ethertype`` (0x0806, ARP) that carry no IP at all."""
    out = [bytes.fromhex("d4c3b2a1020004000000000000000000ffff000001000000")]
    for port, size in datagrams:
        udp = struct.pack(">HHHH", 40000, port, 8 + size, 0) + bytes(size)
        ip = struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0x4000, 64, 17, 0,
                         bytes([10, 5, 5, 1]), bytes([10, 5, 5, 2]))  # fmt: skip
        frame = bytes(12) + struct.pack(">H", ethertype) + ip + udp
        out.append(struct.pack("<IIII", 0, 0, len(frame), len(frame)) + frame)
    path.write_bytes(b"".join(out))
    return path


@pytest.mark.parametrize(
    ("datagrams", "ethertype", "expected"),
    [
        ([], 0x0800, "no LiDAR packets in {cap}: the capture holds no packet"),
        ([(7503, 48)] * 5, 0x0800, "none of its 5 UDP datagrams goes to the lidar port 7502 of "
         "m.json: they go to port 7503 (IMU, 48 bytes)"),
        ([(53, 100), (7503, 48)], 0x0800, "no LiDAR packets in {cap}: none of its 2 UDP"),
        ([(7502, 8448)] * 3, 0x0806, "none of its 3 packets is an IPv4 UDP datagram"),
        # Datagrams to the lidar port of another size: the metadata's fault, as before.
        ([(7502, 3000)] * 3, 0x0800, "m.json: metadata of another sensor or packet profile"),
    ],
)  # fmt: skip
def test_a_capture_with_no_lidar_packet_says_so(
    tmp_path: Path, datagrams: list[tuple[int, int]], ethertype: int, expected: str
) -> None:
    # Before, each was blamed on the metadata ("metadata of another sensor ... the capture's
    # are none").
    if not OUSTER.is_dir():
        pytest.skip(f"real recordings not found at {REAL_DATA}")
    shutil.copy(OUSTER / META, tmp_path / "m.json")
    cap = _udp_pcap(tmp_path / "cap.pcap", datagrams, ethertype)
    for command in (["inspect"], ["features", "-o", str(tmp_path / "f.csv")]):
        line = _one_line_error(
            [*command[:1], str(cap), "--meta", str(tmp_path / "m.json"), *command[1:]],
            expected.format(cap=cap),
        )
        assert ("metadata of another" in line) == ("metadata" in expected), line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap.pcap", "m.json"]


# -- scans with no valid point ------------------------------------------------------------------


def _blind_bag(path: Path) -> Path:
    """A bag of 4 clouds: points, none, only NaN, (0, 0, 0) and infinities only."""
    rng = np.random.default_rng(0)
    bad = np.array([[0, 0, 0], [np.inf, 1, 1], [1, -np.inf, 2]], np.float32)
    return fx.write_clouds_ros1(
        path, [rng.uniform(-5, 5, (200, 3)), np.zeros((0, 3)), np.full((7, 3), np.nan), bad]
    )


def _blind_frames(folder: Path) -> Path:
    """Frames: points, a 0-byte file, only NaN records."""
    folder.mkdir()
    np.random.default_rng(0).uniform(-5, 5, (100, 4)).astype("<f4").tofile(folder / "000.bin")
    (folder / "001.bin").write_bytes(b"")
    np.full((10, 4), np.nan, "<f4").tofile(folder / "002.bin")
    return folder


@pytest.mark.parametrize(
    ("make", "counts"),
    [(_blind_bag, "3 of 4 scans hold no valid point (1 empty, 2 with only NaN"),
     (_blind_frames, "2 of 3 scans hold no valid point (1 empty, 1 with only NaN")],
    ids=["bag", "frames"],
)  # fmt: skip
def test_filter_and_features_warn_of_and_count_scans_with_no_valid_point(
    tmp_path: Path, make: Any, counts: str
) -> None:
    src = make(tmp_path / ("in.bag" if make is _blind_bag else "frames"))
    for args, consequence in (
        (["filter", "-o", str(tmp_path / "f.npz"), "--json", str(tmp_path / "f.json")],
         "nothing to filter in them"),
        (["features", "-o", str(tmp_path / "x.csv")], "their rows see nothing"),
    ):  # fmt: skip
        res = CliRunner().invoke(cli, [args[0], str(src), *args[1:]])
        assert res.exit_code == 0, res.output
        warnings = [line for line in res.stderr.splitlines() if line.startswith("rmfcli: warning")]
        assert len(warnings) == 1 and counts in warnings[0] and consequence in warnings[0], (
            res.stderr
        )
    blind = int(counts.split()[0])
    assert json.loads((tmp_path / "f.json").read_text())["empty_scans"] == blind
    assert json.loads((tmp_path / "x.csv.json").read_text())["empty_scans"] == blind


def test_a_stream_with_no_valid_point_at_all_says_so(tmp_path: Path) -> None:
    bag = fx.write_clouds_ros1(tmp_path / "in.bag", [np.zeros((0, 3))] * 2)
    res = CliRunner().invoke(cli, ["features", str(bag), "-o", str(tmp_path / "x.npz")])
    assert res.exit_code == 0, res.output
    assert "none of the 2 scans holds a valid point (2 empty, 0 with" in res.stderr
    assert "the feature stream sees nothing" in res.stderr


def test_inspect_warns_of_a_blind_first_scan_empty_files_and_an_undecodable_cloud(
    tmp_path: Path,
) -> None:
    frames = _blind_frames(tmp_path / "frames")
    (frames / "000.bin").rename(frames / "003.bin")  # the first frame is now the empty one
    res = CliRunner().invoke(cli, ["inspect", str(frames), "--json"])
    assert res.exit_code == 0, res.output
    assert "first scan holds no valid point" in res.stderr
    assert "1 of 3 frame files are empty (0 bytes)" in res.stderr
    assert len(json.loads(res.stdout)["warnings"]) == 2

    orig = fx.encode

    def count_0_x(points: Any, *args: Any, **kwargs: Any) -> Any:
        layout, data = orig(points, *args, **kwargs)
        fields = (dataclasses.replace(layout.fields[0], count=0), *layout.fields[1:])
        return layout._replace(fields=fields), data

    fx.encode = count_0_x
    try:
        bag = fx.write_clouds_ros1(tmp_path / "c0.bag", [np.ones((5, 3))] * 2)
    finally:
        fx.encode = orig
    res = CliRunner().invoke(cli, ["inspect", str(bag)])
    assert res.exit_code == 0, res.output
    assert "its first cloud cannot be decoded" in res.stderr and "count 0" in res.stderr
    # The commands that use every cloud refuse it: x, y or z with no number is no cloud.
    _one_line_error(["features", str(bag), "-o", str(tmp_path / "x.csv")], "has count 0")
    assert not (tmp_path / "x.csv").exists()
