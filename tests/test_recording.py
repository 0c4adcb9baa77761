"""Recordings stream their scans (``rmfcli.recording``), SOR masks have one owner
(``rmfcli.sor_cache``), and a replay flies the one environment with the recorded scans as
its sensor."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rmfcli.controllers import PotentialFieldController
from rmfcli.errors import BagError
from rmfcli.filtering import SorParams, statistical_outlier_removal
from rmfcli.recording import Recording, StreamedScans, load_recording
from rmfcli.replay import RecordedScans, ReplayEnv, ReplaySettings, run_replay
from rmfcli.sim import course
from rmfcli.sim.env import RmfEnv
from rmfcli.sor_cache import SorMasks, sor_cache_file

pytestmark = pytest.mark.usefixtures("private_cache")


def _counting_stream(scans: list[np.ndarray], opened: list[int]) -> StreamedScans:
    def stream():  # type: ignore[no-untyped-def]
        opened.append(1)
        yield from scans

    return StreamedScans(stream, np.asarray([len(s) for s in scans]), window=4)


def test_streamed_scans_hold_a_bounded_window_and_reopen_only_to_go_back() -> None:
    rng = np.random.default_rng(0)
    scans = [rng.normal(size=(int(n), 3)).astype(np.float32) for n in rng.integers(1, 50, 20)]
    opened: list[int] = []
    seq = _counting_stream(scans, opened)
    for i in (0, 1, 5, 3, 19):  # forward, and back within the window of 4
        np.testing.assert_array_equal(seq[i], scans[i])
    assert len(opened) == 1 and len(seq._buffer) <= 4
    np.testing.assert_array_equal(seq[2], scans[2])  # beyond the window: read again
    assert len(opened) == 2 and seq.reopened == 1
    assert [len(s) for s in seq] == [len(s) for s in scans]
    with pytest.raises(IndexError):
        seq[20]


def test_a_scan_that_changes_between_reads_is_an_error() -> None:
    scans = [np.zeros((3, 3), np.float32), np.zeros((4, 3), np.float32)]
    seq = StreamedScans(lambda: iter(scans), np.asarray([3, 5]))
    with pytest.raises(BagError, match="change"):
        seq[1]


def test_a_bag_recording_streams_the_same_scans_it_counted(mine_bag: Path) -> None:
    rec = load_recording(mine_bag)
    try:
        assert isinstance(rec.clouds, StreamedScans)
        assert len(rec.clouds) == len(rec.stamps_ns) == 30
        counts = [len(c) for c in rec.clouds]
        np.testing.assert_array_equal(counts, rec.point_counts)
        assert min(counts) > 1000
    finally:
        rec.close()


def test_a_streamed_replay_flies_as_one_held_in_memory(mine_bag: Path) -> None:
    streamed = load_recording(mine_bag)
    held = streamed._replace(clouds=list(streamed.clouds))
    settings = ReplaySettings(sor=None)
    a = run_replay(streamed, PotentialFieldController(), settings)
    b = run_replay(held, PotentialFieldController(), settings)
    streamed.close()
    for key in ("waypoints_reached", "time_s", "min_clearance", "collisions", "trajectory"):
        assert a[key] == b[key], key


def test_sor_masks_are_cached_in_chunks_and_read_back_equal(
    mine_bag: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("rmfcli.sor_cache.CHUNK_SCANS", 8)
    rec = load_recording(mine_bag)
    sor = SorParams(k=20, std_ratio=0.5)
    cache = sor_cache_file(rec, sor)
    assert cache is not None
    first = SorMasks(rec, sor, cache)
    masks = [first(i) for i in range(len(rec.clouds))]
    first.save()
    assert first.computed == 30 and len(list(cache.glob("chunk-*.npz"))) == 4  # 8+8+8+6
    again = SorMasks(rec, sor, cache)
    assert again.missing() == []
    for i in (29, 0, 13):
        np.testing.assert_array_equal(again(i), masks[i])
    assert again.computed == 0
    independent = statistical_outlier_removal(rec.clouds[13], sor).keep
    np.testing.assert_array_equal(masks[13], independent)
    rec.close()


def test_a_cache_of_other_scans_is_not_trusted(mine_bag: Path, tmp_path: Path) -> None:
    rec = load_recording(mine_bag)
    sor = SorParams()
    cache = tmp_path / "masks"
    other = rec._replace(clouds=[c[: len(c) // 2] for c in rec.clouds])
    stale = SorMasks(other, sor, cache)
    stale(0)
    stale.save()
    fresh = SorMasks(rec, sor, cache)
    assert len(fresh(0)) == len(rec.clouds[0]) and fresh.computed == 1
    rec.close()


def test_a_replay_is_the_one_environment_with_recorded_scans_as_its_sensor(
    mine_bag: Path,
) -> None:
    rec = load_recording(mine_bag)
    env = ReplayEnv(rec, rec.sensor_positions[-1:], ReplaySettings(sor=None))
    try:
        assert isinstance(env, RmfEnv) and isinstance(env.sensor, RecordedScans)
        env.reset()
        start = rec.T_world_sensor[0, :3, 3]
        assert env._max_steps == round(10 * course.time_limit_s(start, rec.sensor_positions[-1:]))
    finally:
        env.close()
        rec.close()


def _wall(distance_m: float) -> Recording:
    y, z = np.meshgrid(np.linspace(-1, 1, 41), np.linspace(-1, 1, 41))
    wall = np.stack([np.full(y.size, distance_m), y.ravel(), z.ravel()], axis=1)
    return Recording(
        source="wall", cloud_topic="/points", stamps_ns=np.array([0], dtype=np.int64),
        clouds=[wall.astype(np.float32)], T_world_sensor=np.eye(4)[None], static=True,
        pose_source="none", world_frame=None, planner_path=None, path_topic=None,
        warnings=[], note=None,
    )  # fmt: skip


def test_a_would_be_collision_is_counted_and_the_flight_goes_on() -> None:
    env = ReplayEnv(_wall(0.1), [[0.0, 1.0, 0.0]], ReplaySettings(sor=None, time_limit_s=0.5))
    try:
        env.reset()
        done, steps, collisions = False, 0, 0
        while not done:
            _, _, terminated, truncated, info = env.step(np.zeros(3, np.float32))
            collisions += info["collision"]
            steps += 1
            done = terminated or truncated
        assert collisions == steps == 5 and truncated and not terminated
    finally:
        env.close()


def test_map_mode_flies_a_simulated_lidar_in_the_recordings_map(
    mine_bag: Path, tmp_path: Path
) -> None:
    from click.testing import CliRunner

    from rmfcli.cli import cli

    out = tmp_path / "map.json"
    args = ["replay", str(mine_bag), "--controller", "potential-field", "--sensor", "map",
            "--lidar-profile", "os0-64", "--json", str(out)]  # fmt: skip
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    r = __import__("json").loads(out.read_text())
    assert r["sensor"] == "map" and r["map"]["lidar_profile"] == "os0-64"
    assert r["waypoints_reached"] == r["waypoints_total"] >= 1 and r["collisions"] == 0
    assert r["min_clearance"] > 0.5  # the mine's passages are 5 m wide
    assert r["fidelity"]["scans"] == 30 and r["fidelity"]["share_within_voxel"] > 0.9
    assert "collisions with the map" in res.output


def test_a_lidar_profile_needs_map_mode_and_a_known_name(mine_bag: Path) -> None:
    from click.testing import CliRunner

    from rmfcli.cli import cli

    base = ["replay", str(mine_bag), "--controller", "potential-field"]
    res = CliRunner().invoke(cli, [*base, "--lidar-profile", "os0-64"])
    assert res.exit_code == 2 and "only --sensor map" in res.output
    res = CliRunner().invoke(cli, [*base, "--sensor", "map", "--lidar-profile", "hdl-999"])
    assert res.exit_code == 2 and "hdl-999" in res.output and "Traceback" not in res.output
    res = CliRunner().invoke(cli, [*base, "--sensor", "map", "--voxel", "0"])
    assert res.exit_code == 2 and "--voxel" in res.output


def test_a_map_written_by_rmfcli_map_is_flown_again_with_map(
    mine_bag: Path, tmp_path: Path
) -> None:
    import json

    from click.testing import CliRunner

    from rmfcli.cli import cli

    world = tmp_path / "m.yaml"
    res = CliRunner().invoke(cli, ["map", str(mine_bag), "-o", str(world)])
    assert res.exit_code == 0, res.output
    out = tmp_path / "r.json"
    args = ["replay", str(mine_bag), "--controller", "potential-field", "--map", str(world),
            "--json", str(out)]  # fmt: skip
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    r = json.loads(out.read_text())
    assert r["sensor"] == "map" and r["map"]["file"] == str(world)
    assert r["waypoints_reached"] == r["waypoints_total"] and r["collisions"] == 0
    assert r["fidelity"]["share_within_voxel"] > 0.9


@pytest.mark.parametrize("case", ["text-as-ply", "world-without-mesh", "scans-and-map"])
def test_a_map_that_is_no_mesh_is_one_line(case: str, mine_bag: Path, tmp_path: Path) -> None:
    from click.testing import CliRunner

    from rmfcli.cli import cli

    if case == "text-as-ply":
        bad = tmp_path / "map.ply"
        bad.write_text("this is not a mesh\n")
        extra: list[str] = []
    else:
        bad = tmp_path / "map.yaml"
        bad.write_text(
            "name: boxes\nspawn: [0, 0, 1]\nwaypoints: [[2, 0, 1]]\nboxes:\n  - {center: [5, 0, 1], size: [1, 1, 2]}\n"
        )
        extra = ["--sensor", "scans"] if case == "scans-and-map" else []
    out = tmp_path / "r.json"
    args = ["replay", str(mine_bag), "--controller", "potential-field", "--map", str(bad),
            "--json", str(out), *extra]  # fmt: skip
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 2, res.output
    line = res.output.strip().splitlines()[-1]
    assert line.startswith("rmfcli: error:") and "Traceback" not in res.output
    assert {"text-as-ply": "map.ply", "world-without-mesh": "no mesh",
            "scans-and-map": "--sensor map"}[case] in line  # fmt: skip
    assert not out.exists()
