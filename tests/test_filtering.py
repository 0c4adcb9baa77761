"""SOR equals its definition (a brute-force reference written here), for both semantics; a
stream of clouds on worker processes equals one worker, bit for bit."""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from rmfcli import filtering
from rmfcli.errors import ConfigError, RmfError
from rmfcli.filtering import SorParams, sor_masks, sor_results, statistical_outlier_removal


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


# -- a stream of clouds on worker processes ------------------------------------------------


def _stream(count: int = 14) -> list[np.ndarray]:
    """Clouds of different sizes, with a small one (passed through), an empty one and NaNs."""
    clouds = [_cloud(300 + 37 * i, seed=i) for i in range(count)]
    clouds[3] = clouds[3][:10]
    clouds[5] = np.empty((0, 3), np.float32)
    clouds[7][::50] = np.nan
    return clouds


def _sor_workers() -> list[mp.process.BaseProcess]:
    return [p for p in mp.active_children() if p.name == "rmfcli-sor"]


def _same(a: filtering.SorResult, b: filtering.SorResult) -> bool:
    return (
        a.keep.dtype == b.keep.dtype
        and a.keep.tobytes() == b.keep.tobytes()
        and (a.valid, a.kept, a.filtered) == (b.valid, b.kept, b.filtered)
        and np.array_equal([a.threshold], [b.threshold], equal_nan=True)
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    "params",
    [SorParams(k=8, std_ratio=0.5), SorParams(k=10, std_ratio=1.0, semantics="pcl")],
    ids=["open3d", "scipy-pcl"],
)
def test_a_stream_on_workers_equals_one_worker_bit_for_bit(
    monkeypatch: pytest.MonkeyPatch, params: SorParams
) -> None:
    monkeypatch.setattr(filtering, "CHUNK_POINTS", 700)  # about two clouds a chunk
    clouds = _stream()
    want = [statistical_outlier_removal(c, params) for c in clouds]
    for workers in (1, 2, 3):
        results = sor_results(iter(clouds), params, workers)
        got = [next(results).result]
        assert len(_sor_workers()) == (0 if workers == 1 else workers)  # really on workers
        got += [s.result for s in results]
        assert len(got) == len(want) and all(_same(a, b) for a, b in zip(want, got, strict=True))
        assert _sor_workers() == []  # the stream's end ends them
    masks = list(sor_masks(clouds, params, 2))
    assert [m.tobytes() for m in masks] == [r.keep.tobytes() for r in want]


@pytest.mark.slow
def test_the_stream_reads_only_a_window_ahead_of_what_it_gave_back(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(filtering, "CHUNK_POINTS", 1)  # one cloud a chunk
    clouds = [_cloud(200, seed=i) for i in range(40)]
    read = 0

    def source() -> Iterator[np.ndarray]:
        nonlocal read
        for c in clouds:
            read += 1
            yield c

    ahead = []
    for i, scan in enumerate(sor_results(source(), SorParams(k=8), workers=2)):
        ahead.append(read - i)
        assert _same(scan.result, statistical_outlier_removal(clouds[i], SorParams(k=8)))
        assert scan.seconds > 0
    assert max(ahead) <= filtering.WINDOW_PER_WORKER * 2
    assert max(ahead) >= 2  # it did read ahead, for both workers


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_an_error_comes_in_its_place_after_the_clouds_before_it(
    monkeypatch: pytest.MonkeyPatch, workers: int
) -> None:
    monkeypatch.setattr(filtering, "CHUNK_POINTS", 500)
    clouds = _stream()

    def failing_source() -> Iterator[np.ndarray]:
        yield from clouds[:9]
        raise OSError("the bag ends mid-message")

    results = sor_results(failing_source(), SorParams(k=8), workers)
    for i in range(9):
        assert _same(next(results).result, statistical_outlier_removal(clouds[i], SorParams(k=8)))
    with pytest.raises(OSError, match="mid-message"):
        next(results)
    # A cloud SOR refuses, on a worker: the same exception, in the same place.
    bad = [*clouds[:4], np.zeros((10, 2), np.float32), *clouds[4:]]
    results = sor_results(bad, SorParams(k=8), workers)
    assert len([next(results) for _ in range(4)]) == 4
    with pytest.raises(ValueError, match=r"points must be \(M, 3\)"):
        next(results)
    assert _sor_workers() == []


@pytest.mark.slow
def test_a_dead_worker_is_an_error_and_closing_early_ends_the_workers(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(filtering, "CHUNK_POINTS", 1)
    clouds = [_cloud(3000, seed=i) for i in range(30)]
    results = sor_results(clouds, SorParams(k=8), workers=2)
    next(results)
    for p in _sor_workers():
        os.kill(p.pid or 0, signal.SIGKILL)
    with pytest.raises(RmfError, match=r"SOR worker process .* died, killed by SIGKILL"):
        for _ in results:
            pass
    assert _sor_workers() == []
    results = sor_results(clouds, SorParams(k=8), workers=2)
    next(results)
    assert len(_sor_workers()) == 2
    results.close()
    assert _sor_workers() == []


def test_one_chunk_in_all_is_filtered_here_and_bad_workers_are_refused_at_once() -> None:
    clouds = _stream()[:4]
    results = sor_results(clouds, SorParams(k=8), workers=4)
    assert [r.result.kept for r in results] == [
        statistical_outlier_removal(c, SorParams(k=8)).kept for c in clouds
    ]
    assert _sor_workers() == []
    for bad in (0, -1, True, 1.5):
        with pytest.raises(ConfigError, match="--workers must be a whole number ≥ 1"):
            sor_results(clouds, workers=bad)  # type: ignore[arg-type]
    assert filtering.resolve_workers(None) >= 1


def test_threads_do_not_change_the_result() -> None:
    pts = _cloud(3000, seed=11)
    for backend in ("open3d", "scipy"):
        p = SorParams(backend=backend)
        assert _same(
            statistical_outlier_removal(pts, p), statistical_outlier_removal(pts, p, threads=1)
        )
