"""Triangle meshes and cylinders along any axis in worlds: ray casting, collision, clearance,
world files and their bad input."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from rmfcli.cli import cli
from rmfcli.errors import WorldError
from rmfcli.sim.clearance import cylinder_distance, mesh_distance, world_distance
from rmfcli.sim.env import RmfEnv
from rmfcli.sim.lidar import Lidar
from rmfcli.sim.mesh import box_mesh, cylinder_mesh
from rmfcli.sim.mesh_io import MAX_MESH_TRIANGLES, write_mesh_file
from rmfcli.sim.world import Box, Cylinder, MeshSolid, World
from rmfcli.sim.world_file import load_world, parse_world, save_world

BACKENDS = ["open3d", "pybullet"]


def mesh_of(box: Box) -> MeshSolid:
    v, t = box_mesh(box)
    return MeshSolid(v, t, "box")


def tube(length: float, half_width: float, half_height: float) -> MeshSolid:
    """A closed rectangular tunnel along x seen from inside: a box whose faces wind inward."""
    v, t = box_mesh(
        Box((0.5 * length, 0.0, half_height), (length, 2 * half_width, 2 * half_height))
    )
    return MeshSolid(v, t[:, ::-1], "tube")


@pytest.mark.parametrize("backend", BACKENDS)
def test_ranges_to_a_mesh_box_equal_those_to_the_primitive_box_to_1_cm(backend: str) -> None:
    box = Box((3.5, 0.5, 2.2), (1.0, 2.0, 1.6), yaw_deg=20.0)
    origin = np.array([0.0, 0.0, 2.0])
    ranges = []
    for obstacle in (box, mesh_of(box)):
        lidar = Lidar("os1-64", backend)
        lidar.set_world(World("w", obstacles=(obstacle,), floor_size=None))
        ranges.append(lidar.scan(origin, np.eye(3)))
        lidar.close()
    primitive, mesh = ranges
    hit = np.isfinite(primitive)
    assert hit.sum() > 200
    assert np.array_equal(hit, np.isfinite(mesh))
    np.testing.assert_allclose(mesh[hit], primitive[hit], atol=0.01)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_horizontal_pipe_is_seen_where_it_lies(backend: str) -> None:
    # A pipe along y, 2 m ahead, 0.3 m thick: the ray straight ahead meets it at 2 − 0.15 m.
    pipe = Cylinder((2.0, 0.0, 2.0), 0.15, 6.0, axis=(0.0, 1.0, 0.0))
    lidar = Lidar("os1-64", backend)
    lidar.set_world(World("w", obstacles=(pipe,), floor_size=None))
    ranges = lidar.scan(np.array([0.0, 0.0, 2.0]), np.eye(3))
    d = lidar.directions_body
    ahead = int(np.argmax(d @ np.array([1.0, 0.0, 0.0])))
    assert ranges[ahead] == pytest.approx(1.85, abs=0.01)
    # Above the pipe the rays pass: nothing at +20° elevation straight ahead.
    up = (np.abs(np.arctan2(d[:, 1], d[:, 0])) < 0.02) & (d[:, 2] > math.sin(math.radians(15)))
    assert up.any() and np.isinf(ranges[up]).all()
    lidar.close()


def test_cylinder_distance_along_any_axis_is_exact() -> None:
    axis = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    cyl = Cylinder((0.0, 0.0, 2.0), 0.5, 4.0, axis=(axis[0], axis[1], axis[2]))
    across = np.array([-1.0, 1.0, 0.0]) / math.sqrt(2.0)
    points = np.array(
        [
            [0.0, 0.0, 2.0] + 1.5 * across,  # 1 m off the surface, sideways
            [0.0, 0.0, 2.0] + 3.0 * axis,  # 1 m beyond the end cap
            [0.0, 0.0, 2.0] + 0.2 * across,  # inside, 0.3 m from the side
        ]
    )
    np.testing.assert_allclose(cylinder_distance(points, [cyl])[:, 0], [1.0, 1.0, -0.3], atol=1e-9)
    # The mesh built for ray casting agrees with the closed form to the polygon's error.
    v, t = cylinder_mesh(cyl)
    np.testing.assert_allclose(
        mesh_distance(points[:2], [MeshSolid(v, t)])[:, 0], [1.0, 1.0], atol=2e-3
    )


def test_mesh_distance_is_signed_by_the_winding() -> None:
    box = Box((0.0, 0.0, 1.0), (2.0, 2.0, 2.0))
    inside_rock = np.array([[0.0, 0.0, 1.2], [3.0, 0.0, 1.0]])
    # A closed mesh bounds a solid: negative inside, positive outside — like the primitive.
    np.testing.assert_allclose(
        mesh_distance(inside_rock, [mesh_of(box)])[:, 0], [-0.8, 2.0], atol=1e-5
    )
    # A tunnel's surface winds inward: the passage is free, the rock beyond it is not.
    t = tube(10.0, 1.0, 1.0)
    d = world_distance(np.array([[5.0, 0.0, 1.0], [5.0, 1.5, 1.0]]), World("t", (t,), None))
    np.testing.assert_allclose(d, [1.0, -0.5], atol=1e-5)


def test_a_collision_with_a_mesh_ends_the_episode() -> None:
    world = World(
        "tube", (tube(12.0, 1.2, 1.5),), None, spawn=(2.0, 0.0, 1.5), waypoints=((10.0, 0.0, 1.5),)
    )
    env = RmfEnv(world=world)
    env.reset(seed=0)
    info: dict = {}
    for _ in range(100):  # full sideways: the wall at y = 1.2 m
        _, _, terminated, truncated, info = env.step(np.array([0.0, 1.0, 0.0], dtype=np.float32))
        if terminated or truncated:
            break
    assert info["collision"] and terminated
    assert 1.0 < info["position"][1] < 1.1  # the wall less half the RMF's width
    env.close()


def test_a_reshuffled_mesh_world_does_not_keep_old_shapes() -> None:
    import pybullet as pb

    from rmfcli.sim.physics import PhysicsWorld
    from rmfcli.sim.vehicle import VehicleParams

    physics = PhysicsWorld(VehicleParams())
    for i in range(5):
        physics.set_world(World("t", (tube(10.0 + i, 1.0, 1.0),), None))
    bodies = pb.getNumBodies(physicsClientId=physics.client)
    assert bodies == 2  # the RMF and the last tunnel
    physics.close()


def test_world_file_meshes_round_trip_through_ply(tmp_path: Path) -> None:
    rock = mesh_of(Box((4.0, 1.0, 1.0), (1.0, 1.0, 1.0), 30.0))
    world = World(
        "m",
        (rock, Cylinder((0.0, 3.0, 1.0), 0.1, 4.0, axis=(1.0, 0.0, 0.0))),
        (20.0, 20.0),
        spawn=(0.0, 0.0, 1.0),
        waypoints=((6.0, 0.0, 1.0),),
    )
    written = save_world(world, tmp_path / "m.yaml")
    assert [p.name for p in written] == ["m.ply", "m.yaml"]
    back = load_world(tmp_path / "m.yaml")
    assert set(back.obstacles) == set(world.obstacles)


def test_a_mesh_file_is_placed_by_its_pose(tmp_path: Path) -> None:
    v, t = box_mesh(Box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)))
    write_mesh_file(tmp_path / "cube.ply", v, t)
    text = (
        "name: posed\nmeshes:\n  - {file: cube.ply, position: [3, 0, 1], rpy: [0, 0, 45], scale: 2}\n"
        "spawn: [0, 0, 1]\nwaypoints: [[0, 3, 1]]\n"
    )
    (tmp_path / "w.yaml").write_text(text)
    mesh = load_world(tmp_path / "w.yaml").obstacles[0]
    assert isinstance(mesh, MeshSolid)
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    np.testing.assert_allclose(hi - lo, [2 * math.sqrt(2), 2 * math.sqrt(2), 2.0], atol=1e-9)
    np.testing.assert_allclose(0.5 * (lo + hi), [3.0, 0.0, 1.0], atol=1e-9)


def test_a_spawn_too_near_a_mesh_is_refused() -> None:
    text = (
        "name: near\nmeshes:\n  - {vertices: [[0,0,0],[1,0,0],[0,1,0],[0,0,1]], "
        "faces: [[0,2,1],[0,1,3],[0,3,2],[1,2,3]], position: [2, 0, 0]}\n"
        "spawn: [1.9, 0.2, 0.2]\nwaypoints: [[0, 3, 1]]\n"
    )
    with pytest.raises(WorldError, match=r"spawn .* from meshes\[0\]"):
        parse_world(text, "near.yaml")


def _huge_ply(path: Path) -> None:
    n = MAX_MESH_TRIANGLES + 1
    v = np.random.default_rng(0).random((3, 3))
    write_mesh_file(path, v, np.zeros((n, 3), dtype=np.int32))


BAD_MESHES = {
    "missing": (None, "no such mesh file"),
    "empty": (lambda p: p.write_bytes(b""), "not a PLY mesh file"),
    "text": (lambda p: p.write_text("hello, I am no mesh\n"), "not a PLY mesh file"),
    "no-faces": (
        lambda p: write_mesh_file(p, np.zeros((3, 3)), np.zeros((0, 3), dtype=np.int32)),
        "no triangles",
    ),
    "nan": (
        lambda p: write_mesh_file(
            p, np.array([[0, 0, 0], [1, 0, math.nan], [0, 1, 0]]), np.array([[0, 1, 2]])
        ),
        "non-finite",
    ),
    "huge": (
        lambda p: write_mesh_file(
            p, np.array([[0, 0, 0], [1e7, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]])
        ),
        "beyond the 1000 m",
    ),
    "too-many-faces": (_huge_ply, "over the limit"),
}


@pytest.mark.parametrize("case", sorted(BAD_MESHES))
def test_bad_mesh_input_is_one_line_naming_the_file_and_exit_2(tmp_path: Path, case: str) -> None:
    make, reason = BAD_MESHES[case]
    if make is not None:
        make(tmp_path / "rock.ply")
    (tmp_path / "w.yaml").write_text(
        "name: bad\nmeshes:\n  - {file: rock.ply}\nspawn: [0, 0, 1]\nwaypoints: [[0, 3, 1]]\n"
    )
    result = CliRunner().invoke(cli, ["worlds", "show", str(tmp_path / "w.yaml")])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "rock.ply" in lines[0] and reason in lines[0]
    assert "Traceback" not in result.output


HOSTILE = {
    "alias": ("b: &a {center: [0, 0, 1], size: [1, 1, 1]}\nboxes: [*a, *a]\n", "aliases"),
    "deep": ("boxes: " + "[" * 500 + "]" * 500 + "\n", "nested deeper"),
    "digits": ("boxes: [{center: [0, 0, 1], size: [" + "9" * 5000 + ", 1, 1]}]\n", "usable"),
    "far": ("boxes: [{center: [1.0e+308, 0, 1], size: [1, 1, 1]}]\n", "beyond the 1000 m"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_yaml_is_one_line_and_exit_2(tmp_path: Path, case: str) -> None:
    body, reason = HOSTILE[case]
    path = tmp_path / "w.yaml"
    path.write_text(f"name: hostile\n{body}spawn: [5, 5, 1]\nwaypoints: [[6, 6, 1]]\n")
    result = CliRunner().invoke(cli, ["worlds", "show", str(path)])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and reason in lines[0], result.stderr


def test_e_notation_is_a_number() -> None:
    world = parse_world(
        "name: e\nboxes: [{center: [0, 0, 1e0], size: [5e-1, 1E0, 2.5e+0]}]\n"
        "spawn: [3, 3, 1]\nwaypoints: [[4, 4, 1]]\n"
    )
    assert world.obstacles == (Box((0.0, 0.0, 1.0), (0.5, 1.0, 2.5)),)
