"""Recordings of every kind through one interface, on small generated fixtures: raw Velodyne
packet bags, folders of frame files with KITTI poses, and poses estimated by KISS-ICP where a
bag has none (a replay with its odometry removed reaches the same waypoints)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from rmfcli.bags import open_bag
from rmfcli.bags._rosbags import ros1_types, write_ros1_bag
from rmfcli.cli import cli
from rmfcli.errors import BagError
from rmfcli.odometry import ate_rmse
from rmfcli.sources import open_source
from rmfcli.sources.frames import stamps_from_names


@pytest.fixture(autouse=True)
def _private_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RMFCLI_DATA_DIR", str(tmp_path / "cache"))


def _bad(args: list[str], message: str) -> None:
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in res.output, res.output


def _packet_bag(path: Path, product: int) -> Path:
    """A ROS 1 bag of one VelodyneScan whose 75 packets say ``product`` (no returns)."""
    store = ros1_types()
    Scan = store.types["velodyne_msgs/msg/VelodyneScan"]
    Packet = store.types["velodyne_msgs/msg/VelodynePacket"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    data = np.zeros(1206, dtype=np.uint8)
    data[1204], data[1205] = 0x37, product
    packets = [Packet(stamp=Time(sec=1, nanosec=i * 1000), data=data.copy()) for i in range(75)]
    msg = Scan(
        header=Header(seq=0, stamp=Time(sec=1, nanosec=0), frame_id="velodyne"), packets=packets
    )
    write_ros1_bag(
        path, iter([("/velodyne_packets", "velodyne_msgs/msg/VelodyneScan", 10**9, msg)])
    )
    return path


def test_packet_bag_of_an_unsupported_model_is_one_line(tmp_path: Path) -> None:
    bag = _packet_bag(tmp_path / "vlp32.bag", 0x28)
    _bad(["features", str(bag), "-o", str(tmp_path / "f.csv")], "VLP-32C")
    assert not (tmp_path / "f.csv").exists()
    with open_bag(_packet_bag(tmp_path / "vlp16.bag", 0x22)) as b:
        cloud = next(b.clouds())  # a supported model with no returns: an empty cloud
        assert cloud.points.shape == (0, 3)


def _scene(n: int = 4000, seed: int = 0) -> np.ndarray:
    """(n, 3) points on the walls of a 10 × 8 × 3 m box with relief, metres (a room)."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(0, 1, (n, 2))
    faces = rng.integers(0, 4, n)
    x = np.where(faces == 0, -5, np.where(faces == 1, 5, -5 + 10 * u[:, 0]))
    y = np.where(faces == 2, -4, np.where(faces == 3, 4, -4 + 8 * u[:, 0]))
    z = -1.5 + 3 * u[:, 1]
    bump = 0.3 * np.sin(3 * x) * np.cos(2 * y) * np.sin(2 * z)
    return np.stack([x + bump, y - bump, z], axis=1)


def test_frames_folder_with_poses_and_stamps(tmp_path: Path) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    scene = _scene()
    lines = []
    for i in range(3):
        t = np.array([0.2 * i, 0.0, 0.0])
        rec = np.zeros((len(scene) + 1, 4), dtype="<f4")
        rec[:-1, :3] = scene - t  # the scene seen from a sensor at t
        rec[:, 3] = 0.5
        rec.tofile(folder / f"{1_600_000_000_000_000_000 + i * 100_000_000}.bin")
        lines.append(f"1 0 0 {t[0]} 0 1 0 0 0 0 1 0")
    (folder / "poses.txt").write_text("\n".join(lines) + "\n")
    with open_source(folder) as src:
        clouds = list(src.clouds())
        assert [len(c.points) for c in clouds] == [len(scene)] * 3  # the (0, 0, 0) record dropped
        assert np.diff([c.stamp_ns for c in clouds]).tolist() == [100_000_000] * 2
        poses = src.sensor_poses("sensor", [c.stamp_ns for c in clouds])
    assert poses.valid.all() and np.allclose(poses.positions[:, 0], [0, 0.2, 0.4])
    out = tmp_path / "f.npz"
    res = CliRunner().invoke(cli, ["features", str(folder), "--no-filter", "-o", str(out)])
    assert res.exit_code == 0, res.output
    with np.load(out) as f:
        assert f["pose_valid"].all() and np.allclose(f["position"][:, 0], [0, 0.2, 0.4])
    # One line too few in the poses file: refused before any work.
    (folder / "poses.txt").write_text("\n".join(lines[:2]) + "\n")
    _bad(["inspect", str(folder)], "2 poses for 3 frames")
    _bad(["inspect", str(folder), "--poses-file", str(folder / "none.txt")], "no such file")


def test_frame_names_and_rate_give_stamps(tmp_path: Path) -> None:
    names = [tmp_path / f"{s}.pcd" for s in ("1673400472.138", "1673400472.238")]
    st, how = stamps_from_names(names, None)
    assert st.tolist() == [1673400472138000000, 1673400472238000000] and "seconds" in how
    st, how = stamps_from_names([tmp_path / "000001.bin", tmp_path / "000002.bin"], None)
    assert st.tolist() == [0, 100_000_000] and "assumed" in how
    st, how = stamps_from_names([tmp_path / "a.bin", tmp_path / "b.bin"], 4.0)
    assert st.tolist() == [0, 250_000_000] and "--rate" in how


