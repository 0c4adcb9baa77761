"""World files: every rejection with its file and line, the bundled worlds, and the CLI."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from rmfcli.cli import cli
from rmfcli.errors import WorldError
from rmfcli.sim.clearance import world_distance
from rmfcli.sim.mesh import world_extent
from rmfcli.sim.world import FLOOR_SINK_M, Box, Cylinder, Pyramid, World
from rmfcli.sim.world_file import (
    bundled_worlds,
    check_world,
    dump_world,
    load_world,
    load_world_file,
    parse_world,
    save_world,
)

GOOD = textwrap.dedent("""\
    name: test
    floor: {size: [20, 20]}
    boxes:
      - {center: [3, 0, 1], size: [1, 1, 2], yaw: 30}
    cylinders:
      - {center: [-3, 0, 1], radius: 0.5, height: 2}
    pyramids:
      - {center: [0, 4, 0], base: 2, height: 1.5}
    shapes:
      - {type: u-block, position: [0, -5], yaw: 90}
    spawn: [0, 0, 1]
    waypoints:
      - [1, 1, 1]
      - [2, 2, 2]
    """)

BUNDLED = [
    "field-obstacles",
    "field-shapes",
    "path-obstacles",
    "straight",
    "twisty",
    "y-path",
    "y-path-obstacles",
]


def write(tmp_path: Path, text: str, name: str = "w.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_good_file_loads(tmp_path: Path) -> None:
    world = load_world_file(write(tmp_path, GOOD))
    assert world.name == "test"
    assert world.floor_size == (20.0, 20.0)
    kinds = [type(o) for o in world.obstacles]
    assert kinds == [Box, Cylinder, Pyramid, Box, Box, Box]  # the u-block is three boxes
    assert world.obstacles[0] == Box((3.0, 0.0, 1.0), (1.0, 1.0, 2.0), 30.0)
    assert world.spawn == (0.0, 0.0, 1.0)
    assert world.waypoints == ((1.0, 1.0, 1.0), (2.0, 2.0, 2.0))
    assert world.source == str(tmp_path / "w.yaml")


def test_no_floor_and_no_obstacles_is_fine() -> None:
    world = parse_world("name: empty\nspawn: [0, 0, 1]\nwaypoints: [[1, 0, 1]]\n")
    assert world.floor_size is None and world.obstacles == ()


@pytest.mark.parametrize(
    ("old", "new", "line", "reason"),
    [
        # unknown keys, top-level and nested
        ("name: test", "name: test\ncolour: red", 2, "unknown key 'colour'"),
        (
            "size: [1, 1, 2], yaw: 30",
            "size: [1, 1, 2], yaw: 30, mass: 2",
            4,
            "boxes[0]: unknown key 'mass'",
        ),
        (
            "floor: {size: [20, 20]}",
            "floor: {size: [20, 20], friction: 1}",
            2,
            "floor: unknown key 'friction'",
        ),
        (
            "type: u-block, position: [0, -5]",
            "type: u-block, where: [0, -5]",
            10,
            "shapes[0]: unknown key 'where'",
        ),
        # negative and zero sizes
        ("size: [1, 1, 2]", "size: [1, -1, 2]", 4, "boxes[0].size[1]: must be > 0, got -1"),
        ("radius: 0.5", "radius: 0", 6, "cylinders[0].radius: must be > 0"),
        ("base: 2", "base: -2", 8, "pyramids[0].base: must be > 0"),
        ("floor: {size: [20, 20]}", "floor: {size: [20, 0]}", 2, "floor.size[1]: must be > 0"),
        # types and lengths
        ("center: [3, 0, 1]", "center: [3, 0]", 4, "boxes[0].center: expected 3 numbers, got 2"),
        ("center: [3, 0, 1]", "center: [3, zero, 1]", 4, "boxes[0].center[1]: expected a number"),
        ("center: [3, 0, 1]", "center: 3", 4, "boxes[0].center: expected a list"),
        ("yaw: 30", "yaw: yes", 4, "boxes[0].yaw: expected a number"),
        ("position: [0, -5]", "position: [0, -5, 1]", 10, "expected 2 numbers, got 3"),
        ("name: test", "name: [1, 2]", 1, "name: expected a non-empty string"),
        ("spawn: [0, 0, 1]", "spawn: [0, 0, .inf]", 11, "spawn[2]: must be finite"),
        (
            "boxes:\n  - {center: [3, 0, 1], size: [1, 1, 2], yaw: 30}\n",
            "boxes: {a: 1}\n",
            3,
            "boxes: expected a list",
        ),
        # unknown shape type
        ("type: u-block", "type: arch", 10, "unknown shape type 'arch'; known: pillar, t-block"),
        # spawn inside, touching, or near an obstacle or the floor
        ("spawn: [0, 0, 1]", "spawn: [3, 0, 1]", 11, "spawn (3, 0, 1) is inside boxes[0] (line 4)"),
        ("spawn: [0, 0, 1]", "spawn: [-2.4, 0, 1]", 11, "0.10 m from cylinders[0] (line 6)"),
        ("spawn: [0, 0, 1]", "spawn: [0, -5, 3.1]", 11, "shapes[0] (line 10)"),
        ("spawn: [0, 0, 1]", "spawn: [0, 0, 0.2]", 11, "0.20 m from the floor"),
        ("spawn: [0, 0, 1]", "spawn: [0, 0, -3]", 11, "below the floor"),
        # waypoints: none, or one inside an obstacle
        (
            "waypoints:\n  - [1, 1, 1]\n  - [2, 2, 2]",
            "waypoints: []",
            12,
            "a world needs at least one waypoint",
        ),
        ("[2, 2, 2]", "[3, 0, 1.5]", 14, "waypoints[1] (3, 0, 1.5) is inside boxes[0]"),
        # missing keys and duplicates
        ("spawn: [0, 0, 1]\n", "", 1, "missing key 'spawn'"),
        ("name: test\n", "", 1, "missing key 'name'"),
        ("spawn: [0, 0, 1]", "spawn: [0, 0, 1]\nspawn: [0, 0, 2]", 12, "duplicate key 'spawn'"),
        # not YAML at all
        ("name: test", "name: [test", 2, "not valid YAML"),
    ],
)
def test_rejections_name_file_line_and_reason(
    tmp_path: Path, old: str, new: str, line: int, reason: str
) -> None:
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(WorldError) as info:
        load_world_file(path)
    message = str(info.value)
    assert message.startswith(f"{path}:{line}: "), message
    assert reason in message
    assert "\n" not in message


def test_empty_and_non_mapping_files(tmp_path: Path) -> None:
    with pytest.raises(WorldError, match="the file is empty"):
        load_world_file(write(tmp_path, ""))
    with pytest.raises(WorldError, match=r"w\.yaml:1: expected a mapping, got a list"):
        load_world_file(write(tmp_path, "- 1\n- 2\n"))


def test_missing_file_and_unknown_name(tmp_path: Path) -> None:
    with pytest.raises(WorldError, match="no such world file"):
        load_world(tmp_path / "nope.yaml")
    with pytest.raises(WorldError) as info:
        load_world("no-such-world")
    for name in BUNDLED:
        assert name in str(info.value)


def test_round_trip(tmp_path: Path) -> None:
    world = World(
        "rt",
        obstacles=(
            Box((1.5, 0.25, 1.0), (1.0, 2.0, 2.0), 12.5),
            Cylinder((-3.0, 1.0, 2.0), 0.3, 4.0),
            Pyramid((0.0, 5.0, 0.0), 3.0, 2.5, 1.0 / 3.0),
        ),
        floor_size=(30.0, 20.0),
        spawn=(0.0, 0.0, 1.1),
        waypoints=((1.0, 2.0, 3.0), (0.1, 0.2, 0.3)),
    )
    assert parse_world(dump_world(world)) == world
    save_world(world, tmp_path / "rt.yaml")
    assert load_world(tmp_path / "rt.yaml") == world
    assert not list(tmp_path.glob("*.tmp"))


def test_check_world_for_worlds_built_in_code() -> None:
    check_world(World("ok", spawn=(0, 0, 1), waypoints=((1, 1, 1),)))
    with pytest.raises(WorldError, match="at least one waypoint"):
        check_world(World("none", spawn=(0, 0, 1)))
    with pytest.raises(WorldError, match=r"spawn .* is inside obstacle #0"):
        check_world(
            World(
                "in",
                obstacles=(Box((0, 0, 1), (1, 1, 1)),),
                spawn=(0, 0, 1),
                waypoints=((3, 3, 1),),
            )
        )


def test_bundled_worlds_are_the_seven() -> None:
    assert bundled_worlds() == BUNDLED


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_world_is_valid(name: str) -> None:
    world = load_world(name)
    assert world.name == name
    points = np.vstack([np.asarray(world.spawn)[None], world.waypoint_array()])
    clearance = world_distance(points, world)
    assert clearance[0] >= 0.5, "spawn"
    assert clearance[1:].min() >= 0.5, "waypoints"
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert steps.min() >= 2.0 and steps.max() <= 5.5
    # The floor lies under everything, and every wall reaches into it.
    assert world.floor_size is not None
    lo, hi = world_extent(world)
    assert -lo[0] <= 0.5 * world.floor_size[0] + 1e-9 and hi[0] <= 0.5 * world.floor_size[0]
    assert -lo[1] <= 0.5 * world.floor_size[1] + 1e-9 and hi[1] <= 0.5 * world.floor_size[1]
    walls = [o for o in world.obstacles if isinstance(o, Box) and o.size[2] >= 8.0]
    assert walls
    for w in walls:
        assert w.center[2] - 0.5 * w.size[2] == pytest.approx(-FLOOR_SINK_M)


@pytest.mark.parametrize(
    ("name", "length", "width"),
    [
        ("straight", 90.0, (2.5, 2.7)),
        ("twisty", 70.0, (2.5, 2.8)),
        ("y-path", None, (2.5, 2.8)),
        ("path-obstacles", 41.0, (3.7, 8.0)),
        ("y-path-obstacles", None, (5.6, 5.8)),
    ],
)
def test_passage_sizes_match_the_thesis(
    name: str, length: float | None, width: tuple[float, float]
) -> None:
    world = load_world(name)
    points = np.vstack([np.asarray(world.spawn)[None], world.waypoint_array()])
    route = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
    if length is not None:
        # The route runs 1.5 m inside each end of the passage and cuts its bends.
        assert length * 0.9 <= route + 3.0 <= length * 1.1
    # Along the route, the gap between the walls (twice the clearance at a waypoint on the
    # centreline, measured to the walls only) lies within the thesis' width range.
    walls = tuple(
        o
        for o in world.obstacles
        if isinstance(o, Box) and o.size[2] >= 8.0 and o.size[1] == pytest.approx(0.3)
    )
    from rmfcli.sim.clearance import signed_distance

    flat = points.copy()
    flat[:, 2] = 3.0
    gaps = 2.0 * signed_distance(flat, walls)
    # The median: the wall gap at a bend or beside a fork's junction is wider than the passage.
    assert width[0] - 1e-6 <= np.median(gaps) <= width[1] + 1e-6


@pytest.mark.slow
def test_make_worlds_is_up_to_date() -> None:
    """The bundled files are what scripts/make_worlds.py writes."""
    import runpy

    script = Path(__file__).resolve().parents[1] / "scripts" / "make_worlds.py"
    module = runpy.run_path(str(script), run_name="make_worlds")
    assert module["main"](["--check"]) == 0


# --- the CLI -------------------------------------------------------------------------------


def test_cli_lists_the_worlds() -> None:
    result = CliRunner().invoke(cli, ["worlds"])
    assert result.exit_code == 0, result.output
    for name in BUNDLED:
        assert name in result.output


def test_cli_show_plots(tmp_path: Path) -> None:
    png = tmp_path / "top.png"
    result = CliRunner().invoke(cli, ["worlds", "show", "field-shapes", "--plot", str(png)])
    assert result.exit_code == 0, result.output
    assert "field-shapes" in result.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert 1_000 < png.stat().st_size < 400_000


def test_cli_show_json(tmp_path: Path) -> None:
    import json

    path = write(tmp_path, GOOD)
    result = CliRunner().invoke(cli, ["worlds", "show", str(path), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["obstacles"] == {"box": 4, "cylinder": 1, "pyramid": 1}
    assert summary["waypoints"] == 2
    assert summary["route_length_m"] == pytest.approx(math.sqrt(2) + math.sqrt(3), abs=0.01)


@pytest.mark.parametrize(
    ("old", "new", "reason"),
    [
        ("name: test", "name: test\nbogus: 1", "unknown key 'bogus'"),
        ("size: [1, 1, 2]", "size: [1, -1, 2]", "must be > 0"),
        ("spawn: [0, 0, 1]", "spawn: [3, 0, 1]", "spawn (3, 0, 1) is inside"),
        ("waypoints:\n  - [1, 1, 1]\n  - [2, 2, 2]", "waypoints: []", "at least one waypoint"),
        ("type: u-block", "type: arch", "unknown shape type"),
    ],
)
def test_cli_show_bad_file_is_one_line_and_exit_2(
    tmp_path: Path, old: str, new: str, reason: str
) -> None:
    path = write(tmp_path, GOOD.replace(old, new, 1))
    result = CliRunner().invoke(cli, ["worlds", "show", str(path)])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"rmfcli: error: {path}:")
    assert reason in lines[0]
    assert "Traceback" not in result.output


def test_cli_show_unknown_name_lists_the_known() -> None:
    result = CliRunner().invoke(cli, ["worlds", "show", "atlantis"])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "unknown world 'atlantis'" in lines[0] and "straight" in lines[0]


def test_plot_with_trajectories(tmp_path: Path) -> None:
    from rmfcli.sim.world_plot import plot_world

    world = load_world("y-path")
    traj = np.column_stack([np.zeros(50), np.linspace(-10, 5, 50), np.full(50, 3.0)])
    out = plot_world(world, tmp_path / "t.png", trajectories=[traj], labels=["flown"])
    assert out.read_bytes()[:4] == b"\x89PNG"
