"""Benchmarks of the recording sources, for ``make bench``: raw VLP-16 packet decoding and
KISS-ICP odometry (speed against real time, accuracy against the recorded poses).

Packet decoding needs real packets: the VLP-16 recording in ``../shared/data/real`` (the row
says so where it is absent). Odometry runs on the bundled synthetic mine flight (puck-lite,
28,800 points a scan, 10 Hz; walls with 0.3 m of metre-scale relief) and over a 120 s flight
of the same generator (more than two laps of its route, where drift would accumulate).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

SCAN_S = 0.1  # both sensors turn at 10 Hz
REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


def bench_packet_decode(repeats: int = 20) -> dict[str, Any]:
    """Decode the four VLP-16 revolutions (deserialise + decode) ``repeats`` times."""
    from rmfcli.bags import open_bag

    bag_path = REAL / "nebula_vlp16" / "raw_packets_ros2"
    if not bag_path.exists():
        return {"skipped": f"no VLP-16 packets at {bag_path}"}
    with open_bag(bag_path) as bag:
        raws = list(bag.raw_messages())
        bag.decode_cloud(raws[0])  # warm up: the decoder's import and tables
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for raw in raws:
                bag.decode_cloud(raw, keep_fields=False)
            times.append((time.perf_counter() - t0) / len(raws))
    per_scan = float(np.median(times))
    return {"ms_per_revolution": per_scan * 1e3, "x_real_time": SCAN_S / per_scan}


def _odometry_run(bag_path: Path) -> dict[str, Any]:
    from rmfcli.bags import open_bag
    from rmfcli.geometry import make_transform
    from rmfcli.odometry import LidarOdometry, ate_rmse

    with open_bag(bag_path) as bag:
        clouds = list(bag.clouds(keep_fields=False))
        stamps = [c.stamp_ns for c in clouds]
        truth = bag.sensor_poses(clouds[0].frame_id, stamps)
    odo = LidarOdometry()
    t0 = time.perf_counter()
    for c in clouds:
        odo.add(c.points)
    wall = time.perf_counter() - t0
    T_true = make_transform(truth.quaternions, truth.positions) @ truth.T_body_sensor
    est = np.asarray(odo.poses)[:, :3, 3]
    return {
        "scans": len(clouds),
        "points_per_scan": float(np.mean([len(c.points) for c in clouds])),
        "ms_per_scan": 1e3 * wall / len(clouds),
        "x_real_time": SCAN_S * len(clouds) / wall,
        "ate_m": ate_rmse(est, T_true[:, :3, 3]),
    }


def bench_odometry(quick: bool = False) -> dict[str, Any]:
    """KISS-ICP over the bundled flight (its own poses are the truth) and a 120 s one."""
    import tempfile

    from rmfcli.dataset import MineConfig, bundled_bag, generate_mine_bag

    out: dict[str, Any] = {"bundled": _odometry_run(bundled_bag())}
    if not quick:
        with tempfile.TemporaryDirectory() as tmp:
            long = generate_mine_bag(Path(tmp) / "long.bag", MineConfig(duration_s=120.0))
            out["long"] = _odometry_run(long)
    return out


def run_sources_benchmarks(quick: bool = False) -> dict[str, Any]:
    """Every figure of this module, with the table rows ``bench.markdown`` prints."""
    from rmfcli.odometry import kiss_icp_version

    dec = bench_packet_decode(5 if quick else 20)
    odo = bench_odometry(quick)
    rows = []
    if "skipped" in dec:
        rows.append(f"| VLP-16 packet decode | skipped: {dec['skipped']} | ≥ 20× real time |")
    else:
        rows.append(
            f"| VLP-16 packet decode (dual return, 151 packets a revolution) | "
            f"{dec['ms_per_revolution']:.2f} ms a revolution, ×{dec['x_real_time']:.0f} real time "
            "| ≥ 20× real time |"
        )
    b = odo["bundled"]
    rows += [
        f"| KISS-ICP {kiss_icp_version()}, puck-lite scans ({b['points_per_scan']:,.0f} points), "
        f"bundled mine flight | {b['ms_per_scan']:.1f} ms a scan, ×{b['x_real_time']:.1f} real "
        "time | ≥ 5× real time |",
        f"| KISS-ICP ATE, bundled mine flight ({b['scans']} scans) | "
        f"{b['ate_m']:.2f} m RMSE | ≤ 0.2 m |",
    ]
    if "long" in odo:
        r = odo["long"]
        rows.append(
            f"| KISS-ICP ATE, a 120 s flight of the same generator ({r['scans']} scans) | "
            f"{r['ate_m']:.2f} m RMSE (×{r['x_real_time']:.1f} real time) | |"
        )
    return {"packet_decode": dec, "odometry": odo, "rows": rows}