def test_empty_frames_folder_and_misplaced_options(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    _bad(["inspect", str(tmp_path / "empty")], "no .pcd/.ply/.bin frames")
    bag = _packet_bag(tmp_path / "p.bag", 0x22)
    _bad(["inspect", str(bag), "--rate", "10"], "no folder of frames")
    _bad(["inspect", str(bag), "--meta", str(bag)], "no pcap capture")
    _bad(["inspect", str(bag), "--write-poses", str(tmp_path / "p.csv")], "--write-poses")
    with pytest.raises(BagError, match="KITTI pose is 12"):
        (tmp_path / "bad.txt").write_text("1 2 3\n")
        from rmfcli.sources.poses_file import read_kitti_poses

        read_kitti_poses(tmp_path / "bad.txt")


# -- poses estimated where a bag has none ---------------------------------------------------


@pytest.fixture(scope="module")
def rough_mine(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A 12 s synthetic mine flight without its planner path, and the same bag with its
    odometry and moving tf removed (only the LiDAR and its static mounting left).

    The generator's walls carry 0.3 m of metre-scale relief, which point-to-point odometry
    registers (docs/data.md)."""
    from rmfcli.dataset import MineConfig, generate_mine_bag

    folder = tmp_path_factory.mktemp("rough")
    full = generate_mine_bag(folder / "full.bag", MineConfig(duration_s=12.0))
    keep = {"/velodyne_points", "/tf", "/tf_static", "/odometry", "/rmfcli/dataset_info"}
    paths = []
    for name, topics in (("recorded", keep), ("lidar-only", keep - {"/tf", "/odometry"})):
        with open_bag(full) as bag:
            msgs = [
                (r.topic, r.msgtype, r.log_ns, bag.deserialize(r))
                for r in bag.raw_messages()
                if r.topic in topics
            ]
        out = folder / f"{name}.bag"
        write_ros1_bag(out, iter(msgs), latched=("/tf_static",))
        paths.append(out)
    return paths[0], paths[1]


def _replay(bag: Path, out: Path, poses: str, *extra: str) -> dict:
    res = CliRunner().invoke(
        cli,
        [
            *("replay", str(bag), "--controller", "potential-field", "--no-filter"),
            *("--poses", poses, "--json", str(out), *extra),
        ],
    )
    assert res.exit_code == 0, res.output
    return dict(json.loads(out.read_text()))


@pytest.mark.slow
def test_replay_without_odometry_reaches_the_same_waypoints(
    rough_mine: tuple[Path, Path], tmp_path: Path
) -> None:
    recorded, lidar_only = rough_mine
    with open_bag(lidar_only) as stripped:
        assert stripped.topics_of_type("nav_msgs/msg/Odometry") == []
    a = _replay(recorded, tmp_path / "a.json", "recorded")
    b = _replay(lidar_only, tmp_path / "b.json", "auto")
    assert a["pose_source"] == "/odometry" or a["pose_source"].startswith("tf")
    assert b["pose_source"].startswith("lidar odometry (KISS-ICP")
    assert a["waypoints_total"] == b["waypoints_total"] >= 3
    assert a["waypoints_reached"] == b["waypoints_reached"] == a["waypoints_total"]
    # The same waypoints: b's lie in the body frame at the first scan, a's in the world.
    with open_bag(recorded) as bag:
        clouds = list(bag.clouds(keep_fields=False))
        sp = bag.sensor_poses(clouds[0].frame_id, [clouds[0].stamp_ns])
    from rmfcli.geometry import make_transform

    T0 = make_transform(sp.quaternions, sp.positions)[0]
    wb = np.asarray(b["waypoints"]) @ T0[:3, :3].T + T0[:3, 3]
    assert np.abs(wb - np.asarray(a["waypoints"])).max() < 0.3


@pytest.mark.slow
def test_estimated_poses_follow_the_recorded_ones(
    rough_mine: tuple[Path, Path], tmp_path: Path
) -> None:
    recorded, lidar_only = rough_mine
    est, rec = tmp_path / "est.txt", tmp_path / "rec.txt"
    res = CliRunner().invoke(cli, ["inspect", str(lidar_only), "--poses", "auto"])
    assert res.exit_code == 0 and "lidar odometry (KISS-ICP" in res.output
    for bag, poses, out in ((lidar_only, "auto", est), (recorded, "recorded", rec)):
        res = CliRunner().invoke(
            cli, ["inspect", str(bag), "--poses", poses, "--write-poses", str(out)]
        )
        assert res.exit_code == 0, res.output
    e = np.loadtxt(est).reshape(-1, 3, 4)[:, :, 3]
    r = np.loadtxt(rec).reshape(-1, 3, 4)[:, :, 3]
    assert len(e) == len(r) == 120
    assert ate_rmse(e, r) < 0.2


def test_ate_is_zero_for_a_moved_copy() -> None:
    rng = np.random.default_rng(1)
    truth = np.cumsum(rng.normal(size=(50, 3)), axis=0)
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    assert ate_rmse(truth @ R.T + [3, -2, 1], truth) < 1e-9
    assert ate_rmse(truth + rng.normal(0, 0.1, truth.shape), truth) == pytest.approx(0.17, abs=0.05)
