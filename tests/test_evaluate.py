"""``rmfcli evaluate``: the potential-field baseline through a bundled world, the report, the
recording read back with rerun's own reader, and bad input."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from rmfcli.cli import cli
from rmfcli.commands.fly_commands import parse_lidar_noise
from rmfcli.controllers import PotentialFieldController
from rmfcli.errors import ConfigError
from rmfcli.flight import polyline_distance
from rmfcli.viz.rerun_log import recorded_entity_paths

SCENE_PATHS = {
    "/world",
    "/world/obstacles",
    "/world/waypoints",
    "/world/reference_path",
    "/world/rmf",
    "/world/rmf/lidar",
    "/world/rmf/features",
    "/world/trajectory",
    "/plots/action/x",
    "/plots/reward",
    "/plots/min_distance",
}


def test_polyline_distance_hand_computed() -> None:
    line = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 2.0, 0.0]])
    pts = np.array(
        [
            [1.0, 1.0, 0.0],  # 1 from the first leg, 1 from the second
            [1.0, -0.5, 0.0],  # below the first leg
            [-3.0, 0.0, 4.0],  # beyond the start: 5 to the end point
            [3.0, 1.0, 0.0],  # right of the second leg
        ]
    )
    np.testing.assert_allclose(polyline_distance(pts, line), [1.0, 0.5, 5.0, 1.0])
    np.testing.assert_allclose(polyline_distance(pts[:1], line[:1]), [np.sqrt(2.0)])


def test_lidar_noise_option() -> None:
    noise = parse_lidar_noise("range=0.02,dropout=0.1,mist-range=3")
    assert (noise.range_std_m, noise.dropout_prob, noise.spurious_max_range_m) == (0.02, 0.1, 3.0)
    assert parse_lidar_noise(None).enabled is False
    with pytest.raises(ConfigError, match="keys range, dropout"):
        parse_lidar_noise("loud=1")
    with pytest.raises(ConfigError, match="not a number"):
        parse_lidar_noise("range=abc")


def test_potential_field_on_straight(tmp_path: Path) -> None:
    out, rrd, plots = tmp_path / "ev.json", tmp_path / "ev.rrd", tmp_path / "plots"
    res = CliRunner().invoke(
        cli,
        [
            "evaluate",
            "--controller",
            "potential-field",
            "--world",
            "straight",
            "--episodes",
            "1",
            "--json",
            str(out),
            "--record",
            str(rrd),
            "--plot",
            str(plots),
            "--cloud-every",
            "20",
        ],
    )
    assert res.exit_code == 0, res.output
    report = json.loads(out.read_text())
    w = report["worlds"]["straight"]
    for key in ("episodes", "success_rate", "collisions", "min_clearance", "decision_ms"):
        assert key in w
    assert w["episodes"] == 1 and len(w["runs"]) == 1
    # The tuned baseline flies the straight corridor (docs/worlds.md); its clearance is the
    # corridor's half width give or take, and the path hugs the waypoint polyline.
    assert w["success_rate"] == 1.0 and w["collisions"] == 0
    assert w["waypoints_reached"] == w["waypoints_total"] == 25
    assert 0.5 < w["min_clearance"] < 1.5
    assert 0.0 < w["mean_path_deviation"] <= w["max_path_deviation"] < 1.0
    assert 0.0 < w["decision_ms"] < 50.0
    assert report["overall"]["episodes"] == 1
    assert report["waypoint_set"] == w["waypoint_set"] == "world"
    assert report["waypoint_clearance_m"] is None and w["waypoints_inserted"] == 0
    assert (plots / "straight.png").stat().st_size > 10_000
    assert recorded_entity_paths(rrd) >= SCENE_PATHS
    assert not list(tmp_path.glob("*.part"))


# A pole on the only leg: its collision-free version needs a waypoint or two round the pole.
POLE_WORLD = """name: pole
floor: {size: [12, 12]}
boxes:
  - {center: [0, 0, 4], size: [0.6, 0.6, 8]}
