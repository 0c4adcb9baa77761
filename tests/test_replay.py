"""``rmfcli replay``: a short bundled-style mine flight, the real VLP-16 room (static sensor, a
waypoint file), recordings read back with rerun, policy/feature checks and bad input."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from rmfcli.cli import cli
from rmfcli.controllers import PotentialFieldController
from rmfcli.errors import ConfigError
from rmfcli.features import FeatureParams
from rmfcli.replay import (
    Recording,
    ReplayEnv,
    ReplaySettings,
    read_waypoint_file,
    run_replay,
    waypoints_along,
)
from rmfcli.viz.rerun_log import recorded_entity_paths

REPLAY_PATHS = {
    "/world",
    "/world/waypoints",
    "/world/reference_path",
    "/world/rmf",
    "/world/rmf/lidar",
    "/world/rmf/features",
    "/world/cloud/kept",
    "/world/cloud/removed",
    "/world/trajectory",
    "/plots/action/x",
    "/plots/reward",
    "/plots/min_distance",
}


pytestmark = pytest.mark.usefixtures("private_cache")


def tiny_policy(path: Path, features: FeatureParams) -> Path:
    """An untrained 2 × 64 actor saved as `rmfcli train` saves one (no training needed)."""
    import torch
    from torch import nn

    from rmfcli.rl.networks import ExportedActor
    from rmfcli.rl.policy_file import policy_metadata, save_policy

    torch.manual_seed(0)
    n = 6 + features.size
    mu = nn.Sequential(
        nn.Linear(n, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU(), nn.Linear(64, 3), nn.Tanh()
    )
    module = torch.jit.script(ExportedActor(nn.Identity(), mu).eval())
    meta = policy_metadata(
        task="oa",
        features=features,
        lidar_profile="os1-64",
        decision_hz=10,
        action_scale_mps2=1.0,
        observation_size=n,
        preset="test",
        stage=1,
        steps=0,
        seed=0,
    )
    return save_policy(module, meta, path)


# -- pieces -----------------------------------------------------------------------------------


def test_waypoint_file(tmp_path: Path) -> None:
    f = tmp_path / "wp.txt"
    f.write_text("# header\n1 2 3\n\n4,5,6  # inline\n 7, 8 9\n")
    np.testing.assert_array_equal(read_waypoint_file(f), [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    f.write_text("1 2 3\n# ok\n4 five 6\n")
    with pytest.raises(ConfigError, match=r"wp.txt:3: not a number"):
        read_waypoint_file(f)
    f.write_text("1 2 3\n1 2\n")
    with pytest.raises(ConfigError, match=r"wp.txt:2: expected 3 numbers"):
        read_waypoint_file(f)
    f.write_text("# nothing\n")
    with pytest.raises(ConfigError, match="no waypoints"):
        read_waypoint_file(f)


def test_waypoints_along_a_polyline() -> None:
    line = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    np.testing.assert_allclose(waypoints_along(line, 3.0)[:, 0], [3, 6, 10])  # 1 m tail merged
    np.testing.assert_allclose(waypoints_along(line, 4.0)[:, 0], [4, 8, 10])
    with pytest.raises(ConfigError):
        waypoints_along(line, 0.0)


def _wall_recording(distance_m: float) -> Recording:
    """A static 'recording' of a wall of points ``distance_m`` in front of the start."""
    y, z = np.meshgrid(np.linspace(-1, 1, 41), np.linspace(-1, 1, 41))
    wall = np.stack([np.full(y.size, distance_m), y.ravel(), z.ravel()], axis=1)
    return Recording(
        source="wall",
        cloud_topic="/points",
        stamps_ns=np.array([0], dtype=np.int64),
        clouds=[wall.astype(np.float32)],
        T_world_sensor=np.eye(4)[None],
        static=True,
        pose_source="none",
        world_frame=None,
        planner_path=None,
        path_topic=None,
        warnings=[],
        note=None,
    )


def test_points_inside_the_radius_are_collisions(tmp_path: Path) -> None:
    settings = ReplaySettings(sor=None, time_limit_s=1.0)
    wp = tmp_path / "wp.txt"
    wp.write_text("0 0.5 0\n")  # sideways along the wall
    near = run_replay(_wall_recording(0.15), PotentialFieldController(), settings, waypoint_file=wp)
    assert near["collisions"] > 0 and near["min_clearance"] < settings.collision_radius_m
    far = run_replay(_wall_recording(1.0), PotentialFieldController(), settings, waypoint_file=wp)
    assert far["collisions"] == 0 and far["min_clearance"] > 0.5


def test_features_see_the_wall_in_the_body_frame() -> None:
    rec = _wall_recording(2.0)
    env = ReplayEnv(rec, [[0.0, 0.0, 0.0]], ReplaySettings(sor=None))
    try:
        env.reset()
        f = env.features.reshape(8, 3)
    finally:
        env.close()
    # Sector 0 (+x, counter-clockwise) middle stack sees the wall at 2 m straight ahead.
    assert f[0, 1] == pytest.approx(2.0, abs=1e-3)
    assert f[3, 1] == pytest.approx(20.0)  # behind: nothing, the max range


def test_nearest_pose_scans_never_go_back(mine_bag: Path) -> None:
    from rmfcli.replay import load_recording, reference_and_waypoints

    rec = load_recording(mine_bag)
    _, wps, source = reference_and_waypoints(rec, 3.0)
    assert source.startswith("planner path")
    env = ReplayEnv(rec, wps, ReplaySettings(sor=None))
    pf = PotentialFieldController()
    try:
        obs, info = env.reset()
        seen = [info["scan_index"]]
        for _ in range(25):
            obs, _, _, _, info = env.step(pf(obs))
            seen.append(info["scan_index"])
    finally:
        env.close()
    assert all(b >= a for a, b in itertools.pairwise(seen))
    assert seen[-1] > seen[0]  # it moved along the recording


# -- the command ------------------------------------------------------------------------------


def test_replay_of_the_mine_flight(mine_bag: Path, tmp_path: Path) -> None:
    out, rrd = tmp_path / "r.json", tmp_path / "r.rrd"
    args = ["replay", str(mine_bag), "--controller", "potential-field", "--json", str(out)]
    res = CliRunner().invoke(cli, [*args, "--record", str(rrd), "--cloud-every", "5"])
    assert res.exit_code == 0, res.output
    r = json.loads(out.read_text())
    for key in (
        "waypoints_total",
        "waypoints_reached",
        "min_clearance",
        "collisions",
        "mean_path_deviation",
    ):
        assert key in r
    assert r["reference"] == "planner path /gbplanner_path"
    assert r["waypoints_reached"] == r["waypoints_total"] >= 1 and r["success"]
    # The mine's passages are 5 m wide and SOR removes the mist: nothing comes near.
    assert r["collisions"] == 0 and 1.0 < r["min_clearance"] < 4.0
    assert r["mean_path_deviation"] < 0.5
    assert r["scans_filtered_now"] == r["scans_used"] > 0
    assert recorded_entity_paths(rrd) >= REPLAY_PATHS
    # The second run reads the SOR masks from the cache and flies the same flight.
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    again = json.loads(out.read_text())
    assert again["scans_filtered_now"] == 0
    assert again["trajectory"] == r["trajectory"]


def test_replay_behind_the_safety_filter_says_so(mine_bag: Path, tmp_path: Path) -> None:
    """--safety-filter on puts even a baseline behind the layer; the report names it and its
    settings, and the flight still reaches its waypoints."""
    out = tmp_path / "r.json"
    args = ["replay", str(mine_bag), "--controller", "potential-field", "--json", str(out)]
    res = CliRunner().invoke(cli, [*args, "--safety-filter", "on"])
    assert res.exit_code == 0, res.output
    r = json.loads(out.read_text())
    assert r["controller"] == "potential-field behind the safety layer"
    assert r["provenance"]["safety_layer"]["filter"]["stop_distance_m"] == 0.5
    assert r["provenance"]["policy_sha256"] is None  # a baseline: no file flew
    assert r["waypoints_reached"] == r["waypoints_total"] and r["collisions"] == 0


def test_unfiltered_replay_sees_the_mist(mine_bag: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    res = CliRunner().invoke(
        cli,
        [
            *("replay", str(mine_bag), "--controller", "potential-field", "--no-filter"),
            *("--json", str(out), "--sync", "time"),
        ],
    )
    assert res.exit_code == 0, res.output
    r = json.loads(out.read_text())
    assert r["settings"]["sor"] is None and r["sync"] == "time"
    # Mist and stray returns come far nearer than any wall (SOR's reason to exist).
    assert r["min_clearance"] < 1.0


def test_replay_with_a_policy_and_a_feature_mismatch(mine_bag: Path, tmp_path: Path) -> None:
    policy = tiny_policy(tmp_path / "p.pt", FeatureParams())
    out = tmp_path / "r.json"
    base = ["replay", str(mine_bag), "--policy", str(policy), "--no-filter"]
    res = CliRunner().invoke(cli, [*base, "--json", str(out)])
    assert res.exit_code == 0, res.output
    assert json.loads(out.read_text())["controller"] == str(policy)
    rrd = tmp_path / "m.rrd"
    res = CliRunner().invoke(cli, [*base, "--sectors", "6", "--record", str(rrd)])
    assert res.exit_code == 2
    assert "sectors 8 (policy) vs 6 (this replay)" in res.output
    assert "Traceback" not in res.output and not rrd.exists()


def test_real_vlp16_room_static_with_waypoints(real_data: Path, tmp_path: Path) -> None:
    bag = real_data / "nebula_vlp16" / "vlp16_indoor_points_ros1.bag"
    wp = tmp_path / "wp.txt"
    wp.write_text("# sensor frame of the VLP-16\n0.3 0 0\n0.3 0.3 0\n")
    out, rrd = tmp_path / "room.json", tmp_path / "room.rrd"
    res = CliRunner().invoke(
        cli,
        [
            *("replay", str(bag), "--controller", "potential-field", "--waypoints", str(wp)),
            *("--json", str(out), "--record", str(rrd)),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "static sensor at the identity" in res.output
    r = json.loads(out.read_text())
    assert r["static_sensor"] and r["sync"] == "time" and r["waypoints_total"] == 2
    assert r["reference"].startswith("waypoint file")
    assert r["scans"] == 4 and r["waypoints_reached"] >= 1
    assert 0.0 < r["min_clearance"] < 3.0  # a room: walls and furniture within metres
    assert recorded_entity_paths(rrd) >= REPLAY_PATHS


# -- bad input --------------------------------------------------------------------------------


def _no_cloud_bag(tmp_path: Path) -> Path:
    from bag_fixtures import flight_messages

    from rmfcli.bags._rosbags import write_ros1_bag

    path = tmp_path / "nocloud.bag"
    msgs = [m for m in flight_messages(False) if m[0] != "/points"]
    write_ros1_bag(path, iter(msgs), compression=None, latched=("/tf_static",))
    return path


@pytest.mark.parametrize("case", ["missing", "no-cloud", "bad-waypoints", "bad-topic"])
def test_bad_input_is_one_line(case: str, mine_bag: Path, tmp_path: Path) -> None:
    rrd = tmp_path / "out" / "x.rrd"
    rrd.parent.mkdir()
    args = ["replay", "--controller", "potential-field", "--no-filter", "--record", str(rrd)]
    if case == "missing":
        args += [str(tmp_path / "nope.bag")]
        message = "nope.bag"
    elif case == "no-cloud":
        args += [str(_no_cloud_bag(tmp_path))]
        message = "no sensor_msgs/msg/PointCloud2 topic"
    elif case == "bad-waypoints":
        wp = tmp_path / "wp.txt"
        wp.write_text("1 2 3\n# fine\n4 5\n")
        args += [str(mine_bag), "--waypoints", str(wp)]
        message = "wp.txt:3:"
    else:
        args += [str(mine_bag), "--cloud-topic", "/nope"]
        message = "/velodyne_points"  # the topics that do exist
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.strip().splitlines() if not ln.startswith("pybullet")]
    assert len(lines) == 1 and message in lines[0], res.output
    assert "Traceback" not in res.output
    assert not list(rrd.parent.iterdir())  # no recording, not even a .part


def test_without_a_controller_the_shipped_policy_flies_from_any_folder_or_the_field_with_a_note(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import rmfcli.policies
    from rmfcli.commands.fly_commands import default_controller
    from rmfcli.policies import shipped_policy

    monkeypatch.chdir(tmp_path)  # outside the checkout: no policies/oa.pt here
    assert default_controller(None, None) == (shipped_policy("oa"), None)
    assert shipped_policy("oa").is_file() and capsys.readouterr().err == ""
    assert default_controller(None, "vortex-field") == (None, "vortex-field")
    assert default_controller(Path("x.pt"), None) == (Path("x.pt"), None)
    # An installation that lacks the file flies the baseline, and says so.
    monkeypatch.setattr(rmfcli.policies, "shipped_policy", lambda name: tmp_path / "gone.pt")
    assert default_controller(None, None) == (None, "potential-field")
    assert "missing from this installation" in capsys.readouterr().err


def test_real_vlp16_room_in_map_mode_flies_a_loop(real_data: Path, tmp_path: Path) -> None:
    """The room mapped from the static VLP-16 (its four revolutions at the identity), and the
    shipped policy flying a loop 0.6 m above the sensor through it, in the map."""
    bag = real_data / "nebula_vlp16" / "vlp16_indoor_points_ros1.bag"
    wp = tmp_path / "loop.txt"
    wp.write_text("# sensor frame\n0.75 0 0.6\n0 0.75 0.6\n-0.75 0 0.6\n0 -0.75 0.6\n0.75 0 0.6\n")
    out = tmp_path / "room.json"
    res = CliRunner().invoke(
        cli,
        ["replay", str(bag), "--policy", "oa", "--sensor", "map", "--waypoints", str(wp),
         "--json", str(out)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "the map holds only what the sensor saw from one place" in res.output
    r = json.loads(out.read_text())
    assert r["sensor"] == "map" and r["static_sensor"] and r["map"]["voxels"] > 500
    assert r["waypoints_reached"] == r["waypoints_total"] == 5 and r["collisions"] == 0
    assert 0.22 < r["min_clearance"] < 1.0  # a cluttered room: obstacles within a metre
