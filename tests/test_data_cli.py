"""``rmfcli inspect``, ``filter`` and ``features`` through click's CliRunner."""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import bag_fixtures as fx
import numpy as np
import pytest
from click.testing import CliRunner

from rmfcli.bags import open_bag
from rmfcli.cli import cli
from rmfcli.filtering import SorParams, statistical_outlier_removal


def run(*args: str) -> tuple[int, str, str]:
    res = CliRunner().invoke(cli, list(args), catch_exceptions=False)
    return res.exit_code, res.stdout, res.stderr


def brute_force_features(
    points: np.ndarray,
    sectors: int = 8,
    stacks: int = 3,
    el_min: float = -22.5,
    el_max: float = 22.5,
    max_range: float = 20.0,
) -> list[float]:
    """SPEC §3 point by point: sector by atan2 from +x counter-clockwise, stack 0 the highest."""
    out = [max_range] * (sectors * stacks)
    width = (el_max - el_min) / stacks
    for x, y, z in points.tolist():
        r = math.sqrt(x * x + y * y + z * z)
        el = math.degrees(math.atan2(z, math.hypot(x, y)))
        if r == 0 or el < el_min or el > el_max:
            continue
        phi = math.atan2(y, x) % (2 * math.pi)
        sector = min(int(phi / (2 * math.pi / sectors)), sectors - 1)
        stack = min(int((el_max - el) / width), stacks - 1)
        b = sector * stacks + stack
        out[b] = min(out[b], r, max_range)
    return out


def test_inspect_json_on_a_fixture(tmp_path: Path) -> None:
    bag = fx.write_ros1(tmp_path / "f.bag", "lz4")
    code, out, _ = run("inspect", str(bag), "--json")
    assert code == 0
    info = json.loads(out)
    assert info["format"] == "ros1-bag"
    assert {"name": "/points", "type": "sensor_msgs/msg/PointCloud2", "count": 3} in info["topics"]
    assert info["poses"]["found"] and info["poses"]["body_frame"] == "base"
    assert info["path"]["topics"][0]["name"] == "/plan"
    code, out, _ = run("inspect", str(bag))
    assert code == 0 and "/points" in out and "ros1-bag" in out


@pytest.mark.parametrize("fmt", ["ros1-lz4", "ros2-sqlite3", "ros2-db3", "ros1-mcap", "ros2-mcap"])
def test_filter_writes_the_same_format_with_other_topics_unchanged(
    tmp_path: Path, fmt: str
) -> None:
    src = fx.write_all(tmp_path)[fmt]
    suffix = "" if src.is_dir() else src.suffix
    out = tmp_path / f"out{suffix}"
    code, stdout, _ = run(
        "filter",
        str(src),
        "--sor-k",
        "5",
        "--sor-n",
        "0.5",
        "-o",
        str(out),
        "--json",
        str(tmp_path / "s.json"),
    )
    assert code == 0, stdout
    summary = json.loads((tmp_path / "s.json").read_text())
    with open_bag(src) as a, open_bag(out) as b:
        assert b.format == a.format
        assert {t.name: t.count for t in a.topics.values()} == {
            t.name: t.count for t in b.topics.values()
        }
        for ra, rb in zip(
            a.raw_messages(["/tf", "/odom", "/plan"]),
            b.raw_messages(["/tf", "/odom", "/plan"]),
            strict=True,
        ):
            assert (ra.topic, ra.log_ns, bytes(ra.data)) == (rb.topic, rb.log_ns, bytes(rb.data))
        ca, cb = list(a.clouds()), list(b.clouds())
        for i, (x, y) in enumerate(zip(ca, cb, strict=True)):
            keep = statistical_outlier_removal(x.points, SorParams(k=5, std_ratio=0.5)).keep
            np.testing.assert_array_equal(y.points, x.points[keep])
            np.testing.assert_array_equal(y.fields["ring"], x.fields["ring"][keep])
            assert y.stamp_ns == x.stamp_ns
            scan = summary["scans"][i]
            assert (scan["points_in"], scan["points_kept"]) == (len(x.points), int(keep.sum()))
    assert summary["points_in"] == sum(len(c.points) for c in ca)
    assert summary["points_kept"] == sum(len(c.points) for c in cb)
    assert f"{summary['points_kept']} kept" in stdout


def test_filter_to_npz_and_record(tmp_path: Path) -> None:
    src = fx.write_ros1(tmp_path / "f.bag")
    code, _, _ = run(
        "filter",
        str(src),
        "--sor-k",
        "5",
        "-o",
        str(tmp_path / "o.npz"),
        "--record",
        str(tmp_path / "o.rrd"),
    )
    assert code == 0
    z = np.load(tmp_path / "o.npz")
    assert len(z["stamp_ns"]) == 3 and z["offsets"][-1] == len(z["points"])
    assert len(z["points"]) + len(z["removed"]) == sum(
        len(fx.cloud_points(i)) - 2 for i in range(3)
    )
    assert (tmp_path / "o.rrd").stat().st_size > 1000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.bag", "o.npz", "o.rrd"]