spawn: [-2, 0, 1.5]
waypoints: [[2, 0, 1.5]]
"""


def evaluate_pole(tmp_path: Path, *args: str) -> tuple[str, dict[str, Any]]:
    world, out = tmp_path / "pole.yaml", tmp_path / "ev.json"
    world.write_text(POLE_WORLD)
    res = CliRunner().invoke(
        cli,
        ["evaluate", *args, "--world", str(world), "--episodes", "1", "--json", str(out)],
    )
    assert res.exit_code == 0, res.output
    return res.output, json.loads(out.read_text())


def check_collision_free_report(report: dict[str, Any], task: str) -> None:
    w = report["worlds"]["pole"]
    assert report["task"] == task
    assert report["waypoint_set"] == w["waypoint_set"] == "collision-free"
    assert report["waypoint_clearance_m"] == 1.0
    assert w["waypoints_inserted"] >= 1 and w["waypoints_total"] == 1 + w["waypoints_inserted"]
    for key in ("episodes", "success_rate", "collisions", "min_clearance", "decision_ms"):
        assert key in w
    assert w["episodes"] == 1 and len(w["runs"]) == 1


def test_potential_field_on_collision_free_waypoints(tmp_path: Path) -> None:
    output, report = evaluate_pole(
        tmp_path, "--controller", "potential-field", "--collision-free-waypoints"
    )
    assert "flying collision-free waypoints" in output and "collision-free waypoints" in output
    check_collision_free_report(report, "oa")
    assert report["worlds"]["pole"]["success_rate"] == 1.0


@pytest.mark.slow
def test_tracking_policy_flies_collision_free_waypoints(tmp_path: Path) -> None:
    from dataclasses import replace

    from rmfcli.rl.config import preset_config
    from rmfcli.rl.train import train

    # A few hundred steps: the policy need not fly well, only be a real tracking policy file.
    cfg = preset_config(
        "default", "tracking", (1,), steps=300, eval_episodes=1, checkpoint_steps=300
    )
    cfg = replace(
        cfg, expert=replace(cfg.expert, demo_steps=200, bc_epochs=2, critic_warmup_updates=20)
    )
    cfg = replace(cfg, algo=replace(cfg.algo, learning_starts=0, buffer_size=2000))
    train(cfg, tmp_path / "run", log=lambda _: None, show_progress=False)
    policy = str(tmp_path / "run" / "policy.pt")
    # No --collision-free-waypoints: a tracking policy always flies them.
    output, report = evaluate_pole(tmp_path, "--policy", policy)
    assert "a tracking policy has no LiDAR" in output
    check_collision_free_report(report, "tracking")
    # Replay feeds LiDAR features, which a tracking policy does not take.
    res = CliRunner().invoke(cli, ["replay", "--policy", policy])
    assert res.exit_code == 2 and "a tracking policy; this command flies oa policies" in res.output


def test_episodes_differ_by_jitter(tmp_path: Path) -> None:
    from rmfcli.evaluate import controller_spec, evaluate
    from rmfcli.sim.world import World

    # A short open hop: two episodes, each with its own jittered start.
    world = World(name="hop", spawn=(0.0, 0.0, 1.5), waypoints=((1.5, 0.0, 1.5),))
    report = evaluate(
        [world], controller_spec(None, "potential-field"), episodes=2, seed=3, spawn_jitter_m=0.2
    )
    runs = report["worlds"]["hop"]["runs"]
    assert [r["seed"] for r in runs] == [3, 4]
    assert runs[0]["path_length_m"] != runs[1]["path_length_m"]
    assert report["worlds"]["hop"]["success_rate"] == 1.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--world", "no-such-world"], "no-such-world"),
        (["--world", "straight", "--lidar-noise", "range=-1"], "noise"),
        (["--world", "straight", "--policy", "missing.pt"], "missing.pt"),
    ],
)
def test_bad_input_is_one_line(tmp_path: Path, args: list[str], message: str) -> None:
    rrd = tmp_path / "x.rrd"
    controller = [] if "--policy" in args else ["--controller", "potential-field"]
    res = CliRunner().invoke(cli, ["evaluate", *controller, *args, "--record", str(rrd)])
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]
    assert not rrd.exists() and not list(tmp_path.iterdir())


def test_neither_or_both_controllers_refused() -> None:
    res = CliRunner().invoke(cli, ["evaluate", "--world", "straight"])
    assert res.exit_code == 2 and "exactly one of --policy" in res.output


@pytest.mark.parametrize(
    ("command", "args", "message"),
    [
        ("evaluate", ["--json", "{tmp}/no/r.json"], "folder {tmp}/no does not exist"),
        ("evaluate", ["--record", "{tmp}/r.txt"], "must end in .rrd"),
        ("replay", ["--json", "{tmp}/no/r.json"], "folder {tmp}/no does not exist"),
        ("replay", ["--record", "{tmp}/no/r.rrd"], "folder {tmp}/no does not exist"),
        ("demo", ["--record", "{tmp}/demo.txt"], "must end in .rrd"),
        ("filter", ["--json", "{tmp}/no/s.json"], "folder {tmp}/no does not exist"),
    ],
)
def test_output_paths_are_checked_before_any_flight(
    tmp_path: Path, command: str, args: list[str], message: str
) -> None:
    controller = ["--controller", "potential-field"] if command in ("evaluate", "replay") else []
    extra = ["--world", "straight", "--episodes", "1"] if command == "evaluate" else []
    argv = [command, *controller, *extra, *(a.format(tmp=tmp_path) for a in args)]
    res = CliRunner().invoke(cli, argv)
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    # One line, and no flight: a run would print progress or a table first.
    assert len(lines) == 1 and message.format(tmp=tmp_path) in lines[0]
    assert not list(tmp_path.iterdir())


def test_feature_overrides_build_the_baseline_on_the_new_layout() -> None:
    from rmfcli.evaluate import controller_spec

    spec = controller_spec(None, "vortex-field", feature_overrides={"sectors": 12, "stacks": 2})
    assert (spec.features.sectors, spec.features.stacks) == (12, 2)
    field = spec.make()
    assert isinstance(field, PotentialFieldController)
    assert field.features == spec.features and field.gains.tangential > 0
    obs = np.concatenate([[3.0, 0, 0, 0, 0, 0], np.full(24, 20.0)]).astype(np.float32)
    assert field(obs).shape == (3,)
