"""Generated confined worlds: deterministic, valid, watertight rock wound towards the air,
planner-like waypoints, the ``worlds generate`` command, and the voxel mesher underneath."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from rmfcli.cli import cli
from rmfcli.errors import ConfigError
from rmfcli.sim import voxel_mesh
from rmfcli.sim.clearance import world_distance
from rmfcli.sim.generate import (
    KINDS,
    WAYPOINT_CLEARANCE_M,
    WAYPOINT_SPACING_M,
    GeneratedWorld,
    generate,
    generate_world,
)
from rmfcli.sim.mesh import world_extent
from rmfcli.sim.world import Box, Cylinder, MeshSolid
from rmfcli.sim.world_file import check_world, load_world

DIFFICULTIES = (0.0, 0.5, 1.0)
CASES = [(kind, d) for kind in KINDS for d in DIFFICULTIES]
SEED = 7

_CACHE: dict[tuple[str, float], GeneratedWorld] = {}


def generated(kind: str, difficulty: float) -> GeneratedWorld:
    """One generated world per case, shared by the tests (generation is the slow part)."""
    if (kind, difficulty) not in _CACHE:
        _CACHE[kind, difficulty] = generate(kind, SEED, difficulty)
    return _CACHE[kind, difficulty]


def edge_counts(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(undirected edge use counts, directed edges) of (T, 3) triangles."""
    directed = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    _, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    return counts, directed


def assert_closed_and_consistent(triangles: np.ndarray) -> None:
    counts, directed = edge_counts(triangles)
    assert set(np.unique(counts).tolist()) == {2}, "every edge is shared by exactly two triangles"
    # Consistent winding: each directed edge once, so its twin runs the other way.
    assert len(np.unique(directed, axis=0)) == len(directed)


def signed_volume(vertices: np.ndarray, triangles: np.ndarray) -> float:
    v = vertices[triangles]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def fibonacci_directions(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    phi = np.arccos(1.0 - 2.0 * i / n)
    theta = math.pi * (1.0 + 5.0**0.5) * i
    return np.column_stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)])


# --- the generator --------------------------------------------------------------------------


@pytest.mark.parametrize(("kind", "difficulty"), CASES)
def test_same_inputs_same_world(kind: str, difficulty: float) -> None:
    again = generate_world(kind, SEED, difficulty)
    assert again == generated(kind, difficulty).world
    assert again.name == f"{kind}-{SEED}-d{difficulty:g}"


def test_other_seed_other_world() -> None:
    assert generate_world("tunnel", SEED + 1, 0.5) != generated("tunnel", 0.5).world


@pytest.mark.parametrize(("kind", "difficulty"), CASES)
def test_world_is_valid(kind: str, difficulty: float) -> None:
    g = generated(kind, difficulty)
    w = g.world
    check_world(w)
    assert w.floor_size is None
    assert w.obstacles[-1] is g.rock
    points = np.vstack([w.spawn, w.waypoint_array()])
    assert world_distance(points, w).min() >= WAYPOINT_CLEARANCE_M
    # Far outside the carved passages is rock.
    lo, _ = world_extent(w)
    assert world_distance(lo - 5.0, w)[0] < 0.0
    assert len(g.rock.triangles) <= 150_000


@pytest.mark.parametrize(("kind", "difficulty"), CASES)
def test_rock_is_watertight_and_faces_the_air(kind: str, difficulty: float) -> None:
    import open3d as o3d

    rock = generated(kind, difficulty).rock
    assert_closed_and_consistent(rock.triangles)
    assert signed_volume(rock.vertices, rock.triangles) < 0.0  # it bounds air, not rock
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(rock.vertices.astype(np.float32)),
        o3d.core.Tensor.from_numpy(rock.triangles.astype(np.uint32)),
    )
    w = generated(kind, difficulty).world
    origins = np.vstack([w.spawn, w.waypoint_array()])
    dirs = fibonacci_directions(200)
    rays = np.concatenate(
        [np.repeat(origins, len(dirs), axis=0), np.tile(dirs, (len(origins), 1))], axis=1
    )
    hit = scene.cast_rays(o3d.core.Tensor.from_numpy(rays.astype(np.float32)))
    t_hit = hit["t_hit"].numpy()
    assert np.isfinite(t_hit).all(), "no ray leaves the rock: the ends are closed"
    facing = np.einsum("ij,ij->i", hit["primitive_normals"].numpy(), rays[:, 3:])
    assert (facing < 0.0).all(), "every face seen from the air has its normal towards it"