def test_features_on_the_real_vlp16_bag_equal_brute_force(real_data: Path, tmp_path: Path) -> None:
    bag = real_data / "nebula_vlp16" / "vlp16_indoor_points_ros1.bag"
    code, out, _ = run("features", str(bag), "--no-filter", "-o", str(tmp_path / "f.csv"))
    assert code == 0 and "sensor frame 'velodyne'" in out
    meta = json.loads((tmp_path / "f.csv.json").read_text())
    assert meta["body_frame_note"].startswith("sensor frame 'velodyne'")
    rows = read_csv_rows(tmp_path / "f.csv")
    with open_bag(bag) as b:
        clouds = list(b.clouds())
    assert len(rows) == 4
    for row, c in zip(rows, clouds, strict=True):
        assert int(row["stamp_ns"]) == c.stamp_ns
        got = [float(row[f"d{i}"]) for i in range(24)]
        np.testing.assert_allclose(got, brute_force_features(c.points), rtol=1e-5)
        assert row["x"] == ""  # the bag has no poses
    # With SOR and other parameters, to .npz.
    code, _, _ = run(
        "features",
        str(bag),
        "--sectors",
        "6",
        "--stacks",
        "2",
        "--elevation",
        "-15",
        "15",
        "--max-range",
        "8",
        "-o",
        str(tmp_path / "f.npz"),
    )
    assert code == 0
    z = np.load(tmp_path / "f.npz")
    assert z["features"].shape == (4, 12)
    pts = clouds[0].points[statistical_outlier_removal(clouds[0].points, SorParams()).keep]
    np.testing.assert_allclose(
        z["features"][0], brute_force_features(pts, 6, 2, -15, 15, 8), rtol=1e-5
    )


def read_csv_rows(path: Path) -> list[dict[str, str]]:
    """The rows of a CSV as a spreadsheet or pandas sees them: the first line is the header."""
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_features_csv_is_a_plain_csv_with_a_json_sidecar(tmp_path: Path) -> None:
    bag = fx.write_ros1(tmp_path / "f.bag")
    code, out, _ = run("features", str(bag), "--no-filter", "-o", str(tmp_path / "f.csv"))
    assert code == 0 and "f.csv.json" in out
    columns = ["stamp_ns", *[f"d{i}" for i in range(24)], "x", "y", "z", "qx", "qy", "qz", "qw"]
    text = (tmp_path / "f.csv").read_text()
    assert text.splitlines()[0] == ",".join(columns) and "#" not in text
    try:
        import pandas as pd
    except ImportError:
        rows = read_csv_rows(tmp_path / "f.csv")
        assert list(rows[0]) == columns and len(rows) == 3
        stamps = [int(r["stamp_ns"]) for r in rows]
    else:
        frame = pd.read_csv(tmp_path / "f.csv")
        assert list(frame.columns) == columns and len(frame) == 3
        stamps = frame["stamp_ns"].tolist()
    assert stamps == [fx.T0 + 250_000_000 + i * 10**9 for i in range(3)]  # header stamps
    meta = json.loads((tmp_path / "f.csv.json").read_text())
    assert meta["columns"] == columns and meta["scans"] == 3 and meta["poses_found"] == 3
    assert (meta["body_frame"], meta["world_frame"]) == ("base", "world")
    assert meta["features"]["sectors"] == 8 and meta["sor"] is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.bag", "f.csv", "f.csv.json"]


def test_features_use_the_base_frame_and_poses_from_tf(tmp_path: Path) -> None:
    bag = fx.write_ros1(tmp_path / "f.bag")
    code, out, _ = run("features", str(bag), "--no-filter", "-o", str(tmp_path / "f.npz"))
    assert code == 0 and "robot base frame 'base'" in out
    z = np.load(tmp_path / "f.npz")
    assert str(z["body_frame"]) == "base" and z["pose_valid"].all()
    np.testing.assert_allclose(z["position"][0], fx.base_pose(0.25)[0], atol=1e-9)
    from rmfcli.geometry import make_transform, transform_points

    body = transform_points(make_transform(fx.MOUNT_Q, fx.MOUNT_XYZ), fx.cloud_points(0)[2:])
    np.testing.assert_allclose(z["features"][0], brute_force_features(body), rtol=1e-5)


