"""``rmfcli map`` and ``rmfcli.mapping``: voxel maps of recordings as mesh worlds.

Hand-made cases for the mesh (one voxel, two voxels, a floor), a box room scanned by ray
casting for the fidelity and the world file, the CLI on tiny bags, the bundled flight once
(slow) and the real VLP-16 room (skipped where ../shared/data/real is absent).
"""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from pathlib import Path

import bag_fixtures as fx
import numpy as np
import pytest
from click.testing import CliRunner

from rmfcli import mapping
from rmfcli.cli import cli
from rmfcli.commands import options as opt
from rmfcli.errors import BagError, ConfigError
from rmfcli.geometry import make_transform, quaternion_from_euler
from rmfcli.polyline import waypoints_along
from rmfcli.replay import Recording, SorMasks
from rmfcli.sim.clearance import RMF_CLEARANCE_M, mesh_distance
from rmfcli.sim.world import MeshSolid
from rmfcli.sim.world_file import load_world

# The inside of a box room, metres, {w}: the scans below are cast against it.
ROOM_LO = np.array([-3.0, -2.0, -1.0])
ROOM_HI = np.array([3.0, 2.0, 1.5])


@pytest.fixture(autouse=True)
def _private_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RMFCLI_DATA_DIR", str(tmp_path / "cache"))


def room_mesh() -> tuple[np.ndarray, np.ndarray]:
    """The room's six walls as 12 triangles (ray casting ignores the winding)."""
    corners = np.array(
        [[ROOM_HI[k] if (i >> k) & 1 else ROOM_LO[k] for k in range(3)] for i in range(8)]
    )
    quads = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
    tris = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return corners, np.array(tris)


def room_scan(T_world_sensor: np.ndarray) -> np.ndarray:
    """(N, 3) float32, sensor frame: an os1-64 scan of the room from ``T_world_sensor``."""
    from rmfcli.sim.lidar_profiles import get_profile
    from rmfcli.sim.raycast import MeshRaycaster

    dirs = get_profile("os1-64").directions_body()
    R, t = T_world_sensor[:3, :3], T_world_sensor[:3, 3]
    hit = MeshRaycaster(*room_mesh()).cast(np.broadcast_to(t, dirs.shape), dirs @ R.T)
    ok = np.isfinite(hit)
    return (dirs[ok] * hit[ok, None]).astype(np.float32)


def pose(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    return make_transform(quaternion_from_euler(0.0, 0.0, yaw), (x, y, z))


def recording(clouds: list[np.ndarray], poses: list[np.ndarray], static: bool = False) -> Recording:
    return Recording(
        source="test.bag",
        cloud_topic="/points",
        stamps_ns=np.arange(len(clouds), dtype=np.int64) * 100_000_000,
        clouds=[np.asarray(c, dtype=np.float32).reshape(-1, 3) for c in clouds],
        T_world_sensor=np.stack(poses),
        static=static,
        pose_source="none" if static else "test",
        world_frame=None if static else "world",
        planner_path=None,
        path_topic=None,
        warnings=[],
        note=None,
    )


def room_recording() -> Recording:
    poses = [pose(0, 0, 0), pose(0.8, 0.3, 0.1, 0.4), pose(1.6, -0.2, 0.0, -0.3), pose(-1, 0, 0)]
    return recording([room_scan(T) for T in poses], poses)


def one_map(points: list[list[float]], voxel: float = 0.1) -> mapping.VoxelMap:
    rec = recording([np.array(points)], [np.eye(4)])
    return mapping.build_map(rec, SorMasks(rec, None), voxel)


def closed(triangles: np.ndarray) -> bool:
    """Every directed edge as often as its reverse: a closed, consistently wound surface (an
    edge where two voxels touch is met by four triangles, two each way)."""
    directed = Counter(
        (int(a), int(b)) for t in triangles for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))
    )
    return all(directed.get((b, a)) == n for (a, b), n in directed.items())


# -- the mesh -----------------------------------------------------------------------------------


