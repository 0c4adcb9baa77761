"""rmfcli.polyline against hand-computed cases and a plain-Python walk along the segments."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from rmfcli.errors import ConfigError
from rmfcli.polyline import (
    cumulative_length_m,
    length_m,
    points_at,
    resample,
    waypoint_count,
    waypoints_along,
)

# An L of a 3-4-5 triangle: 3 m east, then 4 m north.
ELL = np.array([[0.0, 0.0, 1.0], [3.0, 0.0, 1.0], [3.0, 4.0, 1.0]])


def walk(vertices: list[list[float]], s: float) -> tuple[list[float], list[float]]:
    """The point at arc length ``s`` and its segment's direction, one segment at a time
    (zero-length segments skipped, ``s`` held to the ends)."""
    segments = []
    for a, b in itertools.pairwise(vertices):
        d = [bj - aj for aj, bj in zip(a, b, strict=True)]
        n = math.sqrt(sum(x * x for x in d))
        if n > 1e-9:
            segments.append((a, d, n))
    if not segments:
        return list(vertices[0]), [0.0] * len(vertices[0])
    total = sum(n for _, _, n in segments)
    s = min(max(s, 0.0), total)
    done = 0.0
    for k, (a, d, n) in enumerate(segments):
        if s <= done + n or k == len(segments) - 1:
            f = (s - done) / n
            return [aj + f * dj for aj, dj in zip(a, d, strict=True)], [dj / n for dj in d]
        done += n
    raise AssertionError("unreachable")


def random_polyline(rng: np.random.Generator) -> np.ndarray:
    line = np.cumsum(rng.normal(0.0, 2.0, (int(rng.integers(2, 12)), 3)), axis=0)
    # Repeated vertices, as a hovering trajectory records them.
    repeat = rng.integers(0, len(line), 2)
    return np.insert(line, repeat, line[repeat], axis=0)


def test_lengths_by_hand() -> None:
    np.testing.assert_allclose(cumulative_length_m(ELL), [0.0, 3.0, 7.0])
    assert length_m(ELL) == pytest.approx(7.0)
    assert length_m(ELL[:1]) == 0.0 and cumulative_length_m(ELL[0]).tolist() == [0.0]
    with pytest.raises(ValueError, match="polyline"):
        length_m(np.empty((0, 3)))


def test_points_at_by_hand() -> None:
    at = points_at(ELL, [0.0, 1.5, 3.0, 5.0, 7.0, -1.0, 9.0])
    np.testing.assert_allclose(
        at.points[:, :2], np.array([[0, 0], [1.5, 0], [3, 0], [3, 2], [3, 4], [0, 0], [3, 4]])
    )
    np.testing.assert_allclose(at.points[:, 2], 1.0)
    # A corner belongs to the segment that starts there.
    np.testing.assert_allclose(
        at.tangent[:, :2], [[1, 0], [1, 0], [0, 1], [0, 1], [0, 1], [1, 0], [0, 1]]
    )
    np.testing.assert_allclose(at.s_m, [0.0, 1.5, 3.0, 5.0, 7.0, 0.0, 7.0])


def test_points_at_matches_a_walk_along_the_segments() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        line = random_polyline(rng)
        s = rng.uniform(-1.0, length_m(line) + 1.0, 30)
        at = points_at(line, s)
        for k in range(len(s)):
            point, tangent = walk(line.tolist(), float(s[k]))
            np.testing.assert_allclose(at.points[k], point, atol=1e-9)
            np.testing.assert_allclose(at.tangent[k], tangent, atol=1e-9)


def test_a_polyline_of_zero_length_is_its_start() -> None:
    still = np.repeat(ELL[1:2], 4, axis=0)
    at = points_at(still, [0.0, 1.0])
    np.testing.assert_array_equal(at.points, still[:2])
    np.testing.assert_array_equal(at.tangent, np.zeros((2, 3)))
    np.testing.assert_array_equal(resample(still, 0.5).points, still[:1])
    np.testing.assert_array_equal(waypoints_along(still, 2.0), still[:1])


def test_resample_by_hand() -> None:
    r = resample(ELL, 2.0)
    np.testing.assert_allclose(r.s_m, [0.0, 2.0, 4.0, 6.0, 7.0])  # the end last
    np.testing.assert_allclose(r.points[:, :2], [[0, 0], [2, 0], [3, 1], [3, 3], [3, 4]])
    # A whole number of spacings ends on the last multiple, not twice.
    np.testing.assert_allclose(resample(ELL, 3.5).s_m, [0.0, 3.5, 7.0])
    np.testing.assert_allclose(resample(ELL, 7.0 + 1e-10).s_m, [0.0, 7.0 + 1e-10])
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="spacing"):
            resample(ELL, bad)


def test_resample_matches_a_walk_along_the_segments() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        line = random_polyline(rng)
        spacing = float(rng.uniform(0.2, 3.0))
        r = resample(line, spacing)
        total = length_m(line)
        expected_s = [k * spacing for k in range(int(total / spacing + 1e-9) + 1)]
        if total - expected_s[-1] > 1e-6:
            expected_s.append(total)
        np.testing.assert_allclose(r.s_m, expected_s, atol=1e-9)
        for k, s in enumerate(expected_s):
            np.testing.assert_allclose(r.points[k], walk(line.tolist(), s)[0], atol=1e-9)


def test_waypoints_along_by_hand() -> None:
    line = np.array([[0.0, 0.0, 1.0], [10.0, 0.0, 1.0]])
    np.testing.assert_allclose(waypoints_along(line, 3.0)[:, 0], [3, 6, 10])  # 1 m tail merged
    np.testing.assert_allclose(waypoints_along(line, 4.0)[:, 0], [4, 8, 10])
    np.testing.assert_allclose(waypoints_along(line, 20.0)[:, 0], [10])
    np.testing.assert_allclose(
        waypoints_along(ELL, 2.5)[:, :2], np.array([[2.5, 0], [3, 2], [3, 4]])
    )
    assert waypoint_count(10.0, 3.0) == 3 and waypoint_count(10.0, 4.0) == 3
    assert waypoint_count(0.0, 1.0) == 1


def test_waypoints_along_matches_a_walk_along_the_segments() -> None:
    rng = np.random.default_rng(2)
    for _ in range(20):
        line = random_polyline(rng)
        spacing = float(rng.uniform(0.3, 4.0))
        total = length_m(line)
        # Every spacing after the start while more than half a spacing is left, then the end.
        expected = []
        s = spacing
        while total - s >= 0.5 * spacing - 1e-9 * spacing:
            expected.append(s)
            s += spacing
        expected.append(total)
        got = waypoints_along(line, spacing)
        assert len(got) == len(expected) == waypoint_count(total, spacing)
        for k, s in enumerate(expected):
            np.testing.assert_allclose(got[k], walk(line.tolist(), s)[0], atol=1e-9)


def test_waypoints_along_refuses_what_a_user_must_change() -> None:
    line = np.array([[0.0, 0.0, 1.0], [1000.0, 0.0, 1.0]])
    for bad in (0.0, -2.0, math.inf, math.nan):
        with pytest.raises(ConfigError, match="--waypoint-spacing must be a finite number > 0 m"):
            waypoints_along(line, bad, name="--waypoint-spacing")
    with pytest.raises(ConfigError, match=r"gives 10,000 waypoints .* more than 100; choose"):
        waypoints_along(line, 0.1, max_waypoints=100)
    assert len(waypoints_along(line, 10.0, max_waypoints=100)) == 100