def _bad_inputs(tmp: Path) -> dict[str, tuple[list[str], str]]:
    good = fx.write_ros1(tmp / "good.bag")
    (tmp / "empty.bag").write_bytes(b"")
    (tmp / "notabag.bag").write_text("hello, I am a text file\n")
    data = good.read_bytes()
    (tmp / "truncated.bag").write_bytes(data[: len(data) // 2])
    (tmp / "truncated.mcap").write_bytes(fx.write_mcap(tmp / "m.mcap", "ros1").read_bytes()[:3000])
    # A PointCloud2 without x/y/z.
    from rmfcli.bags._rosbags import ros1_types, write_ros1_bag

    T = ros1_types().types
    f = T["sensor_msgs/msg/PointField"](name="intensity", offset=0, datatype=7, count=1)
    msg = T["sensor_msgs/msg/PointCloud2"](
        header=T["std_msgs/msg/Header"](
            seq=0, stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="l"
        ),
        height=1,
        width=2,
        fields=[f],
        is_bigendian=False,
        point_step=4,
        row_step=8,
        data=np.zeros(8, np.uint8),
        is_dense=True,
    )
    write_ros1_bag(tmp / "noxyz.bag", iter([("/p", "sensor_msgs/msg/PointCloud2", 10**9, msg)]))
    return {
        "missing path": (["filter", str(tmp / "nope.bag")], "no such file"),
        "empty file": (["filter", str(tmp / "empty.bag")], "empty"),
        "truncated bag": (["filter", str(tmp / "truncated.bag")], "cannot read"),
        "truncated mcap": (
            ["filter", str(tmp / "truncated.mcap"), "-o", str(tmp / "o.mcap")],
            "MCAP",
        ),
        "not a bag": (["features", str(tmp / "notabag.bag")], "not a ROS 1 bag, ROS 2 bag or MCAP"),
        "unknown topic": (["filter", str(good), "--cloud-topic", "/nope"], "PointCloud2 topics"),
        "wrong type": (
            ["features", str(good), "--cloud-topic", "/tf"],
            "not sensor_msgs/msg/PointCloud2",
        ),
        "wrong pose type": (
            ["features", str(good), "--pose-topic", "/points"],
            "pose topics: /odom",
        ),
        "no x/y/z": (["filter", str(tmp / "noxyz.bag")], "no x/y/z field"),
        "sor-k 0": (["filter", str(good), "--sor-k", "0"], "--sor-k"),
        "negative sor-n": (["filter", str(good), "--sor-n", "-1"], "--sor-n"),
        "wrong suffix": (["filter", str(good), "-o", str(tmp / "x.mcap")], "name it *.bag"),
        "features suffix": (["features", str(good), "-o", str(tmp / "x.txt")], ".csv or a .npz"),
    }


def test_bad_input_gives_one_line_exit_2_and_no_output(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    inputs = tmp_path / "in"
    inputs.mkdir()
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    for name, (args, message) in _bad_inputs(inputs).items():
        if args[0] == "features" and "-o" not in args:
            args = [*args, "-o", str(work / "f.csv")]
        if "-o" not in args:
            args = [
                *args,
                "-o",
                str(work / "out.bag"),
                "--json",
                str(work / "s.json"),
                "--record",
                str(work / "r.rrd"),
            ]
        before = sorted(p.name for p in inputs.iterdir())
        code, out, err = run(*args)
        assert code == 2, (name, out, err)
        assert err.count("\n") == 1 and err.startswith("rmfcli: error: "), (name, err)
        assert message in err, (name, err)
        assert "Traceback" not in err + out
        assert list(work.iterdir()) == [], (name, list(work.iterdir()))
        assert sorted(p.name for p in inputs.iterdir()) == before, name


def test_filter_failing_midway_leaves_nothing(tmp_path: Path) -> None:
    """A bag whose second cloud lacks x/y/z fails after output began: no file is left."""
    from rmfcli.bags._rosbags import write_ros1_bag

    msgs = fx.flight_messages(False)
    clouds = [m for m in msgs if m[0] == "/points"]
    broken = clouds[1][3]
    broken.fields = broken.fields[1:]  # drop x
    write_ros1_bag(tmp_path / "b.bag", iter(msgs))
    out = tmp_path / "o"
    out.mkdir()
    code, _, err = run(
        "filter", str(tmp_path / "b.bag"), "-o", str(out / "x.bag"), "--record", str(out / "x.rrd")
    )
    assert code == 2 and "no x field" in err
    assert list(out.iterdir()) == []


def test_existing_output_folder_is_refused(tmp_path: Path) -> None:
    src = fx.write_ros2(tmp_path / "r2")
    shutil.copytree(src, tmp_path / "exists")
    code, _, err = run("filter", str(src), "-o", str(tmp_path / "exists"))
    assert code == 2 and "existing folder" in err
    # A folder output (ROS 2 in, ROS 2 out) over an existing file: refused before any work.
    (tmp_path / "afile").write_text("keep me")
    code, _, err = run("filter", str(src), "-o", str(tmp_path / "afile"))
    assert code == 2 and "exists and is not a folder" in err
    assert (tmp_path / "afile").read_text() == "keep me"
