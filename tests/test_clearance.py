"""Signed distances to the world primitives: hand-computed cases, and Open3D as a reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rmfcli.sim.clearance import (
    box_distance,
    cylinder_distance,
    is_free,
    obstacle_distance,
    pyramid_distance,
    signed_distance,
)
from rmfcli.sim.mesh import obstacle_mesh
from rmfcli.sim.world import Box, Cylinder, Pyramid, World

R2 = math.sqrt(2.0)


@pytest.mark.parametrize(
    ("point", "expected"),
    [
        ((3.0, 0.0, 0.0), 2.0),  # face
        ((0.0, 0.0, 0.0), -0.5),  # centre: nearest face is ±y or ±z at 0.5
        ((2.0, 1.5, 0.5), math.sqrt(1.0 + 1.0)),  # edge x=1, y=0.5
        ((2.0, 1.5, 1.5), math.sqrt(3.0)),  # corner
        ((0.9, 0.0, 0.0), -0.1),  # inside near +x
        ((1.0, 0.0, 0.0), 0.0),  # on the surface
    ],
)
def test_box_axis_aligned(point: tuple[float, float, float], expected: float) -> None:
    box = Box((0.0, 0.0, 0.0), (2.0, 1.0, 1.0))
    assert box_distance([point], [box])[0, 0] == pytest.approx(expected, abs=1e-12)


def test_box_with_yaw_swaps_its_sides() -> None:
    box = Box((1.0, 2.0, 0.0), (2.0, 1.0, 1.0), yaw_deg=90.0)  # long side now along y
    d = box_distance([(1.0, 3.5, 0.0), (1.9, 2.0, 0.0), (1.0, 2.0, 0.0)], [box])[:, 0]
    np.testing.assert_allclose(d, [0.5, 0.4, -0.5], atol=1e-12)


def test_box_with_yaw_45_corner_on_axis() -> None:
    box = Box((0.0, 0.0, 0.0), (2.0, 2.0, 2.0), yaw_deg=45.0)  # a corner points along +x
    assert box_distance([(3.0, 0.0, 0.0)], [box])[0, 0] == pytest.approx(3.0 - R2)


@pytest.mark.parametrize(
    ("point", "expected"),
    [
        ((2.0, 0.0, 1.0), 1.0),  # side
        ((0.0, 0.0, 1.0), -1.0),  # centre: radius 1 and half height 1
        ((0.5, 0.0, 1.8), -0.2),  # below the top
        ((2.0, 0.0, 3.0), R2),  # rim
        ((0.0, 0.5, -1.0), 1.0),  # under the bottom
    ],
)
def test_cylinder(point: tuple[float, float, float], expected: float) -> None:
    cyl = Cylinder((0.0, 0.0, 1.0), radius=1.0, height=2.0)
    assert cylinder_distance([point], [cyl])[0, 0] == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize(
    ("point", "expected"),
    [
        ((0.0, 0.0, 2.0), 1.0),  # above the apex
        ((0.0, 0.0, -1.0), 1.0),  # under the base
        ((0.0, 0.0, 0.5), -0.5 / R2),  # inside: side plane x + z = 1 is nearer than the base
        ((0.0, 0.0, 0.1), -0.1),  # inside, just above the base
        ((3.0, 0.0, 0.0), 2.0),  # beside a base edge
        ((2.0, 0.0, 1.0), R2),  # projects onto the base edge
        ((1.0, 0.0, 1.0), 1.0 / R2),  # projects onto the side face
        ((2.0, 2.0, 0.0), R2),  # base corner
        ((0.0, 0.0, 1.0), 0.0),  # the apex
    ],
)
def test_pyramid(point: tuple[float, float, float], expected: float) -> None:
    pyr = Pyramid((0.0, 0.0, 0.0), base=2.0, height=1.0)
    assert pyramid_distance([point], [pyr])[0, 0] == pytest.approx(expected, abs=1e-12)


def test_pyramid_with_yaw_and_offset() -> None:
    pyr = Pyramid((5.0, -1.0, 2.0), base=2.0, height=1.0, yaw_deg=45.0)
    # A base corner now lies on the +x axis through the centre, at x = 5 + √2.
    assert pyramid_distance([(7.0, -1.0, 2.0)], [pyr])[0, 0] == pytest.approx(2.0 - R2)


@pytest.mark.parametrize(
    "obstacle",
    [
        Box((0.3, -0.2, 1.0), (2.0, 1.0, 3.0), yaw_deg=30.0),
        Pyramid((0.0, 0.5, 0.0), base=3.0, height=2.5, yaw_deg=20.0),
        Cylinder((0.0, 0.0, 1.0), radius=0.8, height=2.0),
    ],
    ids=["box", "pyramid", "cylinder"],
)
def test_matches_open3d_mesh_distance(obstacle: Box | Pyramid | Cylinder) -> None:
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(0)
    points = rng.uniform(-3.0, 3.0, size=(2000, 3))
    vertices, triangles = obstacle_mesh(obstacle)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(vertices.astype(np.float32), triangles.astype(np.uint32))
    ref = scene.compute_signed_distance(points.astype(np.float32)).numpy()
    # The cylinder mesh is a 64-gon straddling the circle (±0.6 mm); the rest is float32.
    tol = 2e-3 if isinstance(obstacle, Cylinder) else 1e-4
    np.testing.assert_allclose(obstacle_distance(points, obstacle), ref, atol=tol)


def test_signed_distance_takes_the_nearest_solid_and_the_floor() -> None:
    obstacles = (Box((4.0, 0.0, 1.0), (1.0, 1.0, 2.0)), Cylinder((-4.0, 0.0, 1.0), 0.5, 2.0))
    pts = [(3.0, 0.0, 1.0), (-3.0, 0.0, 1.0), (0.0, 0.0, 0.7), (0.0, 0.0, -0.05)]
    np.testing.assert_allclose(
        signed_distance(pts, obstacles, floor_size=(20.0, 20.0)), [0.5, 0.5, 0.7, -0.05]
    )
    np.testing.assert_allclose(signed_distance(pts, obstacles)[:2], [0.5, 0.5])
    assert signed_distance([(0.0, 0.0, 0.0)], ()) == math.inf


def test_floor_edge_is_finite() -> None:
    # Beyond the edge of a 20 × 20 floor, 1 m out at the slab's top height.
    assert signed_distance([(11.0, 0.0, 0.0)], (), (20.0, 20.0))[0] == pytest.approx(1.0)


def test_is_free() -> None:
    world = World("w", obstacles=(Box((0.0, 0.0, 5.0), (1.0, 1.0, 1.0)),), floor_size=(20.0, 20.0))
    assert is_free((0.0, 0.0, 2.0), world, 0.25)
    assert not is_free((0.0, 0.0, 0.2), world, 0.25)  # near the floor
    assert not is_free((0.0, 0.0, 4.3), world, 0.25)  # 0.2 m under the box
    assert is_free((0.0, 0.0, 4.3), world, 0.2)


def test_rejects_bad_shapes() -> None:
    with pytest.raises(ValueError, match="shape"):
        signed_distance(np.zeros((3, 2)), ())
