"""Features of SPEC §3 against hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rmfcli.errors import ConfigError
from rmfcli.features import (
    FeatureParams,
    RangeImageFeatures,
    bin_indices,
    odometry_features,
    pointcloud_features,
    tracking_error,
)
from rmfcli.sim.lidar_profiles import get_profile

P = FeatureParams()


def point(azimuth_deg: float, elevation_deg: float, r: float) -> list[float]:
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    return [r * math.cos(el) * math.cos(az), r * math.cos(el) * math.sin(az), r * math.sin(el)]


def test_empty_cloud_gives_max_range_everywhere() -> None:
    out = pointcloud_features(np.zeros((0, 3), dtype=np.float32), P)
    assert out.shape == (24,) and out.dtype == np.float32
    assert np.all(out == P.max_range_m)


def test_single_point_lands_in_its_bin_sector_major() -> None:
    # azimuth 100° → sector 2 (90–135°); elevation 10° → top stack (7.5–22.5°) = stack 0.
    out = pointcloud_features(np.array([point(100, 10, 3.0)]), P)
    expected = np.full(24, P.max_range_m, dtype=np.float32)
    expected[2 * 3 + 0] = 3.0
    np.testing.assert_allclose(out, expected, rtol=1e-6)


@pytest.mark.parametrize(
    ("azimuth_deg", "sector"),
    [
        (0.0, 0),
        (44.999, 0),
        (45.0, 1),
        (90.0, 2),
        (180.0, 4),
        (359.999, 7),
        (-0.001, 7),
        (-45.0, 7),
    ],
)
def test_sector_edges_are_half_open(azimuth_deg: float, sector: int) -> None:
    bins = bin_indices(np.array([point(azimuth_deg, 0.0, 2.0)]), P)
    assert bins[0] == sector * 3 + 1


@pytest.mark.parametrize(
    ("elevation_deg", "stack"),
    [(22.5, 0), (15.0, 0), (7.501, 0), (7.5, 1), (0.0, 1), (-7.499, 1), (-7.5, 2), (-22.5, 2)],
)
def test_elevation_bands(elevation_deg: float, stack: int) -> None:
    bins = bin_indices(np.array([point(10.0, elevation_deg, 2.0)]), P)
    assert bins[0] == stack


@pytest.mark.parametrize("elevation_deg", [22.6, -22.6, 60.0, -89.0])
def test_points_outside_the_elevation_band_are_ignored(elevation_deg: float) -> None:
    out = pointcloud_features(np.array([point(10.0, elevation_deg, 1.0)]), P)
    assert np.all(out == P.max_range_m)


def test_minimum_per_bin_clipping_and_nan() -> None:
    pts = np.array(
        [
            point(10, 0, 5.0),
            point(20, 1, 2.0),
            point(30, -1, 4.0),
            point(200, 0, 50.0),
            [np.nan, 0, 0],
        ]
    )
    out = pointcloud_features(pts, P)
    assert out[1] == pytest.approx(2.0)
    assert out[4 * 3 + 1] == P.max_range_m  # 50 m clipped to the feature range
    assert np.count_nonzero(out < P.max_range_m) == 1


def test_other_layouts_change_the_vector_length_and_bins() -> None:
    params = FeatureParams(
        sectors=4, stacks=2, elevation_min_deg=-10, elevation_max_deg=10, max_range_m=5
    )
    out = pointcloud_features(np.array([point(100, -5, 1.5), point(300, 5, 7.0)]), params)
    expected = np.full(8, 5.0, dtype=np.float32)
    expected[1 * 2 + 1] = 1.5
    np.testing.assert_allclose(out, expected)


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ConfigError):
        FeatureParams(sectors=0)
    with pytest.raises(ConfigError):
        FeatureParams(elevation_min_deg=10, elevation_max_deg=5)


def test_range_image_fast_path_equals_generic_features() -> None:
    profile = get_profile("os1-64")
    dirs = profile.directions_body()
    rng = np.random.default_rng(0)
    ranges = rng.uniform(0.3, 25.0, len(dirs)).astype(np.float32)
    ranges[rng.random(len(dirs)) < 0.3] = np.inf
    fast = RangeImageFeatures(dirs, P)(ranges)
    hit = np.isfinite(ranges)
    generic = pointcloud_features(dirs[hit] * ranges[hit, None], P)
    np.testing.assert_allclose(fast, generic, rtol=1e-6)


def test_odometry_and_tracking_error_by_hand() -> None:
    np.testing.assert_allclose(
        odometry_features(np.array([1.0, 2, 3]), np.array([0.5, 0, 1]), np.array([0.1, -0.2, 0])),
        [0.5, 2, 2, -0.1, 0.2, 0],
    )
    # Line along x through (0,0,0)–(10,0,0); P = (3, 4, 0) is 4 m from it.
    assert tracking_error(
        np.array([3.0, 4, 0]), np.zeros(3), np.array([10.0, 0, 0])
    ) == pytest.approx(4.0)
    # Beyond the segment the infinite line still counts.
    assert tracking_error(
        np.array([-5.0, 0, 2]), np.zeros(3), np.array([10.0, 0, 0])
    ) == pytest.approx(2.0)
    # Degenerate line: distance to the point.
    assert tracking_error(np.array([3.0, 4, 0]), np.zeros(3), np.zeros(3)) == pytest.approx(5.0)