@pytest.mark.parametrize(("kind", "difficulty"), CASES)
def test_waypoints_are_sparse_along_the_route(kind: str, difficulty: float) -> None:
    g = generated(kind, difficulty)
    legs = np.diff(g.route_s)
    lo, hi = WAYPOINT_SPACING_M
    assert g.route_s[0] <= 6.0, "the spawn is at the route's start"
    assert (legs[:-1] >= lo - 1e-9).all() and (legs <= hi + 1e-9).all()
    assert legs[-1] > 0.0
    # Straight legs are at most the arc between them plus the candidates' side offsets.
    pts = np.vstack([g.world.spawn, g.world.waypoint_array()])
    chords = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert (chords <= legs + 0.9).all()
    route_len = np.linalg.norm(np.diff(g.route, axis=0), axis=1).sum()
    assert g.route_s[-1] >= route_len - 2.0, "the goal is at the route's end"


def test_kinds_have_their_shape() -> None:
    tunnel = generated("tunnel", 0.0)
    assert 30.0 - 1e-6 <= tunnel.route_s[-1] <= 61.0
    mine = generated("mine", 0.0)
    assert mine.layout.pillars and len(mine.layout.chambers) == 2
    lo, hi = world_extent(mine.world)
    assert 25.0 <= max(hi[:2] - lo[:2]) <= 60.0
    shaft = generated("shaft", 0.0)
    z = shaft.world.waypoint_array()[:, 2]
    assert z.max() - shaft.world.spawn[2] >= 6.0, "the route climbs a raise"


def test_clutter_grows_with_difficulty() -> None:
    for kind in KINDS:
        assert len(generated(kind, 0.0).world.obstacles) == 1  # the rock alone
        assert not generated(kind, 0.0).layout.pillars or kind == "mine"
    hard = sum(len(generated(k, 1.0).world.obstacles) for k in KINDS)
    medium = sum(len(generated(k, 0.5).world.obstacles) for k in KINDS)
    assert hard > medium > 3
    kinds = {name for k in KINDS for name, n in generated(k, 1.0).clutter.items() if n > 0}
    assert {"block", "prop", "cable", "pipe", "hanging_rock", "doorway"} <= kinds
    cylinders = [
        o for k in KINDS for o in generated(k, 1.0).world.obstacles if isinstance(o, Cylinder)
    ]
    assert any(not c.vertical for c in cylinders), "pipes and cables lie along an axis"


def test_doorway_openings_are_wide_enough() -> None:
    # A doorway is three boxes of one wall (same yaw and thickness): two sides and a lintel.
    for kind in KINDS:
        for d in DIFFICULTIES:
            boxes = [o for o in generated(kind, d).world.obstacles if isinstance(o, Box)]
            walls: dict[tuple[float, float], list[Box]] = {}
            for b in boxes:
                walls.setdefault((b.yaw_deg, b.size[0]), []).append(b)
            for parts in walls.values():
                if len(parts) != 3:
                    continue
                lintel = max(parts, key=lambda b: b.center[2] - 0.5 * b.size[2])
                sides = [b for b in parts if b is not lintel]
                yaw = math.radians(lintel.yaw_deg)
                across = np.array([-math.sin(yaw), math.cos(yaw)])
                u = [float(np.dot(b.center[:2], across)) for b in sides]
                inner = [
                    uc - 0.5 * b.size[1] * np.sign(uc - np.mean(u))
                    for uc, b in zip(u, sides, strict=True)
                ]
                assert abs(inner[0] - inner[1]) >= 1.3 - 1e-6
                assert (
                    lintel.center[2]
                    - 0.5 * lintel.size[2]
                    - (min(b.center[2] - 0.5 * b.size[2] for b in sides) + 0.5)
                    >= 1.6 - 1e-6
                )


def test_bad_arguments_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="unknown world kind 'cave'"):
        generate_world("cave", 1, 0.5)
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ConfigError, match="difficulty"):
            generate_world("tunnel", 1, bad)


# --- the command ----------------------------------------------------------------------------