def test_one_voxel_is_a_closed_cube_wound_outward() -> None:
    vmap = one_map([[1.05, 2.05, -0.95]])
    assert vmap.voxels == 1 and vmap.indices.tolist() == [[10, 20, -10]]
    np.testing.assert_allclose(vmap.centres[0], [1.05, 2.05, -0.95], atol=1e-12)
    mesh = vmap.mesh(fit=False)
    assert mesh.vertices.shape == (8, 3) and mesh.triangles.shape == (12, 3)
    assert closed(mesh.triangles)
    np.testing.assert_allclose(mesh.vertices.min(0), [1.0, 2.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(mesh.vertices.max(0), [1.1, 2.1, -0.9], atol=1e-12)
    v = mesh.vertices[mesh.triangles]
    normal = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    out = v.mean(axis=1) - vmap.centres[0]
    assert (np.einsum("tk,tk->t", normal, out) > 0).all()  # normals into the air
    solid = MeshSolid(mesh.vertices, mesh.triangles)
    d = mesh_distance([[1.05, 2.05, -0.95], [1.05, 2.05, 0.1]], [solid])[:, 0]
    np.testing.assert_allclose(d, [-0.05, 1.0], atol=1e-6)


def test_neighbours_share_no_face_and_the_union_stays_closed() -> None:
    vmap = one_map([[0.05, 0.05, 0.05], [0.15, 0.05, 0.05], [0.25, 0.15, 0.05]])
    mesh = vmap.mesh(fit=False)
    # Two face neighbours (10 squares) and one voxel touching them along an edge (6).
    assert len(mesh.triangles) == 2 * (10 + 6)
    assert closed(mesh.triangles)


def test_scans_accumulate_through_their_poses_and_batches_merge_alike(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    T1 = pose(0.0, 0.0, 0.0)
    T2 = pose(1.0, 0.0, 0.0, math.pi / 2)  # the second scan's x is the world's y
    a = [[2.03, 0.02, 0.01], [0.5, 0.5, 0.5]]
    b = [[0.04, -1.05, 0.03]]  # → world (2.05, 0.04, 0.03): the voxel of a[0]
    rec = recording([np.array(a), np.array(b)], [T1, T2])
    vmap = mapping.build_map(rec, SorMasks(rec, None), 0.1)
    assert (vmap.scans, vmap.points, vmap.voxels) == (2, 3, 2)
    row = int(np.flatnonzero((vmap.indices == [20, 0, 0]).all(axis=1))[0])
    assert vmap.counts[row] == 2
    np.testing.assert_allclose(vmap.centroids[row], [2.04, 0.03, 0.02], atol=1e-6)
    np.testing.assert_allclose(vmap.extent_min[row], [2.03, 0.02, 0.01], atol=1e-6)
    np.testing.assert_allclose(vmap.extent_max[row], [2.05, 0.04, 0.03], atol=1e-6)
    monkeypatch.setattr(mapping, "_MERGE_AT", 1)
    again = mapping.build_map(rec, SorMasks(rec, None), 0.1)
    np.testing.assert_array_equal(again.indices, vmap.indices)
    np.testing.assert_array_equal(again.counts, vmap.counts)
    np.testing.assert_allclose(again.centroids, vmap.centroids)


def test_the_fit_brings_a_floor_down_to_its_points_and_never_turns_a_face() -> None:
    xy = np.stack(np.meshgrid(np.arange(-1, 1, 0.02), np.arange(-1, 1, 0.02)), -1).reshape(-1, 2)
    floor = np.column_stack([xy, np.full(len(xy), -0.98)])  # in the voxel layer [−1, −0.9)
    vmap = one_map(floor.tolist())
    plain, fitted = vmap.mesh(fit=False), vmap.mesh()
    np.testing.assert_array_equal(plain.triangles, fitted.triangles)
    top = np.isclose(plain.vertices[:, 2], -0.9)
    inner = top & (np.abs(plain.vertices[:, :2]) < 0.95).all(axis=1)
    rim = top & ~inner
    # Down to the points inside the patch; on its rim no more than FIT_REACH of a voxel.
    np.testing.assert_allclose(fitted.vertices[inner, 2], -0.98, atol=1e-9)
    np.testing.assert_allclose(fitted.vertices[rim, 2], -0.9 - mapping.FIT_REACH * 0.1)
    from rmfcli.sim.raycast import MeshRaycaster

    t = MeshRaycaster(fitted.vertices, fitted.triangles).cast(
        np.array([[0.33, 0.41, 0.0]]), np.array([[0.0, 0.0, -1.0]])
    )
    assert t[0] == pytest.approx(0.98, abs=1e-5)
    # Points spread over many voxels: the fitted triangles all face as their squares do.
    rng = np.random.default_rng(0)
    cloud = rng.uniform(-0.5, 0.5, (3000, 3)) * [1.0, 1.0, 0.1]
    cloud[:1000] = rng.uniform(-0.5, 0.5, (1000, 3))
    vmap = one_map(cloud.tolist())
    plain, fitted = vmap.mesh(fit=False), vmap.mesh()

    def normals(m: mapping.MapMesh) -> np.ndarray:
        v = m.vertices[m.triangles]
        return np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])

    assert (np.einsum("tk,tk->t", normals(plain), normals(fitted)) > 0).all()
    assert closed(fitted.triangles)


def test_too_many_triangles_are_met_with_larger_voxels() -> None:
    rng = np.random.default_rng(1)
    vmap = one_map(rng.uniform(-1, 1, (2000, 3)).tolist())
    full = vmap.mesh()
    small = vmap.mesh(max_triangles=len(full.triangles) // 3)
    assert full.voxel_m == 0.1 and small.voxel_m in (0.2, 0.4)
    assert len(small.triangles) <= len(full.triangles) // 3
    assert small.voxels < full.voxels


def test_voxels_near_the_points_to_keep_clear_are_left_out() -> None:
    vmap = one_map([[0.12, 0.0, 0.0], [0.0, 0.4, 0.0], [2.0, 0.0, 0.0]])
    mesh = vmap.mesh(clear_of=[[0.0, 0.0, 0.0]])
    assert mesh.cleared == 1 and mesh.voxels == 2
    d = mesh_distance([[0.0, 0.0, 0.0]], [MeshSolid(mesh.vertices, mesh.triangles)])
    assert d[0, 0] >= RMF_CLEARANCE_M
    with pytest.raises(ConfigError, match="no voxel to mesh left clear"):
        one_map([[0.1, 0.0, 0.0]]).mesh(clear_of=[[0.0, 0.0, 0.0]])


# -- building: what is refused, what is said ------------------------------------------------------


@pytest.mark.parametrize("voxel", [0.0, -0.1, 1e-4, 11.0, math.nan, math.inf])
def test_voxel_sizes_without_physical_sense_are_refused(voxel: float) -> None:
    with pytest.raises(ConfigError, match="--voxel must be a number of metres in"):
        one_map([[1.0, 0.0, 0.0]], voxel)


def test_the_cli_voxel_limits_are_the_library_s() -> None:
    assert (opt.MIN_VOXEL_M, opt.MAX_VOXEL_M) == (
        mapping.MIN_VOXEL_M,
        mapping.MAX_VOXEL_M,
    )


def test_no_point_far_points_and_a_far_first_pose() -> None:
    rec = recording([np.zeros((0, 3))], [np.eye(4)])
    with pytest.raises(BagError, match="no scan holds a point"):
        mapping.build_map(rec, SorMasks(rec, None))
    vmap = one_map([[1.0, 0.0, 0.0], [2000.0, 0.0, 0.0]])
    assert vmap.points == 1 and vmap.points_dropped == 1
    assert any("beyond the 1000 m" in w for w in vmap.warnings)
    far = recording([np.ones((1, 3))], [pose(5000.0, 0, 0)])
    with pytest.raises(BagError, match="5,000 m from the origin"):
        mapping.build_map(far, SorMasks(far, None))


def test_a_static_recording_says_it_maps_one_place_and_hovers() -> None:
    T = np.eye(4)
    rec = recording([room_scan(T), room_scan(T)], [T, T], static=True)
    vmap = mapping.build_map(rec, SorMasks(rec, None))
    assert vmap.static and not vmap.moves
    assert len(vmap.warnings) == 1 and "only what the sensor saw from one place" in vmap.warnings[0]
    spawn, waypoints = mapping.default_route(vmap)
    np.testing.assert_array_equal(spawn, [0, 0, 0])
    np.testing.assert_array_equal(waypoints, [[0, 0, 0]])


# -- fidelity and the world file --------------------------------------------------------------------


@pytest.fixture(scope="module")
def room() -> tuple[Recording, mapping.VoxelMap, mapping.MapMesh]:
    rec = room_recording()
    vmap = mapping.build_map(rec, SorMasks(rec, None), 0.1)
    spawn, waypoints = mapping.default_route(vmap)
    return rec, vmap, vmap.mesh(clear_of=np.vstack([spawn[None], waypoints]))


def test_the_room_simulated_in_its_map_is_the_recorded_room(room: tuple) -> None:
    rec, _, mesh = room
    f = mapping.map_fidelity(rec, SorMasks(rec, None), mesh.vertices, mesh.triangles, 0.1)
    assert f["scans"] == 4 and f["points"] == sum(len(c) for c in rec.clouds)
    assert f["share_within_voxel"] >= 0.98 and f["miss_share"] <= 0.002
    assert f["range_error_m"]["median"] <= 0.01 and f["range_error_m"]["p95"] <= 0.1
    every = mapping.map_fidelity(rec, SorMasks(rec, None), mesh.vertices, mesh.triangles, 0.1, 3)
    assert every["scans"] == 2 and every["every"] == 3
    # A map one metre off is not the room.
    off = mapping.map_fidelity(
        rec, SorMasks(rec, None), mesh.vertices + np.array([1.0, 0, 0]), mesh.triangles, 0.1
    )
    assert off["share_within_voxel"] < 0.7


def test_the_world_file_loads_back_with_its_mesh_spawn_and_waypoints(
    room: tuple, tmp_path: Path
) -> None:
    rec, vmap, mesh = room
    out = tmp_path / "room.yaml"
    files = mapping.write_map(vmap, out)
    assert files == [out, tmp_path / "room.ply", tmp_path / "room.points.ply"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in files)
    world = load_world(out)
    (solid,) = world.obstacles
    assert isinstance(solid, MeshSolid)
    np.testing.assert_array_equal(solid.vertices, mesh.vertices)
    np.testing.assert_array_equal(solid.triangles, mesh.triangles)
    np.testing.assert_allclose(world.spawn, rec.sensor_positions[0], atol=1e-4)
    np.testing.assert_allclose(
        world.waypoint_array(), waypoints_along(rec.sensor_positions, 3.0), atol=1e-4
    )
    import open3d as o3d

    cloud = np.asarray(o3d.io.read_point_cloud(tmp_path / "room.points.ply").points)
    np.testing.assert_allclose(cloud, vmap.centroids, atol=1e-5)


def test_a_world_that_would_not_load_is_not_written(room: tuple, tmp_path: Path) -> None:
    from rmfcli.errors import WorldError

    _, vmap, mesh = room
    # A waypoint inside the wall, with the mesh made clear of the default route only.
    with pytest.raises(WorldError, match="waypoints"):
        mapping.write_map(vmap, tmp_path / "w.yaml", [[3.0, 0.0, 0.0]], mesh=mesh)
    assert list(tmp_path.iterdir()) == []


# -- the command --------------------------------------------------------------------------------


def run(*args: str) -> tuple[int, str, str]:
    res = CliRunner().invoke(cli, list(args), catch_exceptions=False)
    return res.exit_code, res.stdout, res.stderr


def test_map_command_writes_a_world_that_loads_and_its_summary(tmp_path: Path) -> None:
    bag = fx.write_clouds_ros1(tmp_path / "room.bag", [room_scan(np.eye(4))] * 2)
    out = tmp_path / "out"
    out.mkdir()
    code, stdout, err = run(
        "map", str(bag), "-o", str(out / "m.yaml"), "--no-filter", "--json", str(out / "m.json")
    )
    assert code == 0, err
    warnings = err.strip().splitlines()
    assert len(warnings) == 1 and warnings[0].startswith("rmfcli: warning: ")
    assert "no sensor poses" in warnings[0] and "from one place" in warnings[0]
    assert "voxels of 0.1 m" in stdout and "fidelity" in stdout and "wrote" in stdout
    assert sorted(p.name for p in out.iterdir()) == ["m.json", "m.ply", "m.points.ply", "m.yaml"]
    s = json.loads((out / "m.json").read_text())
    assert s["static_sensor"] and s["scans"] == 2 and s["voxels"] > 1000
    assert s["fidelity"]["share_within_voxel"] > 0.9 and s["waypoints"] == [[0.0, 0.0, 0.0]]
    assert set(s["seconds"]) == {"read_and_map", "mesh", "fidelity", "write", "total"}
    assert s["provenance"]["source"] == str(bag) and s["provenance"]["rmfcli"]
    assert len(load_world(out / "m.yaml").obstacles) == 1


def test_map_command_takes_the_waypoints_from_a_file(tmp_path: Path) -> None:
    bag = fx.write_clouds_ros1(tmp_path / "room.bag", [room_scan(np.eye(4))])
    (tmp_path / "wp.txt").write_text("# x y z, first sensor pose\n1 0 0\n1.5,0.5,0.2\n")
    code, stdout, err = run(
        "map", str(bag), "-o", str(tmp_path / "m.yaml"), "--waypoints", str(tmp_path / "wp.txt")
    )
    assert code == 0, err
    assert "2 waypoints (waypoint file" in stdout
    world = load_world(tmp_path / "m.yaml")
    np.testing.assert_allclose(world.waypoint_array(), np.array([[1.0, 0, 0], [1.5, 0.5, 0.2]]))


def _no_cloud_bag(path: Path) -> Path:
    from rmfcli.bags._rosbags import write_ros1_bag

    write_ros1_bag(path, iter(m for m in fx.flight_messages(False) if m[0] != "/points"))
    return path


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--voxel", "0"], "--voxel"),
        (["--voxel", "-0.1"], "--voxel"),
        (["--voxel", "1e9"], "--voxel"),
        (["--voxel", "nan"], "--voxel"),
        (["--fidelity-every", "0"], "--fidelity-every"),
        (["NO_CLOUDS"], "PointCloud2"),
        (["MISSING"], "no such file"),
        (["GOOD", "--json", "GOOD"], "would destroy the input"),
        (["GOOD", "--cloud-topic", "/nope"], "/nope"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_nothing_written(
    args: list[str], message: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    inputs = tmp_path / "in"
    inputs.mkdir()
    good = fx.write_clouds_ros1(inputs / "good.bag", [room_scan(np.eye(4))])
    names = {
        "GOOD": str(good),
        "NO_CLOUDS": str(_no_cloud_bag(inputs / "tf.bag")),
        "MISSING": str(inputs / "nope.bag"),
    }
    args = [names.get(a, a) for a in args]
    if not any(a.endswith(".bag") for a in args):
        args = [str(good), *args]
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    before = sorted(p.name for p in inputs.iterdir())
    code, stdout, err = run("map", *args, "-o", str(work / "m.yaml"))
    assert code == 2, (stdout, err)
    assert err.count("\n") == 1 and err.startswith("rmfcli: error: ") and message in err, err
    assert "Traceback" not in stdout + err
    assert list(work.iterdir()) == []
    assert sorted(p.name for p in inputs.iterdir()) == before


# -- the bundled flight and the real VLP-16 room ------------------------------------------------------


@pytest.fixture(scope="module")
def bundled_map() -> tuple[Recording, SorMasks, mapping.VoxelMap, mapping.MapMesh, float]:
    """The bundled flight's 300 scans at 0.1 m, once for the module. A module fixture is set
    up before the function-scoped ``_private_cache``, so it reads the usual cache: the flight
    takes minutes to generate."""
    from rmfcli.dataset import bundled_bag
    from rmfcli.filtering import SorParams
    from rmfcli.replay import load_recording, sor_cache_file

    rec = load_recording(bundled_bag())
    sor = SorParams()
    masks = SorMasks(rec, sor, sor_cache_file(rec, sor))
    t0 = time.perf_counter()
    vmap = mapping.build_map(rec, masks, 0.1)
    spawn, waypoints = mapping.default_route(vmap)
    mesh = vmap.mesh(clear_of=np.vstack([spawn[None], waypoints]))
    return rec, masks, vmap, mesh, time.perf_counter() - t0


@pytest.mark.slow
def test_bundled_flight_maps_within_a_voxel_for_95_percent_of_its_points(
    bundled_map: tuple, tmp_path: Path
) -> None:
    rec, masks, vmap, mesh, seconds = bundled_map
    assert vmap.scans == len(rec.clouds) == 300 and not vmap.static
    assert seconds <= 30.0 and mesh.voxel_m == 0.1
    f = mapping.map_fidelity(rec, masks, mesh.vertices, mesh.triangles, 0.1, every=2)
    assert f["share_within_voxel"] >= 0.95, f
    assert f["miss_share"] <= 0.001 and f["range_error_m"]["median"] <= 0.1
    mapping.write_map(vmap, tmp_path / "mine.yaml", mesh=mesh)
    world = load_world(tmp_path / "mine.yaml")
    assert len(world.waypoints) >= 5


def test_real_vlp16_builds_a_room(real_data: Path, tmp_path: Path) -> None:
    from rmfcli.filtering import SorParams
    from rmfcli.replay import load_recording

    rec = load_recording(real_data / "nebula_vlp16" / "vlp16_indoor_points_ros1.bag")
    # The thesis' SOR (n = 0.01) keeps the dense points near the sensor and drops most wall
    # points beyond 4 m (docs/data.md); n = 1 keeps the room.
    masks = SorMasks(rec, SorParams(std_ratio=1.0))
    vmap = mapping.build_map(rec, masks, 0.1)
    assert vmap.static and vmap.scans == 4 and vmap.voxels > 2000
    span = vmap.centres.max(axis=0) - vmap.centres.min(axis=0)
    assert span[0] > 6.0 and span[1] > 12.0 and 2.0 < span[2] < 4.0  # a 7 × 14 m room
    mapping.write_map(vmap, tmp_path / "room.yaml")
    (solid,) = load_world(tmp_path / "room.yaml").obstacles
    assert isinstance(solid, MeshSolid)
    f = mapping.map_fidelity(rec, masks, solid.vertices, solid.triangles, 0.1)
    assert f["share_within_voxel"] > 0.75 and f["miss_share"] < 0.01
