"""Benchmarks of the data path, for ``make bench``: decode MB/s and SOR ms per scan.

The scans are puck-lite revolutions (28,800 rays, all hitting) of the synthetic mine, so the
numbers do not depend on files outside the repository. Open3D and the scipy cKDTree
implementation run in the same process, interleaved, on the same scans.
"""

from __future__ import annotations

import functools
import os
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

REAL_TIME_MS = 100.0  # 10 Hz


@contextmanager
def _one_core() -> Iterator[bool]:
    """Pin this process (and the threads it starts) to one CPU while inside."""
    if not hasattr(os, "sched_getaffinity"):
        yield False
        return
    before = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, {min(before)})
        yield True
    finally:
        os.sched_setaffinity(0, before)


def _median_ms(fn: Callable[[], Any], repeats: int) -> float:
    fn()  # warm up (imports, thread pools)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def _scans(n: int) -> list[np.ndarray]:
    from rmfcli.dataset.mine import MineConfig, ScanSimulator, flight, mist_clouds
    from rmfcli.geometry import make_transform

    cfg = MineConfig(seed=0)
    traj = flight(cfg)
    sim = ScanSimulator(cfg, mist_clouds(cfg, traj))
    idx = np.linspace(300, len(traj.t_s) - 1, n).astype(int)
    return [
        sim.scan(make_transform(traj.quaternion[k], traj.position[k]), int(k)).points for k in idx
    ]


def run_data_benchmarks(repeats: int = 5, scans: int = 4) -> dict[str, Any]:
    """Measure decode throughput and SOR time per scan.

    Returns:
        ``{"decode": {...}, "sor": {...}, "rows": [markdown table rows], "default_backend"}``;
        times in ms, throughput in MB/s; ``sor`` has ``open3d`` and ``scipy`` at all cores and on
        one core, and whether each is under 100 ms.
    """
    from rmfcli.bags import open_bag
    from rmfcli.dataset.mine import MineConfig, generate_mine_bag
    from rmfcli.filtering import DEFAULT_BACKEND, SorParams, statistical_outlier_removal
    from rmfcli.pointcloud2 import decode

    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        bag = generate_mine_bag(Path(tmp) / "bench.bag", MineConfig(seed=0, duration_s=2.0))
        size = bag.stat().st_size
        with open_bag(bag) as b:
            raws = list(b.raw_messages([b.cloud_topic()]))
            cloud_bytes = sum(len(r.data) for r in raws)

            def read_all() -> None:
                for _ in b.clouds(keep_fields=True):
                    pass

            # Steady state: the bag is open (opening parses the message definitions once,
            # tens of ms, reported apart).
            t_read = _median_ms(read_all, repeats)
            t_open = _median_ms(lambda: open_bag(bag).close(), repeats)
            msgs = [b.decode_cloud(r)[1] for r in raws[:5]]
            layouts = [b.decode_cloud(r)[0].layout for r in raws[:5]]
            t_dec = _median_ms(
                lambda: [decode(lay, m.data) for lay, m in zip(layouts, msgs, strict=True)], repeats
            )
            dec_bytes = sum(len(m.data) for m in msgs)
        out["decode"] = {
            "bag_mb": round(size / 1e6, 2),
            "clouds": len(raws),
            "read_and_decode_mb_s": round(cloud_bytes / 1e6 / (t_read / 1e3), 1),
            "open_ms": round(t_open, 1),
            "pointcloud2_decode_mb_s": round(dec_bytes / 1e6 / (t_dec / 1e3), 1),
        }
    clouds = _scans(scans)
    n_points = int(np.mean([len(c) for c in clouds]))
    sor: dict[str, Any] = {"points": n_points, "k": 40, "n": 0.01}
    for label, pinned in (("all_cores", False), ("one_core", True)):
        ctx = _one_core() if pinned else _no_pin()
        with ctx:
            for backend in ("open3d", "scipy"):
                p = SorParams(k=40, std_ratio=0.01, backend=backend)
                ms = [
                    _median_ms(functools.partial(statistical_outlier_removal, c, p), repeats)
                    for c in clouds
                ]
                sor[f"{backend}_{label}_ms"] = round(float(np.median(ms)), 1)
    out["sor"] = sor
    out["default_backend"] = DEFAULT_BACKEND
    faster = "open3d" if sor["open3d_all_cores_ms"] <= sor["scipy_all_cores_ms"] else "scipy"
    out["faster_backend"] = faster
    d = out["decode"]
    rows = [
        "| measure | value |",
        "|---|---|",
        f"| bag read + deserialise + decode (ROS 1) | {d['read_and_decode_mb_s']} MB/s |",
        f"| bag open (index, message definitions) | {d['open_ms']} ms |",
        f"| PointCloud2 decode alone | {d['pointcloud2_decode_mb_s']} MB/s |",
    ]
    for label in ("all_cores", "one_core"):
        for backend in ("open3d", "scipy"):
            ms = sor[f"{backend}_{label}_ms"]
            ok = "✓" if ms < REAL_TIME_MS else "✗ over 100 ms"
            rows.append(
                f"| SOR k=40, {n_points} pts, {backend}, {label.replace('_', ' ')} | {ms} ms {ok} |"
            )
    rows.append(f"| SOR default backend | {DEFAULT_BACKEND} (faster here: {faster}) |")
    out["rows"] = rows
    return out


@contextmanager
def _no_pin() -> Iterator[bool]:
    yield False


if __name__ == "__main__":  # pragma: no cover
    import json

    res = run_data_benchmarks()
    print(json.dumps({k: v for k, v in res.items() if k != "rows"}, indent=2))
    print("\n".join(res["rows"]))
