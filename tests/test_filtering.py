"""SOR equals its definition (a brute-force reference written here), for both semantics."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rmfcli.errors import ConfigError
from rmfcli.filtering import SorParams, statistical_outlier_removal


def brute_force_sor(points: np.ndarray, k: int, n: float, semantics: str) -> np.ndarray:
    """The definition, point by point: SPEC §4 for open3d, PCL's rules for pcl."""
    pts = [tuple(map(float, p)) for p in points]
    valid = [
        i for i, p in enumerate(pts) if all(math.isfinite(c) for c in p) and any(c != 0 for c in p)
    ]
    vp = np.array([pts[i] for i in valid])
    need = k if semantics == "open3d" else k + 1
    keep = np.zeros(len(pts), dtype=bool)
    if len(valid) < need:
        keep[valid] = True
        return keep
    means = []
    for p in vp:
        d = np.sort(np.sqrt(((vp - p) ** 2).sum(axis=1)))  # includes the point itself at 0
        means.append(float(d[:k].mean()) if semantics == "open3d" else float(d[1 : k + 1].mean()))
    v = len(means)
    if semantics == "open3d":
        mu = sum(m for m in means if m > 0) / v
        sigma = math.sqrt(sum((m - mu) ** 2 for m in means if m > 0) / (v - 1))
        thr = mu + n * sigma
        ok = [0 < m < thr for m in means]
    else:
        mu = sum(means) / v
        sigma = math.sqrt(sum((m - mu) ** 2 for m in means) / (v - 1))
        thr = mu + n * sigma
        ok = [m <= thr for m in means]
    for i, o in zip(valid, ok, strict=True):
        keep[i] = o
    return keep


def _cloud(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    # A dense plane and sparse outliers around it, like a wall and mist.
    wall = np.column_stack([rng.uniform(0, 4, n), rng.uniform(0, 2, n), rng.normal(0, 0.01, n)])
    mist = rng.uniform(-1, 5, (n // 10, 3))
    return np.concatenate([wall, mist]).astype(np.float32)


@pytest.mark.parametrize("semantics", ["open3d", "pcl"])
@pytest.mark.parametrize("backend", ["open3d", "scipy"])
@pytest.mark.parametrize(("k", "n"), [(40, 0.01), (8, 1.0), (20, 0.0)])
def test_sor_equals_brute_force_on_random_clouds(
    semantics: str, backend: str, k: int, n: float
) -> None:
    pts = _cloud(600, seed=k)
    pts[5] = np.nan  # invalid points are never neighbours
    pts[6] = 0.0
    res = statistical_outlier_removal(
        pts, SorParams(k=k, std_ratio=n, semantics=semantics, backend=backend)
    )
    want = brute_force_sor(pts, k, n, semantics)
    np.testing.assert_array_equal(res.keep, want)
    assert res.valid == len(pts) - 2 and res.kept == want.sum() and res.filtered
    assert 0 < res.kept < res.valid


@pytest.mark.parametrize("semantics", ["open3d", "pcl"])
def test_sor_equals_brute_force_on_a_real_cloud(real_data: Path, semantics: str) -> None:
    from rmfcli.bags import open_bag

    with open_bag(real_data / "nebula_vlp16" / "vlp16_indoor_points_ros1.bag") as bag:
        pts = next(bag.clouds()).points
    sub = pts[::8]  # ≈ 1,900 points keeps the O(N²) reference quick
    want = brute_force_sor(sub, 40, 0.01, semantics)
    for backend in ("open3d", "scipy"):
        res = statistical_outlier_removal(sub, SorParams(semantics=semantics, backend=backend))
        np.testing.assert_array_equal(res.keep, want)
    # The full scan: both backends agree, and about a third to a half goes.
    a = statistical_outlier_removal(pts, SorParams(backend="open3d", semantics=semantics))
    b = statistical_outlier_removal(pts, SorParams(backend="scipy", semantics=semantics))
    np.testing.assert_array_equal(a.keep, b.keep)
    assert 0.25 < 1 - a.kept / a.valid < 0.6


def test_pcl_with_k_equals_open3d_with_k_plus_one() -> None:
    pts = _cloud(800, seed=3)
    a = statistical_outlier_removal(pts, SorParams(k=10, std_ratio=0.5, semantics="pcl"))
    b = statistical_outlier_removal(pts, SorParams(k=11, std_ratio=0.5, semantics="open3d"))
    np.testing.assert_array_equal(a.keep, b.keep)


@pytest.mark.parametrize("semantics", ["open3d", "pcl"])
def test_fewer_points_than_a_neighbourhood_pass_through(semantics: str) -> None:
    params = SorParams(k=40, semantics=semantics)
    need = params.neighbourhood
    pts = _cloud(need, seed=1)[: need - 1]
    pts = np.concatenate([pts, [[np.nan, 0, 0], [0, 0, 0]]]).astype(np.float32)
    res = statistical_outlier_removal(pts, params)
    assert not res.filtered and math.isnan(res.threshold)
    assert res.kept == res.valid == need - 1
    np.testing.assert_array_equal(res.keep, [True] * (need - 1) + [False, False])
    # One point more and it filters.
    more = _cloud(need, seed=1)[:need]
    assert statistical_outlier_removal(more, params).filtered
    assert statistical_outlier_removal(np.empty((0, 3)), params).kept == 0


def test_duplicates_and_all_equal_points() -> None:
    rng = np.random.default_rng(7)
    base = rng.normal(size=(200, 3))
    # Five points with 45 exact copies each: their 40 nearest are all at distance 0.
    pts = np.concatenate([base, np.repeat(base[:5], 45, axis=0)])
    for backend in ("open3d", "scipy"):
        res = statistical_outlier_removal(pts, SorParams(k=40, backend=backend))
        np.testing.assert_array_equal(res.keep, brute_force_sor(pts, 40, 0.01, "open3d"))
        assert not res.keep[:5].any()  # mean 0: Open3D's "0 < mean" drops them
    same = np.ones((100, 3))
    assert statistical_outlier_removal(same, SorParams(k=40)).kept == 0  # every mean is 0
    # PCL keeps them all: every mean equals the threshold (σ = 0) and "≤" keeps ties.
    assert statistical_outlier_removal(same, SorParams(k=40, semantics="pcl")).kept == 100


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"k": 0}, "--sor-k must be a whole number ≥ 1"),
        ({"k": 1}, "--sor-k 1 with open3d semantics"),
        ({"std_ratio": -0.1}, "--sor-n must be a number ≥ 0"),
        ({"std_ratio": float("nan")}, "--sor-n"),
        ({"semantics": "ros"}, "--sor-semantics must be one of open3d, pcl"),
        ({"backend": "gpu"}, "backend must be one of"),
    ],
)
def test_bad_parameters(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        SorParams(**kwargs)  # type: ignore[arg-type]
    assert SorParams(k=1, semantics="pcl").neighbourhood == 2