def test_cli_writes_a_world_that_loads_back_equal(tmp_path: Path) -> None:
    out = tmp_path / "t.yaml"
    png = tmp_path / "t.png"
    result = CliRunner().invoke(
        cli,
        [
            "worlds",
            "generate",
            "tunnel",
            "--seed",
            str(SEED),
            "--difficulty",
            "0.5",
            "-o",
            str(out),
            "--plot",
            str(png),
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "t.ply").is_file()
    assert png.read_bytes()[:4] == b"\x89PNG"
    loaded = load_world(out)
    assert loaded == generated("tunnel", 0.5).world
    assert "rmfcli worlds generate tunnel --seed 7" in out.read_text(encoding="utf-8")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["cave", "--seed", "1", "-o", "w.yaml"], "unknown world kind 'cave'"),
        (["mine", "--seed", "1", "--difficulty", "1.5", "-o", "w.yaml"], "difficulty"),
        (["mine", "--seed", "1", "--difficulty", "nan", "-o", "w.yaml"], "difficulty"),
        (["mine", "--seed", "9" * 5000, "-o", "w.yaml"], "seed"),
        (["shaft", "--seed", "1", "-o", "w.txt"], "must end in .yaml"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: list[str], message: str
) -> None:
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(cli, ["worlds", "generate", *args])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]
    assert not any(tmp_path.iterdir()), "nothing is written"


def test_plot_draws_rock_and_axis_cylinders() -> None:
    from rmfcli.sim.world_plot import footprint, is_cavity, side_outline, top_height

    assert is_cavity(generated("shaft", 1.0).rock)  # drawn as air in rock (plotted by the CLI test)
    pipe = Cylinder((0.0, 0.0, 1.0), 0.1, 2.0, (1.0, 0.0, 0.0))
    fp = footprint(pipe)
    assert np.allclose(fp.min(axis=0), [-1.0, -0.1], atol=0.01)
    assert np.allclose(fp.max(axis=0), [1.0, 0.1], atol=0.01)
    assert top_height(pipe) == pytest.approx(1.1)
    side = side_outline(pipe, axis=0)
    assert np.allclose(side.max(axis=0), [1.0, 1.1], atol=0.01)


# --- the voxel mesher -----------------------------------------------------------------------


def test_pinched_blocks_are_non_manifold() -> None:
    table = voxel_mesh.non_manifold_blocks()
    assert not table[0] and not table[255]
    assert not table[0b00000001] and not table[0b00000011]  # one cell, two side by side
    assert table[0b00001001]  # two cells sharing only an edge
    assert table[0b10000001]  # two cells sharing only a corner
    assert table[0b11110110]  # the same pinch, seen from the rock


def test_one_free_cell_is_a_closed_inward_cube() -> None:
    free = np.zeros((3, 3, 3), dtype=bool)
    free[1, 1, 1] = True
    v, t = voxel_mesh.surface_mesh(free, (0.0, 0.0, 0.0), 0.5, smoothing_iterations=0)
    assert len(v) == 8 and len(t) == 12
    assert_closed_and_consistent(t)
    assert signed_volume(v, t) == pytest.approx(-0.125)


def test_make_manifold_removes_a_pinch() -> None:
    free = np.zeros((6, 6, 6), dtype=bool)
    free[1:3, 1:3, 1:3] = True
    free[3:5, 3:5, 3:5] = True  # touches the first cube at one corner only
    fixed = voxel_mesh.make_manifold(free, (1, 1, 1))
    assert not voxel_mesh.non_manifold_blocks()[voxel_mesh.block_codes(fixed)].any()
    assert fixed[1, 1, 1] and not fixed[4, 4, 4]  # the unconnected cube is rock now
    _, t = voxel_mesh.surface_mesh(fixed, (0.0, 0.0, 0.0), 1.0)
    assert_closed_and_consistent(t)


def test_surface_nets_follow_the_field() -> None:
    # A sphere of radius 2 m carved from a field that is the distance over 2 (air below 1).
    n, cell = 16, 0.5
    c = (np.arange(n) + 0.5) * cell - 4.0
    x, y, z = np.meshgrid(c, c, c, indexing="ij")
    field = np.sqrt(x**2 + y**2 + z**2) / 2.0
    free = voxel_mesh.make_manifold(field < 1.0, (8, 8, 8))
    v, t = voxel_mesh.surface_mesh(free, (-4.0, -4.0, -4.0), cell, 0, field)
    r = np.linalg.norm(v, axis=1)
    assert np.abs(r - 2.0).max() < 0.1 * cell + 0.05
    assert_closed_and_consistent(t)


def test_value_noise_is_bounded_and_smooth() -> None:
    noise = voxel_mesh.value_noise((40, 30, 20), 0.25, 2.0, np.random.default_rng(0))
    assert noise.shape == (40, 30, 20)
    assert noise.min() >= -1.0 and noise.max() <= 1.0
    assert np.abs(np.diff(noise, axis=0)).max() < 0.5  # 2 m lattice, 0.25 m cells


def test_rock_mesh_is_a_meshsolid_with_a_content_hash() -> None:
    rock = generated("tunnel", 0.0).rock
    assert isinstance(rock, MeshSolid)
    assert hash(rock) == hash(generate("tunnel", SEED, 0.0).rock)
